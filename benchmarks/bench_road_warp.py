"""The cost's and the search's own error, on real road texture moved by an exact road motion.

Each KITTI frame k of a sequence, warped by the road plane's homography for a known forward motion d
(the default camera of the run: its intrinsics, mounting and calibrated height), is the pair's second
frame. On the road every pixel then moves exactly as the planar model says, so what the cost's
minimum and the GA miss there is their own error (the BEV's resampling, the bilinear sample, the GA's
convergence). Left out is everything a real pair adds: objects above the road, a road that is not one
plane, the body's pitching, lighting, the front end's rotation. So is everything that differs between
two real frames: the second frame here is interpolated from the first (OpenCV's warp, whose
coordinates are rounded to 1/32 px), so it shares the first's blur, aliasing and noise and has no
sharper view of the near road. What it bounds is the BEV's own resampling, its bilinear sample and the
search. The car pitches about the camera's centre, as the core's attitude genes do.

Three tables:
- the cost's minimum along dx (a 2 mm scan about d, a parabola through the lowest three) at d = 0.80,
  0.81, ..., 0.89 m: every tenth of a 0.10 m BEV cell, which shows pixel locking if there is any;
- the cost's minimum and one GA search (rotation genes locked at the truth, as the image front end
  hands them; absolute pitch and roll searched; seeded from a prior 5 % long) at 0.3, 0.8, 1.5 and
  2.5 m a pair;
- the GA at 0.8 m a pair on a road that is not one plane: a vertical curve (height c x² in vehicle k's
  frame, the car pitching with it, the pitch change locked at its truth), and on the plane with the
  locked pitch change 0.01 deg off, as the image front end's own noise puts it.

    python benchmarks/bench_road_warp.py --root ../shared/data/kitti --sequence 07

A fourth table, alone (``--sampling 2``), asks what the shared sampling hides: on the camera shrunk twice
by pixel area, the GA on pairs whose second frame is warped from the shrunk first frame (as above)
against pairs whose second frame is the full frame warped, then shrunk, so that each frame samples the
road on its own pixels and the second sees the near road more sharply.

Millimetres; mean and standard deviation over the frames.
"""
from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "python"))

#: Scan of the cost along dx about the truth: half-width and step [m].
SCAN_HALF, SCAN_STEP = 0.12, 0.002


def setup(root: str, sequence: str, frames: int):
    """(dataset, the run's C++ estimator, the run's image front end) of a default KITTI run: the front end
    holds the camera the estimator has (K, the mounting R_vc, the calibrated height) and the road's
    homography (egoga.rotation.ImageRotation)."""
    from egoga import config as config_mod
    from egoga.datasets import open_dataset
    from egoga.pipeline import OdometryPipeline

    ds = open_dataset("kitti", root=root, sequence=sequence, max_frames=frames)
    cfg = config_mod.load_config(None, {}, base=ds.config_defaults)
    pipe = OdometryPipeline(ds, cfg)
    rot = pipe.make_rotation()
    if rot is None or rot.road_height is None:
        raise SystemExit("the run's front end has no road distance (rotation.road_distance): no camera height")
    return ds, pipe.make_odometry(), rot


def road_homography(rot, dx: float) -> np.ndarray:
    """The homography that takes frame k's pixels of the road to frame k+1's after the vehicle moved dx
    forward: ImageRotation's road homography with no rotation and the camera's translation along the
    vehicle's x axis (points move by minus it)."""
    return rot._road_homography(np.eye(3), -(rot.R_vc.T @ np.array([1.0, 0.0, 0.0])), dx)


def warped(image: np.ndarray, H: np.ndarray) -> np.ndarray:
    """`image` as the moved camera sees its road (Lanczos resampling, so the warp adds no blur of its own)."""
    import cv2

    return cv2.warpPerspective(image, H, (image.shape[1], image.shape[0]), flags=cv2.INTER_LANCZOS4)


def pixel_rays(rot, shape: tuple[int, int]) -> np.ndarray:
    """Every pixel's viewing ray in the vehicle frame (N, 3), row by row: R_vc K^-1 (u, v, 1)."""
    rows, cols = shape
    uu, vv = np.meshgrid(np.arange(cols, dtype=float), np.arange(rows, dtype=float))
    return (rot.R_vc @ (rot.K_inv @ np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)]))).T


