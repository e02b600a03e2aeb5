"""Camera mounting and the inverse perspective map: road points land in the right BEV cells."""

from __future__ import annotations

import math

import numpy as np
import pytest

from egoga import _core
from egoga.trajectory import level_mounting_rotation


def _camera(pitch=0.0, roll=0.0, height=1.65):
    c = _core.CameraConfig()
    c.width, c.height_px = 1226, 370
    c.fx = c.fy = 707.0912
    c.cx, c.cy = 601.8873, 183.1104
    c.height, c.pitch, c.roll = height, pitch, roll
    return c


def test_level_camera_projects_road_points_by_similar_triangles():
    cam = _camera()
    # Straight ahead: on the principal column, h * f / x pixels below the principal point.
    u, v = _core.project_road_point(cam, 10.0, 0.0)
    assert u == pytest.approx(cam.cx, abs=1e-9)
    assert v == pytest.approx(cam.cy + cam.fy * cam.height / 10.0, abs=1e-9)
    # 2 m to the left (y > 0) appears left of the principal point (u smaller).
    u, v = _core.project_road_point(cam, 10.0, 2.0)
    assert u == pytest.approx(cam.cx - cam.fx * 2.0 / 10.0, abs=1e-9)
    # Behind the camera: no projection.
    assert _core.project_road_point(cam, -3.0, 0.0) is None


@pytest.mark.parametrize("pitch,roll", [(0.02, 0.0), (0.1, 0.0), (0.03, 0.01)])
def test_pitched_camera_matches_numpy_projection(pitch, roll):
    cam = _camera(pitch, roll)
    R = level_mounting_rotation(pitch, roll)  # R_vehicle_camera
    np.testing.assert_allclose(_core.mounting_rotation(cam), R, atol=1e-15)
    for x, y in [(6.0, 0.0), (12.0, -3.0), (20.0, 2.5)]:
        p_cam = R.T @ (np.array([x, y, 0.0]) - np.array([0.0, 0.0, cam.height]))
        u_ref = cam.fx * p_cam[0] / p_cam[2] + cam.cx
        v_ref = cam.fy * p_cam[1] / p_cam[2] + cam.cy
        u, v = _core.project_road_point(cam, x, y)
        assert u == pytest.approx(u_ref, abs=1e-9) and v == pytest.approx(v_ref, abs=1e-9)
    # Tilting the camera down moves the image content up: the same road point gets a smaller v.
    assert _core.project_road_point(cam, 15.0, 0.0)[1] < _core.project_road_point(_camera(), 15.0, 0.0)[1]


def _bev(res=0.1, ss=1):
    b = _core.BevConfig()
    b.res, b.x_min, b.x_max, b.y_min, b.y_max, b.supersample = res, 5.0, 25.0, -4.0, 4.0, ss
    return b


def test_bev_map_cell_centres_sample_their_road_point():
    cam, bev = _camera(0.0185), _bev()
    m = _core.build_bev_map(cam, bev)
    assert (m["rows"], m["cols"]) == (200, 80)
    for r, c in [(0, 0), (57, 13), (150, 40), (199, 79)]:
        x = m["x_max"] - (r + 0.5) * m["res"]
        y = m["y_max"] - (c + 0.5) * m["res"]
        uv = _core.project_road_point(cam, x, y)
        inside = uv is not None and 0 <= uv[0] <= cam.width - 1 and 0 <= uv[1] <= cam.height_px - 1
        assert bool(m["valid"][r, c]) == inside
        if inside:
            assert m["map_u"][0, r, c] == pytest.approx(uv[0], abs=1e-3)
            assert m["map_v"][0, r, c] == pytest.approx(uv[1], abs=1e-3)
    # Near corners fall outside a KITTI image (its field of view at 5 m is +-4.3 m wide at most).
    assert not m["valid"][199, 0] and not m["valid"][199, 79]
    assert m["valid"][0].all()  # at 25 m the whole +-4 m fits
    assert len(m["cells"]) == int(m["valid"].sum())


