"""Would the warp gain from knowing the road's vertical profile? An oracle with the ground truth's own.

The core's BEV takes the road ahead as one plane. A vertical curve breaks that: on a road of height
c x² the forward motion reads off by up to 2.4 % a pair (benchmarks/bench_road_warp.py). This script
asks whether a road-profile term in the warp would lower the real pairs' error, before one is built, by
flattening each frame's road in the image with a known profile and handing the core the flattened pair.

Flattening a frame k: the pixel where the nominal road plane's point (X, y) projects is given the image
at the road point (X, y, z_k(X)), z_k the road's height over the car's own tangent plane. A flattened
pair is then a plane pair whose camera pitch change is the car's less the road's slope change between
the two frames, so the locked pitch change handed to the core is dpitch + (slope_k - slope_k-1)
(pitch down positive; the road's slope up positive). Both frames of a pair take their profile from
one elevation profile, so they agree on every road point whatever its error. Any slope works if the
flattening and the pitch change use the same one: an error in it tilts both frames' roads alike and
leaves the pair a plane pair, off by h times the slope's change a pair. ``--slope-half 0`` takes none,
flattening every frame onto the plane normal to the poses' mean vehicle z, which leaves the car's pitch
on a grade to the core's pitch gene.

Two tables:
- ``--check``: on bench_road_warp's curved roads (real KITTI texture, heights 2e-4 x² and 5e-4 x², radii
  2.5 and 1 km, 0.8 m a pair, the GA as there), the GA's mean error raw and with both frames
  flattened by the true profile. It shows that the flattening and the pitch change's share are right.
- whole default runs with every frame flattened by the ground truth's profile: the elevation of the
  camera's path along its arc (the poses' mean vehicle z as up), the slope from the profile over +-3 m, the
  height ahead of frame k read on the same profile. The profile comes from the sequence's whole pose
  file, so it reaches past the subset's last frame (past the file's last pose it goes on along its last
  slope). ``-1`` flattens by the negated profile, a control of the sign. ``--profile RUN_DIR`` takes the
  profile from a default run's own frames.csv instead (run_profile: no ground truth, but the road ahead
  of a frame comes from the frames after it, so only a second pass over a log could use it). Heights are
  read along the arc straight ahead, so in a turn a point beside the path takes the arc's height at its
  distance.

Both resample with Lanczos (as bench_road_warp's warps do), so the flattening adds little blur.

    python benchmarks/bench_road_profile.py --root ../shared/data/kitti --check --sequence 07
    python benchmarks/bench_road_profile.py --root ../shared/data/kitti --sequences 07,00,06,01
"""
from __future__ import annotations

import argparse
import math
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_road_warp  # noqa: E402

SLOPE_HALF_M = 3.0  # the slope under the car: from the profile over +-3 m (slopes())


class Flattener:
    """cv2.remap maps that flatten a frame's road, for the camera of the run's front end `rot` (K, the
    mounting R_vc, the calibrated height): pixel u, where the nominal plane's point (X, y) projects, takes
    the image at (X, y, z(X)). Rays above the horizon, and X beyond 1.5 x_max (fading from x_max), are
    left as they are."""

    def __init__(self, rot, shape: tuple[int, int], x_max: float):
        self.rot, self.h = rot, float(rot.road_height)
        rows, cols = shape
        uu, vv = np.meshgrid(np.arange(cols, dtype=float), np.arange(rows, dtype=float))
        self.uu, self.vv, self.shape = uu.ravel(), vv.ravel(), shape
        D = bench_road_warp.pixel_rays(rot, shape)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(D[:, 2] < 0.0, -self.h / D[:, 2], np.nan)
        self.ground = np.isfinite(t)
        self.P0 = np.nan_to_num(t)[:, None] * D  # the plane's point, from the camera
        self.X = self.P0[:, 0]
        self.weight = np.where(self.ground, np.clip((1.5 * x_max - self.X) / (0.5 * x_max), 0.0, 1.0), 0.0)

    def maps(self, height, lateral: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """The maps for a road of height ``height(X)`` [m] (an array function; ``height(X, Y)`` with
        `lateral`) over the car's plane."""
        P = self.P0.copy()
        z = height(self.X, self.P0[:, 1]) if lateral else height(self.X)
        P[:, 2] = -self.h + self.weight * np.where(self.ground, z, 0.0)
        q = bench_road_warp.project(self.rot, P)
        with np.errstate(divide="ignore", invalid="ignore"):
            mu = np.where(self.ground, q[:, 0] / q[:, 2], self.uu)
            mv = np.where(self.ground, q[:, 1] / q[:, 2], self.vv)
        return mu.reshape(self.shape).astype(np.float32), mv.reshape(self.shape).astype(np.float32)

    @staticmethod
    def apply(image: np.ndarray, maps) -> np.ndarray:
        import cv2

        return np.ascontiguousarray(cv2.remap(image, maps[0], maps[1], cv2.INTER_LANCZOS4,
                                              borderMode=cv2.BORDER_REPLICATE))


class PathFrame:
    """The camera's path in the frame its elevation is read in: up is the poses' mean vehicle z axis, a
    point's position across it is the point less its height over the first pose, and the arc length s is
    the path's length across up."""

    def __init__(self, T_world_cam, T_vehicle_camera):
        from egoga import trajectory

        G = trajectory.to_homogeneous(T_world_cam)
        self.T_w_v = G @ trajectory.invert_se3(T_vehicle_camera)
        up = self.T_w_v[:, :3, 2].mean(axis=0)
        self.up = up / np.linalg.norm(up)
        self.p0 = G[0, :3, 3]
        p = G[:, :3, 3]
        self.e = self.height(p)
        self.across = self.flat(p)
        self.s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.across, axis=0), axis=1))])

    def height(self, p: np.ndarray) -> np.ndarray:
        return (p - self.p0) @ self.up

    def flat(self, p: np.ndarray) -> np.ndarray:
        return p - np.outer(self.height(p), self.up)


