"""benchmarks/bench_road_profile.py's geometry, with no data: the flattening of a vertical curve, and the
profile, slope, height and pitch-change offset it reads from a pose file."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from conftest import load_benchmark
from egoga import config as config_mod
from egoga import trajectory
from egoga.datasets.base import CameraSpec

#: KITTI's camera 0 (the intrinsics of its calibration files), at the height and pitch of a road camera.
CAMERA = CameraSpec(width=1241, height_px=376, fx=718.856, fy=718.856, cx=607.19, cy=185.22, height=1.65,
                    pitch=0.0187)


def _front_end():
    """What the benchmarks read of the run's image front end: K, its inverse, the mounting R_vc, the height."""
    T_vc = config_mod.T_vehicle_camera(CAMERA)
    K = np.array([[CAMERA.fx, 0.0, CAMERA.cx], [0.0, CAMERA.fy, CAMERA.cy], [0.0, 0.0, 1.0]])
    return SimpleNamespace(K=K, K_inv=np.linalg.inv(K), R_vc=T_vc[:3, :3], road_height=CAMERA.height), T_vc


def test_a_flattened_vertical_curve_is_a_plane_pair():
    """On a vertical curve (height 5e-4 x², radius 1 km, 0.8 m a pair, the car pitching with it; the second
    frame from bench_road_warp.curved_road_maps) the two frames flattened by the road's profile are a plane
    pair with no pitch change, as the benchmark hands the core (the pitch change locked at dpitch + 2 c d,
    which is none). For every pixel of the second frame whose road point lies in the BEV (5-25 m,
    |y| <= 4 m), the curved pair's map composed with the flattening lands where the flattened first frame
    maps under the plane's motion: within 0.05 px at the median and 0.15 px everywhere (measured 0.028 and
    0.09 px, largest on the near road, where 1 mm is 0.05 px: bench_road_warp's car keeps its camera
    straight above its road point instead of along the road's normal, 1.3 mm forward at this curve). The
    curved pair misses the plane's map by 0.78-0.98 px. A flattening 10 % short misses by 0.11 px at the
    median, one of the wrong sign by 1.7 px. The flattening reaches 40 m here, so that no road point of the
    pair lies in its fade. A flat profile leaves the image as it is."""
    from scipy.ndimage import map_coordinates

    bench = load_benchmark("bench_road_profile")
    warp = load_benchmark("bench_road_warp")
    rot, _ = _front_end()
    shape = (CAMERA.height_px, CAMERA.width)
    flat = bench.Flattener(rot, shape, 40.0)
    in_bev = (flat.ground & (flat.X >= 5.0) & (flat.X <= 25.0) & (np.abs(flat.P0[:, 1]) <= 4.0)).reshape(shape)
    assert in_bev.sum() > 20000

    fu, fv = flat.maps(lambda X: 0.0 * X)
    grid_v, grid_u = np.mgrid[0:shape[0], 0:shape[1]]
    assert np.abs(fu - grid_u).max() < 1e-3 and np.abs(fv - grid_v).max() < 1e-3

    c, d = 5e-4, 0.8
    mu, mv, _ = warp.curved_road_maps(rot, shape, d, c)  # frame k+1 pixel -> frame k pixel
    pu, pv, _ = warp.curved_road_maps(rot, shape, d, 0.0)  # the plane pair, no pitch change

    def at(values, u, v):  # bilinear in double (cv2.remap rounds its coordinates to 1/32 px)
        return map_coordinates(values.astype(float), [v, u], order=1, mode="nearest")

    def miss(scale: float) -> np.ndarray:
        fu, fv = flat.maps(lambda X: scale * c * X * X)
        # flattened k+1 at u shows frame k at m(f(u)); the flattened k at m0(u) shows frame k at f(m0(u))
        lhs = np.stack([at(mu, fu, fv), at(mv, fu, fv)])
        rhs = np.stack([at(fu, pu, pv), at(fv, pu, pv)])
        return np.hypot(*(lhs - rhs))[in_bev]

    flattened = miss(1.0)
    assert np.median(np.hypot(mu - pu, mv - pv)[in_bev]) > 0.5
    assert np.median(flattened) < 0.05 and flattened.max() < 0.15
    assert np.median(miss(0.9)) > 0.08 and np.median(miss(-1.0)) > 1.0