def project(rot, P: np.ndarray) -> np.ndarray:
    """Vehicle-frame points P (N, 3), taken from the camera centre, as homogeneous pixels (N, 3)."""
    return (rot.K @ (rot.R_vc.T @ P.T)).T


def curved_road_maps(rot, shape: tuple[int, int], dx: float, curvature: float) -> tuple[np.ndarray, np.ndarray, float]:
    """cv2.remap maps that give frame k+1 of a road whose height is ``curvature * x**2`` in vehicle k's
    frame (a sag for curvature > 0; a vertical curve of radius 1 / (2 curvature)), the car moved dx along
    it and pitched with it (its wheels on the road), the camera (the front end `rot`'s K, mounting and
    height) above the road; and that pitch change as the core's dpitch gene (down positive) [rad]. Rays
    that miss the road map outside."""
    from egoga.trajectory import rotation_matrix

    height = rot.road_height
    rays = pixel_rays(rot, shape)
    dpitch = -float(np.arctan(2.0 * curvature * dx))  # the road's slope under the car at k+1, nose up on a rise
    D = rays @ rotation_matrix(0.0, dpitch, 0.0).T
    C = np.array([dx, 0.0, height + curvature * dx * dx])
    # C + t D on z = curvature x^2
    a = curvature * D[:, 0] ** 2
    b = 2.0 * curvature * C[0] * D[:, 0] - D[:, 2]
    c0 = curvature * C[0] ** 2 - C[2]
    with np.errstate(invalid="ignore", divide="ignore"):
        if curvature == 0.0:
            t = -c0 / b
        else:
            root = np.sqrt(b * b - 4.0 * a * c0)
            t1, t2 = (-b - root) / (2.0 * a), (-b + root) / (2.0 * a)
            t = np.where((t1 > 0) & ((t1 < t2) | (t2 <= 0)), t1, t2)
        P = C + t[:, None] * D
        q = project(rot, P - np.array([0.0, 0.0, height]))
        mu, mv = (q[:, 0] / q[:, 2]).reshape(shape), (q[:, 1] / q[:, 2]).reshape(shape)
    bad = ~(t > 0).reshape(shape) | ~np.isfinite(mu) | ~np.isfinite(mv)
    mu[bad], mv[bad] = -1.0, -1.0
    return mu.astype(np.float32), mv.astype(np.float32), dpitch


def scan_minimum(odo, d: float) -> float:
    """The dx of the lowest cost about d in the loaded BEV slots 0 and 1 (the other genes zero)."""
    xs = d + np.arange(-SCAN_HALF, SCAN_HALF + 1e-9, SCAN_STEP)
    cands = np.zeros((len(xs), 3), np.float32)
    cands[:, 0] = xs
    cost = np.asarray(odo.evaluate(0, 1, cands)[0], float)
    i = int(np.clip(np.argmin(cost), 1, len(xs) - 2))
    y0, y1, y2 = cost[i - 1], cost[i], cost[i + 1]
    curv = y0 - 2.0 * y1 + y2
    return float(xs[i] + (0.5 * (y0 - y2) / curv * SCAN_STEP if curv > 0 else 0.0))


def errors(ds, odo, rot, d: float, frames, search: bool) -> tuple[np.ndarray, np.ndarray]:
    """Per frame: the scan's minimum minus d, and the GA's dx minus d (NaN unless `search`) [m]."""
    H = road_homography(rot, d)
    scan, ga = [], []
    for k in frames:
        image = ds[k].image
        odo.load_frame(image, 0)
        odo.load_frame(warped(image, H), 1)
        scan.append(scan_minimum(odo, d) - d)
        if search:  # locked rotation genes (1 | 2 | 4) at the truth, zero; seeded 5 % long
            ga.append(odo.search(0, 1, (1.05 * d, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), k + 1, 7)["motion"][0] - d)
        else:
            ga.append(np.nan)
    return np.array(scan), np.array(ga)