@pytest.mark.parametrize("x,y", [(8.0, 0.0), (12.35, -1.55), (19.0, 2.2)])
def test_a_marked_road_point_lands_in_its_bev_cell(x, y):
    """Paint a bright spot at the image of a road point; the BEV's brightest cell is that point's."""
    cam, bev = _camera(0.02), _bev(ss=4)
    u, v = _core.project_road_point(cam, x, y)
    img = np.full((cam.height_px, cam.width), 40, np.uint8)
    uu, vv = np.meshgrid(np.arange(cam.width), np.arange(cam.height_px))
    # The spot is about one cell wide on the road (a cell's footprint in pixels at that range).
    sx = cam.fx * 0.05 / x
    sy = cam.fy * cam.height * 0.05 / x**2
    spot = np.exp(-0.5 * (((uu - u) / max(sx, 0.7)) ** 2 + ((vv - v) / max(sy, 0.7)) ** 2))
    img = np.clip(img + 200 * spot, 0, 255).astype(np.uint8)
    cfg = _core.OdometryConfig()
    cfg.camera, cfg.bev, cfg.device = cam, bev, _core.Device.cpu
    odo = _core.Odometry(cfg, np.zeros((0, 3), np.float32))
    odo.load_frame(np.ascontiguousarray(img), 0)
    b = odo.bev(0)
    r, c = np.unravel_index(np.argmax(b), b.shape)
    r_expected = (25.0 - x) / 0.1 - 0.5
    c_expected = (4.0 - y) / 0.1 - 0.5
    assert abs(r - r_expected) <= 1.0 and abs(c - c_expected) <= 1.0, (r, c, r_expected, c_expected)


def test_image_mode_is_the_identity_grid():
    cam = _camera()
    cam.pitch = math.pi / 2
    b = _core.BevConfig()
    b.mode = _core.BevMode.image
    m = _core.build_bev_map(cam, b)
    assert (m["rows"], m["cols"]) == (cam.height_px, cam.width) and m["taps"] == 1
    assert m["res"] == pytest.approx(cam.height / cam.fx)
    rr, cc = np.mgrid[0:cam.height_px, 0:cam.width]
    np.testing.assert_array_equal(m["map_u"][0], cc.astype(np.float32))
    np.testing.assert_array_equal(m["map_v"][0], rr.astype(np.float32))
    # The principal point is the vehicle origin: x(row) = (cy - row) * res.
    r0 = int(round(cam.cy))
    assert m["x_max"] - (r0 + 0.5) * m["res"] == pytest.approx((cam.cy - r0) * m["res"], abs=1e-6)


def _camera_and_bev(mode: str):
    """A KITTI-like road camera and its default BEV, or (mode "image") the same camera looking straight down."""
    cam = _camera(pitch=0.02)
    b = _core.BevConfig()
    if mode == "image":
        cam.pitch = math.pi / 2
        b.mode = _core.BevMode.image
    return cam, b


@pytest.mark.parametrize("mode", ["project", "image"])
def test_the_vehicles_own_rows_are_never_read(mode):
    """camera.vehicle_rows: no valid cell's tap reads the rows at the image's bottom that show the vehicle (its
    bonnet), the bilinear sample's second row included; the cells that would are invalid, the rest as before;
    a value the image cannot hold is a ConfigError naming the field."""
    from egoga.errors import ConfigError

    cam, b = _camera_and_bev(mode)
    full = _core.build_bev_map(cam, b)
    cam.vehicle_rows = 40
    m = _core.build_bev_map(cam, b)
    valid = m["valid"].astype(bool)
    assert 0 < valid.sum() < full["valid"].astype(bool).sum()
    assert np.floor(m["map_v"][:, valid]).max() + 1 <= cam.height_px - 41  # the last scene row, 329
    kept = valid & full["valid"].astype(bool)
    np.testing.assert_array_equal(valid, kept)  # nothing new becomes valid
    inside = np.floor(full["map_v"]).max(axis=0) + 1 <= cam.height_px - 41  # cells whose taps all lie above
    assert np.all(valid[full["valid"].astype(bool) & inside])
    for bad in (-1, cam.height_px - 1):
        cam.vehicle_rows = bad
        with pytest.raises(ConfigError, match="vehicle_rows"):
            _core.build_bev_map(cam, b)