def elevation_profile(T_world_cam, T_vehicle_camera) -> tuple[np.ndarray, np.ndarray]:
    """(arc length s, elevation e) of the camera's path [m] (PathFrame)."""
    path = PathFrame(T_world_cam, T_vehicle_camera)
    return path.s, path.e


def slopes(s: np.ndarray, e: np.ndarray, half: float = SLOPE_HALF_M) -> np.ndarray:
    """The road's slope under each pose: the derivative at the pose of a parabola through the profile over
    +-half metres (a parabola, so that a window cut short at the profile's ends does not tilt it; half = 0:
    none, every frame's road flattened onto the level)."""
    out = np.zeros(len(s))
    if half <= 0.0:
        return out
    for k in range(len(s)):
        sel = np.flatnonzero(np.abs(s - s[k]) <= half)
        if len(sel) < 3:  # poses sparser than the window: the three nearest
            sel = np.argsort(np.abs(s - s[k]))[:3]
        out[k] = np.polyfit(s[sel] - s[k], e[sel], 2)[1]
    return out


def frame_height(s: np.ndarray, e: np.ndarray, slope: np.ndarray, i: int, X: np.ndarray) -> np.ndarray:
    """The road's height X ahead of pose i over the plane of its slope [m]: e(s_i + X) - e(s_i) - X slope_i.
    Past the profile's end it goes on along the last slope, one profile for every frame, so that two frames
    still agree on every road point."""
    return height_at(s, e, slope, i, s[i] + X, X)


def height_at(s, e, slope, i, at, X):
    """frame_height() of road points at arc positions `at` that lie X ahead of pose i."""
    ahead = np.where(at > s[-1], e[-1] + slope[-1] * (at - s[-1]), np.interp(at, s, e))
    return ahead - e[i] - X * slope[i]