def curved_errors(ds, odo, rot, d: float, curvature: float, frames, dpitch_error: float = 0.0):
    """Per frame: the GA's dx minus d on the curved road (curved_road_maps) [m], the rotation genes
    locked at the truth (the pitch change `dpitch_error` [rad] off it), seeded 5 % long."""
    import cv2

    shape = ds[frames[0]].image.shape
    mu, mv, dpitch = curved_road_maps(rot, shape, d, curvature)
    out = []
    for k in frames:
        image = ds[k].image
        odo.load_frame(image, 0)
        odo.load_frame(cv2.remap(image, mu, mv, cv2.INTER_LANCZOS4, borderMode=cv2.BORDER_REPLICATE), 1)
        prior = (1.05 * d, 0.0, 0.0, 0.0, dpitch + dpitch_error, 0.0, 0.0)
        out.append(odo.search(0, 1, prior, k + 1, 7)["motion"][0] - d)
    return np.array(out)


def scaled_camera(camera, factor: int):
    """`camera` (a CameraSpec) for its images shrunk `factor` times by pixel area (`shrunk`): each pixel the
    mean of a factor x factor block of the full image, so pixel u of the shrunk image is centred at
    factor * u + (factor - 1) / 2 of the full one."""
    import dataclasses

    S = to_scaled(factor)  # the shrunk camera's K is S K
    return dataclasses.replace(camera, width=camera.width // factor, height_px=camera.height_px // factor,
                               fx=S[0, 0] * camera.fx, fy=S[1, 1] * camera.fy, cx=S[0, 0] * camera.cx + S[0, 2],
                               cy=S[1, 1] * camera.cy + S[1, 2])


def to_scaled(factor: int) -> np.ndarray:
    """The map of full-image pixels to the shrunk image's (scaled_camera), homogeneous."""
    off = 0.5 * (factor - 1) / factor
    return np.array([[1.0 / factor, 0.0, -off], [0.0, 1.0 / factor, -off], [0.0, 0.0, 1.0]])


def shrunk(image: np.ndarray, factor: int) -> np.ndarray:
    """`image` shrunk `factor` times by pixel area (float32; rows and columns past a whole block dropped)."""
    import cv2

    rows, cols = image.shape[0] // factor, image.shape[1] // factor
    return cv2.resize(image[: rows * factor, : cols * factor].astype(np.float32), (cols, rows),
                      interpolation=cv2.INTER_AREA)


def grey(image: np.ndarray) -> np.ndarray:
    """A float frame as the core takes it: rounded and clipped to 8 bits (Lanczos overshoots past 0 and 255,
    and a plain cast would wrap those pixels round)."""
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def scaled_odometry(ds, factor: int):
    """The run's C++ estimator (config, LUT) for the dataset's camera shrunk `factor` times (scaled_camera)."""
    from egoga import config as config_mod
    from egoga.pipeline import OdometryPipeline

    class Shrunk:  # the dataset as the pipeline reads it, with the shrunk camera
        camera = scaled_camera(ds.camera, factor)

        def __getattr__(self, name):
            return getattr(ds, name)

    cfg = config_mod.load_config(None, {}, base=ds.config_defaults)
    pipe = OdometryPipeline(Shrunk(), cfg)
    pipe.lut = OdometryPipeline(ds, cfg).build_lut()
    return pipe.make_odometry()