def test_the_profile_of_a_vertical_curve_in_a_pose_file():
    """A drive of 150 m along a road of height c x² (c = 2e-4, a 2.5 km sag), the car pitching with the
    road, written as camera 0's poses: the benchmark's profile reads the road's height ahead of a frame over
    its slope as c X² (to 1 mm over 5-25 m ahead); the pitch-change offset it hands the core takes the
    road's slope change back out of the car's pitch change (their sum under 1e-5 rad, of 4e-4 a pair: a
    wrong sign or a share 3 % off fails); and past the profile's end the road goes on along its last slope."""
    bench = load_benchmark("bench_road_profile")
    _, T_vc = _front_end()
    c = 2e-4
    x = np.arange(0.0, 150.0, 1.0)
    T_w_v = np.tile(np.eye(4), (len(x), 1, 1))
    for k, xk in enumerate(x):
        T_w_v[k, :3, :3] = trajectory.rotation_matrix(0.0, -np.arctan(2.0 * c * xk), 0.0)  # nose up on a rise
        T_w_v[k, :3, 3] = (xk, 0.0, c * xk * xk)
    T_w_c = T_w_v @ T_vc

    s, e = bench.elevation_profile(T_w_c[:, :3, :], T_vc)
    slope = bench.slopes(s, e)
    X = np.linspace(5.0, 25.0, 21)
    for i in (10, 60, 110):
        np.testing.assert_allclose(bench.frame_height(s, e, slope, i, X), c * X * X, atol=1e-3)
    gt_dpitch = trajectory.kitti_to_vehicle_rotations(T_w_c[:, :3, :], T_vc)[:, 1]
    offsets = np.array([bench.pitch_change_offset(slope, k - 1, k) for k in range(1, len(x))])
    assert np.all(offsets > 3e-4)
    assert np.abs(offsets + gt_dpitch).max() < 1e-5
    # Past the profile's end the road goes on along its last slope, and the two frames of a pair agree on the
    # height of every road point there (a profile faded per frame did not: the artefact of a first version).
    end = len(x) - 1
    at = s[end] + np.array([2.0, 8.0, 20.0])  # points beyond the end, along the arc

    def world_height(i):  # a road point's height as frame i reads it, back in the profile's frame
        X = at - s[i]
        return e[i] + X * slope[i] + bench.frame_height(s, e, slope, i, X)

    np.testing.assert_allclose(world_height(end - 3), world_height(end - 2), atol=1e-12)
    beyond = bench.frame_height(s, e, slope, end - 2, np.array([10.0]))[0]
    assert 0.0 < beyond < c * 100.0  # a line under the parabola


def test_a_runs_own_profile_of_a_vertical_curve(tmp_path):
    """bench_road_profile.run_profile on a run's frames.csv along a 2.5 km sag (0.8 m a pair): the car's
    pitch in the world (the summed pitch changes: the road's slope under it, nose up on a rise, plus a body
    pitch that sways) less its pitch over the road (the body's, as the search finds it) is the road's slope,
    and its integral is the profile: the height 5-25 m ahead of a frame reads c X² to 2 mm (the road's slope
    taken with the wrong sign, or as the world pitch alone with the body's 0.2 deg sway left in, fails). The
    slope placed 10 m ahead moves the profile's slope by 2 c 10 and keeps its curvature."""
    bench = load_benchmark("bench_road_profile")
    c, d, n = 2e-4, 0.8, 120
    x = d * np.arange(n)
    body = np.radians(0.2) * np.sin(x / 7.0)  # down positive, the search's attitude over the road
    world = -np.arctan(2.0 * c * x) + body  # down positive
    lines = ["frame,dx,dpitch,pitch"] + [f"0,0.0,0.0,{float(body[0])!r}"]
    lines += [f"{k},{d!r},{float(world[k] - world[k - 1])!r},{float(body[k])!r}" for k in range(1, n)]
    path = tmp_path / "07_frames.csv"
    path.write_text("\n".join(lines) + "\n")

    s, e = bench.run_profile(path)
    np.testing.assert_allclose(s, x, atol=1e-9)
    slope = bench.slopes(s, e)
    X = np.linspace(5.0, 25.0, 21)
    for i in (10, 50, 80):
        np.testing.assert_allclose(bench.frame_height(s, e, slope, i, X), c * X * X, atol=2e-3)
    s10, e10 = bench.run_profile(path, shift=10.0)
    shifted = bench.frame_height(s10, e10, bench.slopes(s10, e10), 50, X)
    assert np.all(np.abs(shifted - c * X * X) < 2e-3)  # a parabola's curvature is the same 10 m on
    np.testing.assert_allclose(bench.slopes(s10, e10)[40] - bench.slopes(s, e)[40], -2.0 * c * 10.0, atol=1e-4)
    # the slope under sparse poses: three nearest, not none
    assert bench.slopes(s[::4], e[::4], 1.0)[20] > 0.0