class NearestArc(PathFrame):
    """Each road point's arc position as the nearest point of the camera's path (across the poses' up), so
    that a point beside the path in a turn takes the height of the path beside it, not of the arc straight
    ahead at its distance."""

    def __init__(self, T_world_cam, T_vehicle_camera):
        from scipy.spatial import cKDTree

        super().__init__(T_world_cam, T_vehicle_camera)
        t = np.gradient(self.across, axis=0)
        self.tangent = t / np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-9)
        self._tree = cKDTree

    def arc(self, i: int, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """The arc positions of the road points (X, Y, 0) of vehicle i, among the path's points from 10 m behind
        it to 80 m ahead (a drive that comes back to a place must not take the later pass)."""
        pts = (self.T_w_v[i] @ np.stack([X, Y, np.zeros_like(X), np.ones_like(X)]))[:3].T
        q = self.flat(pts)
        near = np.flatnonzero((self.s >= self.s[i] - 10.0) & (self.s <= self.s[i] + 80.0))
        _, j = self._tree(self.across[near]).query(q)
        j = near[j]
        return self.s[j] + np.einsum("ij,ij->i", q - self.across[j], self.tangent[j])


def run_profile(frames_csv, shift: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(arc length s, elevation e) per frame from a run's own frames.csv, no ground truth: the road's slope
    under frame k is the car's pitch in the world (the sum of the locked pitch changes) less its pitch over
    the road as the search found it (the ``pitch`` column: the attitude gene, the BEV's plane 5-25 m
    ahead), placed `shift` metres ahead of the frame; s sums the forward motions."""
    import csv

    with open(frames_csv, newline="") as f:
        rows = list(csv.DictReader(f))
    dx = np.array([0.0] + [abs(float(r["dx"])) for r in rows[1:]])
    world = np.concatenate([[0.0], np.cumsum([float(r["dpitch"]) for r in rows[1:]])])  # down positive
    over_road = np.array([float(r["pitch"]) for r in rows])
    road_slope = over_road - world  # up positive
    s = np.cumsum(dx)
    at = s + shift
    slope_at_s = np.interp(s, at, road_slope)
    e = np.concatenate([[0.0], np.cumsum(0.5 * (slope_at_s[1:] + slope_at_s[:-1]) * np.diff(s))])
    return s, e


def pitch_change_offset(slope: np.ndarray, i_prev: int, i: int) -> float:
    """What the flattened pair's pitch change adds to the camera's (pitch down positive): the road's slope
    change (up positive) from pose i_prev to pose i."""
    return float(slope[i] - slope[i_prev])


def check(root: str, sequence: str, frames_read: int = 160, every: int = 8, d: float = 0.8) -> list[dict]:
    """The --check table: the GA's mean error [% of d] on bench_road_warp's curved roads, raw and flattened."""
    import cv2

    ds, odo, rot = bench_road_warp.setup(root, sequence, frames_read)
    frames = list(range(3, len(ds), every))
    shape = ds[frames[0]].image.shape
    flat = Flattener(rot, shape, default_x_max(ds))
    rows = []
    for c in (0.0, 2e-4, -2e-4, 5e-4, -5e-4):
        mu, mv, dpitch = bench_road_warp.curved_road_maps(rot, shape, d, c)
        fm = flat.maps(lambda X, c=c: c * X * X)
        raw, flattened = [], []
        for k in frames:
            image = ds[k].image
            moved = cv2.remap(image, mu, mv, cv2.INTER_LANCZOS4, borderMode=cv2.BORDER_REPLICATE)
            for out, a, b, dp in ((raw, image, moved, dpitch),
                                  (flattened, flat.apply(image, fm), flat.apply(moved, fm), dpitch + 2.0 * c * d)):
                odo.load_frame(np.ascontiguousarray(a), 0)
                odo.load_frame(np.ascontiguousarray(b), 1)
                out.append(odo.search(0, 1, (1.05 * d, 0.0, 0.0, 0.0, dp, 0.0, 0.0), k + 1, 7)["motion"][0] - d)
        rows.append({"height_coeff": c, "radius_m": 1.0 / (2.0 * abs(c)) if c else math.inf,
                     "raw_pct": 100 * float(np.mean(raw)) / d, "raw_std_mm": 1e3 * float(np.std(raw)),
                     "flattened_pct": 100 * float(np.mean(flattened)) / d,
                     "flattened_std_mm": 1e3 * float(np.std(flattened)), "frames": len(frames)})
    return rows


def default_x_max(ds) -> float:
    """The default config's BEV x_max for `ds` [m]."""
    from egoga import config as config_mod

    return float(config_mod.load_config(None, {}, base=ds.config_defaults)["bev"]["x_max"])


def oracle_run(root: str, sequence: str, sign: float, slope_half: float = SLOPE_HALF_M, run_dir=None,
               shift: float = 0.0, seed: int | None = None, nearest: bool = False) -> dict:
    """A default run of `sequence` with every frame's road flattened by `sign` times the ground truth's
    profile (0: the default run), or the profile of the run in `run_dir` (run_profile, `shift`), over the
    slope of `slope_half` (slopes()), and its KITTI scores; `seed` overrides the GA's. With `nearest` (the
    ground truth's profile only) a road point's height is the path's nearest point's (NearestArc)."""
    from egoga import config as config_mod
    from egoga import formats
    from egoga.datasets import open_dataset
    from egoga.pipeline import OdometryPipeline

    ds = open_dataset("kitti", root=root, sequence=sequence)
    if ds.poses_path is None or ds.T_reference_camera is not None:
        raise SystemExit(f"{sequence}: the oracle needs camera 0's pose file")
    cfg = config_mod.load_config(None, {} if seed is None else {"ga": {"seed": seed}}, base=ds.config_defaults)
    pipe = OdometryPipeline(ds, cfg)
    arcs = None
    if run_dir is None:  # the whole pose file, so that the profile reaches past the subset's last frame
        poses = formats.read_kitti_poses(ds.poses_path)
        path = (NearestArc if nearest else PathFrame)(poses, pipe.T_vehicle_camera)
        s, e = path.s, path.e
        rows = np.asarray(ds.frame_numbers, int)  # frame k's pose in the file
        arcs = path if nearest else None
    else:
        s, e = run_profile(Path(run_dir) / f"{sequence}_frames.csv", shift)
        rows = np.arange(len(s))
    slope = slopes(s, e, slope_half)
    flat = Flattener(pipe.make_rotation(), ds[0].image.shape, float(cfg["bev"]["x_max"]))

    class Flattened:
        """The run's estimator, fed flattened frames and the flattened pairs' pitch changes."""

        def __init__(self, odo):
            self._odo, self._k = odo, 0

        def __getattr__(self, name):
            return getattr(self._odo, name)

        def register_frames(self, images, stamps, priors):
            ims, prs = [], []
            for image, prior in zip(images, priors):
                k = self._k  # frames arrive in order, each once
                self._k += 1
                if sign and arcs is not None:
                    maps = flat.maps(lambda X, Y, i=rows[k]: sign * height_at(s, e, slope, i, arcs.arc(i, X, Y), X),
                                     lateral=True)
                    image = flat.apply(image, maps)
                elif sign:
                    maps = flat.maps(lambda X, i=rows[k]: sign * frame_height(s, e, slope, i, X))
                    image = flat.apply(image, maps)
                ims.append(image)
                if prior is not None and k > 0 and not math.isnan(prior[1]):
                    offset = sign * pitch_change_offset(slope, rows[k - 1], rows[k])
                    prior = (prior[0], prior[1] + offset) + tuple(prior[2:])
                prs.append(prior)
            return self._odo.register_frames(ims, stamps, prs)

    make = pipe.make_odometry
    pipe.make_odometry = lambda: Flattened(make())
    r = pipe.run()
    k = r.summary["kitti"]
    return {"sequence": sequence, "sign": sign, "t_err": k["t_err_pct"], "r_err": k["r_err_deg_per_100m"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", required=True, help="KITTI odometry root (sequences/NN/image_0, poses/)")
    ap.add_argument("--check", action="store_true", help="the flattening on bench_road_warp's curved roads")
    ap.add_argument("--sequence", default="07", help="--check: the sequence whose frames are warped")
    ap.add_argument("--sequences", default="07,00,06,01", help="the oracle runs' sequences")
    ap.add_argument("--signs", default="0,1,-1", help="the oracle's profile times these (0: the default run)")
    ap.add_argument("--profile", default=None, help="a default run's folder, {seq} for the sequence (holding "
                    "<seq>_frames.csv, from egoga run --out): its own profile replaces the ground truth's")
    ap.add_argument("--shift", type=float, default=0.0, help="--profile: the slope sits this far ahead [m]")
    ap.add_argument("--seed", type=int, default=None, help="the GA's seed (default: the config's)")
    ap.add_argument("--nearest", action="store_true",
                    help="a road point's height from the path's nearest point, not the arc straight ahead")
    ap.add_argument("--slope-half", type=float, default=SLOPE_HALF_M,
                    help="the slope under the car over +- this [m]; 0: flatten onto the level")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    if args.check:
        print(f"KITTI {args.sequence}, 0.8 m a pair\n\n| road | GA raw: mean [% of d] / std [mm] | flattened: mean "
              "[% of d] / std [mm] |\n|---|---|---|")
        for r in check(args.root, args.sequence):
            c = r["height_coeff"]
            name = "plane" if c == 0 else f"{'sag' if c > 0 else 'crest'}, radius {r['radius_m']:.0f} m"
            print(f"| {name} | {r['raw_pct']:+.2f} / {r['raw_std_mm']:.1f} | {r['flattened_pct']:+.2f} / "
                  f"{r['flattened_std_mm']:.1f} |", flush=True)
        return 0
    signs = [float(v) for v in args.signs.split(",")]
    print("| sequence | " + " | ".join(f"profile x {v:g}: t_err % / r_err" for v in signs) + " |\n|---|"
          + "---|" * len(signs))
    for seq in args.sequences.split(","):
        run_dir = None if args.profile is None else Path(args.profile.replace("{seq}", seq))
        cells = [oracle_run(args.root, seq, v, args.slope_half, run_dir, args.shift, args.seed, args.nearest)
                 for v in signs]
        print(f"| {seq} | " + " | ".join(f"{c['t_err']:.2f} / {c['r_err']:.2f}" for c in cells) + " |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