def sampling_errors(ds, odo, rot, d: float, frames, factor: int) -> tuple[np.ndarray, np.ndarray]:
    """Per frame, the GA's dx minus d [m] on the camera shrunk `factor` times (`odo`: scaled_odometry), for
    two second frames of one exact road motion d: shared, warped from the shrunk first frame (it carries
    that frame's blur and aliasing, as the other tables' pairs do); independent, the full frame warped and
    then shrunk, so each frame of the pair samples the road on its own pixels and the second sees the near
    road more sharply, as two real frames do (up to the full image's own resolution)."""
    import cv2

    H = road_homography(rot, d)
    S = to_scaled(factor)
    Hs = S @ H @ np.linalg.inv(S)
    shared, independent = [], []
    for k in frames:
        image = ds[k].image.astype(np.float32)
        first = shrunk(image, factor)
        seconds = (cv2.warpPerspective(first, Hs, (first.shape[1], first.shape[0]), flags=cv2.INTER_LANCZOS4),
                   shrunk(warped(image, H), factor))
        odo.load_frame(grey(first), 0)  # both pairs share the first frame's BEV; a search leaves the slots as they are
        for out, second in zip((shared, independent), seconds):
            odo.load_frame(grey(second), 1)
            out.append(odo.search(0, 1, (1.05 * d, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), k + 1, 7)["motion"][0] - d)
    return np.array(shared), np.array(independent)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", required=True, help="KITTI odometry root (sequences/NN/image_0, poses/)")
    ap.add_argument("--sequence", default="07")
    ap.add_argument("--frames", type=int, default=160, help="frames of the sequence read")
    ap.add_argument("--every", type=int, default=8, help="every this many frames is one base frame")
    ap.add_argument("--sampling", type=int, default=0, metavar="FACTOR",
                    help="only the sampling table: the camera shrunk FACTOR times, each frame of a pair sampled "
                         "on its own pixels or the second warped from the first")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    ds, odo, rot = setup(args.root, args.sequence, args.frames)
    frames = list(range(3, len(ds), args.every))
    print(f"KITTI {args.sequence}: {len(frames)} base frames, camera height {rot.road_height:.4f} m")
    if args.sampling:
        small = scaled_odometry(ds, args.sampling)
        print(f"\n| d [m], camera shrunk {args.sampling}x | GA, second frame warped from the first: mean / std "
              "[mm], median abs. [% of d] | GA, each frame sampled on its own pixels |\n|---|---|---|")
        for d in (0.3, 0.8, 1.5):
            cells = [f"{1e3 * g.mean():+.2f} / {1e3 * g.std():.2f}, {100 * np.median(np.abs(g)) / d:.2f}"
                     for g in sampling_errors(ds, small, rot, d, frames, args.sampling)]
            print(f"| {d:.1f} | {cells[0]} | {cells[1]} |", flush=True)
        return 0
    print("\n| d [m] | sub-cell | cost minimum: mean / std / max [mm] |\n|---|---|---|")
    for tenth in range(10):
        d = 0.80 + 0.01 * tenth
        e, _ = errors(ds, odo, rot, d, frames, search=False)
        print(f"| {d:.2f} | {tenth / 10:.1f} | {1e3 * e.mean():+.2f} / {1e3 * e.std():.2f} / "
              f"{1e3 * np.abs(e).max():.1f} |", flush=True)
    print("\n| d [m] | cost minimum: mean / std / max [mm] | GA: mean / std / max [mm] | GA mean, median abs. "
          "[% of d] |\n|---|---|---|---|")
    for d in (0.3, 0.8, 1.5, 2.5):
        e, g = errors(ds, odo, rot, d, frames, search=True)
        print(f"| {d:.1f} | {1e3 * e.mean():+.2f} / {1e3 * e.std():.2f} / {1e3 * np.abs(e).max():.1f} | "
              f"{1e3 * g.mean():+.2f} / {1e3 * g.std():.2f} / {1e3 * np.abs(g).max():.1f} | "
              f"{100 * g.mean() / d:+.2f}, {100 * np.median(np.abs(g)) / d:.2f} |", flush=True)
    d = 0.8
    print(f"\n| road profile, d = {d} m | locked pitch change off by [deg] | GA: mean / std [mm] | mean [% of d] |"
          "\n|---|---|---|---|")
    for curvature, off in ((0.0, 0.0), (0.0, -0.01), (0.0, 0.01), (2e-4, 0.0), (-2e-4, 0.0), (5e-4, 0.0),
                           (-5e-4, 0.0)):
        g = curved_errors(ds, odo, rot, d, curvature, frames, np.radians(off))
        kind = "sag" if curvature > 0 else "crest"
        name = "plane" if curvature == 0 else f"{kind}, radius {1 / (2 * abs(curvature)):.0f} m"
        print(f"| {name} | {off:+.2f} | {1e3 * g.mean():+.2f} / {1e3 * g.std():.2f} | {100 * g.mean() / d:+.2f} |",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
