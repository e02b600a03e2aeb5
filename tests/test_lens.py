"""Lens distortion (egoga.datasets.lens, the folder calibration's ``D:``): a lens that is no pinhole is
resampled onto one before anything else sees its frames; without its coefficients the motions come out
wrong with no error, which is what ``D:`` is for."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from egoga import formats
from egoga.datasets import FolderDataset
from egoga.datasets.lens import Undistortion
from egoga.datasets.synthetic import DEFAULT_CAMERA, SyntheticDataset
from egoga.errors import CalibrationError, ConfigError
from egoga.pipeline import OdometryPipeline

cv2 = pytest.importorskip("cv2")

BARREL = (-0.25, 0.06, 0.0, 0.0, 0.0)  # a wide lens's barrel distortion (OpenCV's k1 k2 p1 p2 k3)


def _K(cam) -> np.ndarray:
    return np.array([[cam.fx, 0.0, cam.cx], [0.0, cam.fy, cam.cy], [0.0, 0.0, 1.0]])


def test_a_ray_lands_on_the_pinholes_pixel():
    """A dot where the lens images a ray lands, after the undistortion, where the pinhole (the
    undistortion's own intrinsics) images it: to 0.1 px (a Gaussian dot's centroid; bilinear resampling)."""
    w, h = 620, 188
    K = _K(DEFAULT_CAMERA)
    u = Undistortion(DEFAULT_CAMERA.fx, DEFAULT_CAMERA.fy, DEFAULT_CAMERA.cx, DEFAULT_CAMERA.cy, BARREL, (w, h))
    assert 0.5 < u.fx / DEFAULT_CAMERA.fx < 1.0  # barrel, no pixel outside the lens's image: a wider pinhole
    vv, uu = np.mgrid[0:h, 0:w].astype(float)
    for ray in ((0.55, 0.18), (-0.6, 0.2), (0.1, -0.15), (0.0, 0.0)):
        lens_px = cv2.projectPoints(np.array([[ray[0], ray[1], 1.0]]), np.zeros(3), np.zeros(3), K,
                                    np.array(BARREL))[0].ravel()
        dot = 40.0 + 200.0 * np.exp(-((uu - lens_px[0]) ** 2 + (vv - lens_px[1]) ** 2) / (2 * 1.5 ** 2))
        out = u(np.round(dot).astype(np.uint8)).astype(float) - 40.0
        out[out < 20] = 0
        c = np.array([(out * uu).sum(), (out * vv).sum()]) / out.sum()
        want = np.array([u.fx * ray[0] + u.cx, u.fy * ray[1] + u.cy])
        np.testing.assert_allclose(c, want, atol=0.1)


def _distorted_log(tmp_path: Path, n: int = 30):
    """The synthetic road seen through a barrel lens: each lens pixel takes the ray the lens images there,
    from a wider pinhole rendering of the same drive; and the same drive through the pinhole itself."""
    cam = DEFAULT_CAMERA
    K, (w, h) = _K(cam), (cam.width, cam.height_px)
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = cv2.undistortPoints(np.stack([uu.ravel(), vv.ravel()], 1).reshape(-1, 1, 2), K,
                               np.array(BARREL)).reshape(h, w, 2)
    px = int(np.ceil(np.abs(rays[..., 0]).max() * cam.fx - w / 2)) + 8
    py = int(np.ceil(np.abs(rays[..., 1]).max() * cam.fy - h / 2)) + 8
    wide = replace(cam, width=w + 2 * px, height_px=h + 2 * py, cx=cam.cx + px, cy=cam.cy + py)
    mx = (rays[..., 0] * cam.fx + wide.cx).astype(np.float32)
    my = (rays[..., 1] * cam.fy + wide.cy).astype(np.float32)
    pinhole, through = SyntheticDataset(frames=n, seed=3), SyntheticDataset(frames=n, seed=3, camera=wide)
    calib = (f"K: {cam.fx} 0 {cam.cx} 0 {cam.fy} {cam.cy} 0 0 1\ncamera_height: {cam.height}\n"
             f"pitch: {cam.pitch}\nlever_arm: 0\n")
    poses = OdometryPipeline(pinhole, {"device": "cpu"}).gt_kitti_poses()
    roots = {}
    for name, frames, extra in (
            ("pinhole", (pinhole[i].image for i in range(n)), ""),
            ("lens", (cv2.remap(through[i].image, mx, my, cv2.INTER_LINEAR) for i in range(n)),
             "D: " + " ".join(map(str, BARREL)) + "\n"),
    ):
        root = tmp_path / name
        root.mkdir()
        for i, f in enumerate(frames):
            Image.fromarray(f).save(root / f"{i:04d}.png")
        (root / "times.txt").write_text("".join(f"{t:.6f}\n" for t in pinhole.timestamps))
        formats.write_kitti_poses(root / "poses.txt", poses)
        (root / "calib.txt").write_text(calib + extra)
        roots[name] = root
    return roots, calib


def test_a_distorted_log_runs_as_the_pinhole_with_its_coefficients(tmp_path):
    """The same drive through a barrel lens: with ``D:`` in the calibration the run reads as the pinhole
    camera's (forward bias under 3 mm a pair, t_err within 0.5 point of it); read as a pinhole (no ``D:``),
    the lens shortens every pair by about 1 % (over 8 mm a pair) and t_err at least doubles. The summary
    says which lens the frames came through."""
    roots, calib = _distorted_log(tmp_path)
    no_d = tmp_path / "lens_as_pinhole"
    no_d.mkdir()
    for p in roots["lens"].iterdir():
        (no_d / p.name).write_bytes(p.read_bytes())
    (no_d / "calib.txt").write_text(calib)
    # the synthetic road's own settings (as its CameraSpec sets them): no body pitch, a yaw the BEV pins
    cfg = {"device": "cpu", "odometry": {"accel_scale": 0.0}, "rotation": {"max_sigma_deg": 0.01}}
    runs = {}
    for name, root in (("pinhole", roots["pinhole"]), ("lens", roots["lens"]), ("as_pinhole", no_d)):
        with pytest.warns(UserWarning, match="built-in road motions"):
            runs[name] = OdometryPipeline(FolderDataset(root=root), cfg).run().summary
    bias = {k: s["per_frame_error"]["dx_mean_m"] for k, s in runs.items()}
    t_err = {k: s["kitti"]["t_err_pct"] for k, s in runs.items()}
    assert abs(bias["pinhole"]) < 0.003 and abs(bias["lens"]) < 0.003, bias
    assert t_err["lens"] < t_err["pinhole"] + 0.5, t_err
    assert bias["as_pinhole"] < -0.008 and t_err["as_pinhole"] > 2 * max(t_err["lens"], t_err["pinhole"]), (bias, t_err)
    lens = runs["lens"]["lens"]
    assert lens["D"] == list(BARREL) and lens["fx"] == DEFAULT_CAMERA.fx and runs["pinhole"]["lens"] is None


def test_a_folder_with_lens_coefficients_gives_pinhole_frames(tmp_path):
    """The folder's camera is the pinhole's (its intrinsics), each frame the undistorted one; coefficients
    that are all zero change nothing."""
    root = tmp_path / "log"
    root.mkdir()
    rng = np.random.default_rng(1)
    img = np.kron(rng.integers(0, 256, (16, 40)), np.ones((4, 4))).astype(np.uint8)
    for i in range(2):
        Image.fromarray(img).save(root / f"{i}.png")
    (root / "calib.txt").write_text("K: 150 0 80 0 150 32 0 0 1\nD: -0.2 0.05 0.001 -0.001\n")
    ds = FolderDataset(root=root)
    u = Undistortion(150, 150, 80, 32, (-0.2, 0.05, 0.001, -0.001), (160, 64))
    assert (ds.camera.fx, ds.camera.fy, ds.camera.cx, ds.camera.cy) == (u.fx, u.fy, u.cx, u.cy)
    np.testing.assert_array_equal(ds[1].image, u(img))
    assert ds.lens == {"D": [-0.2, 0.05, 0.001, -0.001], "fx": 150.0, "fy": 150.0, "cx": 80.0, "cy": 32.0}
    (root / "calib.txt").write_text("K: 150 0 80 0 150 32 0 0 1\nD: 0 0 0 0 0\n")
    ds = FolderDataset(root=root)
    assert ds.lens is None and ds.camera.fx == 150.0
    np.testing.assert_array_equal(ds[1].image, img)


@pytest.mark.parametrize("d, match", [
    ("0.1 0.2 0.3", r"D must hold 4, 5, 8, 12, 14 numbers .*got 3"),
    ("-0.2 nan 0 0", r"distortion coefficients D must be .* finite numbers"),
    ("-40 0 0 0 900", r"too far from a pinhole camera"),
])
def test_lens_coefficients_a_pinhole_cannot_take_name_the_calibration(tmp_path, d, match):
    root = tmp_path / "log"
    root.mkdir()
    Image.fromarray(np.full((64, 160), 128, np.uint8)).save(root / "0.png")
    (root / "calib.txt").write_text(f"K: 150 0 80 0 150 32 0 0 1\nD: {d}\n")
    with pytest.raises(CalibrationError, match=match) as ei:
        FolderDataset(root=root)
    assert ei.value.path == str(root / "calib.txt")


def test_an_undistortion_refuses_a_frame_of_another_size():
    u = Undistortion(150, 150, 80, 32, BARREL, (160, 64))
    with pytest.raises(ConfigError, match="for 160x64 frames, got 64x160"):
        u(np.zeros((160, 64), np.uint8))


def test_a_folders_scene_mask_is_undistorted_with_its_frames(tmp_path):
    """scene_mask: in a folder's calib.txt names a mask of the raw frames; where D: resamples the frames onto a
    pinhole the mask is resampled with them, and a pixel stays the scene only where every raw pixel it reads
    is: a frame white on the scene and black on a curved bonnet reads white wherever the undistorted mask says
    scene."""
    root = tmp_path / "log"
    root.mkdir()
    rr, cc = np.mgrid[0:64, 0:160]
    bonnet = rr >= 52 + np.rint(8 * ((cc - 80) / 80.0) ** 2)
    frame = np.where(bonnet, 0, 255).astype(np.uint8)
    for i in range(2):
        Image.fromarray(frame).save(root / f"{i}.png")
    Image.fromarray(np.where(bonnet, 0, 255).astype(np.uint8)).save(root / "bonnet mask.png")
    (root / "calib.txt").write_text("K: 150 0 80 0 150 32 0 0 1\nD: -0.2 0.05 0.001 -0.001\npitch: 0.05\n"
                                    "scene_mask: bonnet mask.png\n")
    ds = FolderDataset(root=root)
    mask = ds.camera.scene_mask_pixels()
    assert mask.shape == (64, 160) and 0 < (mask == 0).sum() < mask.size
    assert (ds[0].image[mask == 255] == 255).all()  # no scene pixel holds any of the bonnet
    assert (ds[0].image[mask == 0] < 255).all()  # and the mask no more than the bonnet (one pixel's border)
    (root / "calib.txt").write_text("K: 150 0 80 0 150 32 0 0 1\npitch: 0.05\nscene_mask: bonnet mask.png\n")
    plain = FolderDataset(root=root).camera
    assert plain.scene_mask == str((root / "bonnet mask.png").resolve())
    np.testing.assert_array_equal(plain.scene_mask_pixels() == 0, bonnet)
    for line, match in (("scene_mask: gone.png", r"cannot read .*gone\.png"), ("scene_mask:", r"names no file")):
        (root / "calib.txt").write_text(f"K: 150 0 80 0 150 32 0 0 1\npitch: 0.05\n{line}\n")
        with pytest.raises(CalibrationError, match=match):
            FolderDataset(root=root)