def test_the_shrunk_camera_sees_the_full_cameras_road_motion():
    """bench_road_warp's sampling table: the camera shrunk twice (scaled_camera) has the full camera's road
    homography conjugated by the pixel map of `shrunk` (to_scaled), so the shared pair (warped in the shrunk
    image) and the independent pair (warped in the full image, then shrunk) show the same road motion; and
    `shrunk` puts the shrunk pixel u at 2u + 0.5 of the full image. A camera shrunk without the half-pixel
    shift of its centre sees every road point a quarter of a pixel off."""
    import dataclasses

    from egoga.rotation import ImageRotation

    warp = load_benchmark("bench_road_warp")
    T_vc = config_mod.T_vehicle_camera(CAMERA)
    full = ImageRotation.for_camera(CAMERA, T_vc, road_distance=True)
    small_cam = warp.scaled_camera(CAMERA, 2)
    assert (small_cam.width, small_cam.height_px) == (620, 188)
    small = ImageRotation.for_camera(small_cam, T_vc, road_distance=True)
    S = warp.to_scaled(2)

    def moved(H, u, v):
        q = H @ np.array([u, v, 1.0])
        return q[:2] / q[2]

    for d in (0.3, 1.5):
        conj = S @ warp.road_homography(full, d) @ np.linalg.inv(S)
        own = warp.road_homography(small, d)
        for u, v in ((100.0, 150.0), (310.0, 120.0), (550.0, 180.0)):  # road pixels of the shrunk image
            assert np.abs(moved(own, u, v) - moved(conj, u, v)).max() < 1e-6

    # Road points 6-20 m ahead project where the full camera's projection lands under the pixel map.
    naive = ImageRotation.for_camera(dataclasses.replace(small_cam, cx=CAMERA.cx / 2, cy=CAMERA.cy / 2), T_vc,
                                     road_distance=True)
    P = np.array([[6.0, 1.0, 0.0], [12.0, -2.0, 0.0], [20.0, 0.5, 0.0]]) - np.array([0.0, 0.0, CAMERA.height])

    def pixels(rot):
        q = warp.project(rot, P)
        return q[:, :2] / q[:, 2:]

    target = (np.hstack([pixels(full), np.ones((3, 1))]) @ S.T)[:, :2]
    assert np.abs(pixels(small) - target).max() < 1e-9
    assert np.allclose(pixels(naive) - target, 0.25, atol=1e-9)  # the half-pixel shift of the centre, halved

    # `shrunk` itself puts its pixels where the pixel map says: grey = 3 u + 5 v of the full image.
    uu, vv = np.meshgrid(np.arange(40, dtype=np.float32), np.arange(6, dtype=np.float32))
    out = warp.shrunk(3.0 * uu + 5.0 * vv, 2)
    assert out.shape == (3, 20)
    v_s, u_s = np.mgrid[0:3, 0:20]
    full_uv = np.linalg.inv(S) @ np.stack([u_s.ravel(), v_s.ravel(), np.ones(u_s.size)])
    assert np.allclose(out.ravel(), 3.0 * full_uv[0] + 5.0 * full_uv[1])
    # and what the core is handed is rounded and clipped, not wrapped
    assert list(warp.grey(np.array([-2.0, 0.4, 254.6, 294.9]))) == [0, 0, 255, 255]