def _taps_read(m, mask, cells):
    """For each of `cells` (flat indices), whether every tap's bilinear sample (sample_u8: int(x) and int(x) + 1,
    int(x) clamped to size - 2) reads only pixels `mask` marks as the scene."""
    h, w = mask.shape
    u = m["map_u"].reshape(m["taps"], -1)[:, cells]
    v = m["map_v"].reshape(m["taps"], -1)[:, cells]
    iu, iv = np.minimum(u.astype(int), w - 2), np.minimum(v.astype(int), h - 2)
    ok = np.ones(len(cells), bool)
    for a in (0, 1):
        for b in (0, 1):
            ok &= (mask[iv + a, iu + b] != 0).all(axis=0)
    return ok


@pytest.mark.parametrize("mode", ["project", "image"])
def test_the_scene_masks_vehicle_pixels_are_never_read(mode):
    """camera.scene_mask (0 where a pixel shows the vehicle: a bonnet's curved edge, a box): no valid cell's tap
    reads such a pixel, its bilinear neighbours included; every cell whose taps all read the scene stays valid,
    and nothing new becomes valid. vehicle_rows is the same rule: a mask 0 on the bottom 40 rows gives the map
    of vehicle_rows = 40, and both together the map of their union."""
    cam, b = _camera_and_bev(mode)
    full = _core.build_bev_map(cam, b)
    h, w = cam.height_px, cam.width
    rr, cc = np.mgrid[0:h, 0:w]
    mask = np.full((h, w), 255, np.uint8)
    mask[rr >= h - 60 + np.rint(40 * ((cc - w / 2) / (w / 2)) ** 2)] = 0  # a curved bonnet: 60 rows high mid-image
    mask[250:280, 300:420] = 0  # and a box on the road
    cam.scene_mask = mask
    m = _core.build_bev_map(cam, b)
    valid, was = m["valid"].astype(bool).ravel(), full["valid"].astype(bool).ravel()
    assert 0 < valid.sum() < was.sum()
    assert not np.any(valid & ~was)  # nothing new becomes valid
    assert _taps_read(m, mask, np.flatnonzero(valid)).all()
    np.testing.assert_array_equal(valid, was & _taps_read(full, mask, np.arange(valid.size)))
    # vehicle_rows and a mask of the same rows: one rule
    rows_mask = np.full((h, w), 255, np.uint8)
    rows_mask[h - 40:] = 0
    cam.scene_mask = None
    cam.vehicle_rows = 40
    by_rows = _core.build_bev_map(cam, b)
    cam.vehicle_rows = 0
    cam.scene_mask = rows_mask
    by_mask = _core.build_bev_map(cam, b)
    for key in ("valid", "map_u", "map_v", "cells"):
        np.testing.assert_array_equal(by_rows[key], by_mask[key])
    cam.scene_mask = mask
    cam.vehicle_rows = 40
    both = _core.build_bev_map(cam, b)
    cam.vehicle_rows = 0
    cam.scene_mask = np.minimum(mask, rows_mask)
    np.testing.assert_array_equal(both["valid"], _core.build_bev_map(cam, b)["valid"])


def test_a_scene_mask_the_camera_cannot_take_is_a_config_error():
    """The core's camera check: a mask of another size than the image, or one with no scene left, is a
    ConfigError saying which; None clears it."""
    from egoga.errors import ConfigError

    cam = _camera(pitch=0.02)
    b = _core.BevConfig()
    cam.scene_mask = np.full((cam.height_px - 1, cam.width), 255, np.uint8)
    with pytest.raises(ConfigError, match=r"scene_mask must hold one byte per pixel of the 1226x370 image"):
        _core.build_bev_map(cam, b)
    cam.scene_mask = np.zeros((cam.height_px, cam.width), np.uint8)
    with pytest.raises(ConfigError, match=r"scene_mask marks every pixel as the vehicle"):
        _core.build_bev_map(cam, b)
    cam.scene_mask = None
    assert cam.scene_mask is None and _core.build_bev_map(cam, b)["cells"].size > 0
