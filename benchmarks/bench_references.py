"""Where the images and the ground truth disagree, measured without egoga's search: the two limits of the
shared KITTI subsets (docs/PERFORMANCE.md, "The speed gate, and the two limits measured again").

    python benchmarks/bench_references.py --root ../shared/data/kitti --run RUN_DIR --sequences 00,01,06,07

RUN_DIR holds default `egoga run` folders RUN_DIR/<seq> (frames.csv). Per subset:

* **yaw scale**: the least-squares slope of (yaw - ground truth's yaw) on the ground truth's yaw per pair,
  in the mounting's vehicle axes, and the summed yaw over the turning pairs (over 0.3 deg a pair), for
  egoga's run and for every reference trajectory ROOT/results/KITTI_<seq>_<NAME>.txt (e.g. ORB-SLAM2
  stereo). A yaw read too large in a turn has a positive slope.
* **focal length** (``--focal``): the essential matrix of each turning pair refitted (Sampson distance,
  soft-L1, on the five-point inliers; egoga.rotation.essential_residuals) with the focal length scaled
  by 0.98-1.02: the summed rotation angle against the ground truth's, so the focal length that would
  make the images agree with it.
* **road scale** (``--road``): the monocular cue libviso2's VISO2-M uses, independent of the BEV: corners
  on the road ahead (5-25 m, |y| < 3 m) tracked, triangulated with the pair's essential matrix, a
  plane fitted (median height, then iterated least squares), the camera height 1.65 m over the plane's
  distance giving the pair's translation. Printed: its path over the ground truth's and egoga's run's.
* **ground truth's timing** (``--timing``): the pairs at the start over which the ground truth's relative
  rotation does not change (to ``STILL_DEG``: a pose filter not yet settled, its motion extrapolated),
  and, over the pairs after them, the least-squares fit of (yaw - ground truth's yaw) on (1, the ground
  truth's yaw, its central difference): a bias, a slope and the time, in frames, by which the images
  lead the ground truth's poses, for egoga's run and for every reference trajectory. Then the devkit
  r_err (10-50 m segments) of egoga's yaw alone (the ground truth's translation, pitch and roll
  changes, unlifted): over all segments, over those starting after the settled start, and with the yaw
  moved back by that lead (each yaw less lead times the ground truth's central difference).
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import least_squares

from egoga import config as config_mod
from egoga import formats, metrics, trajectory
from egoga.datasets import open_dataset
from egoga.rotation import ImageRotation, _angle, _exp_so3, essential_residuals

TURN = np.radians(0.3)  # a pair turning more than this counts as turning
HEIGHT = 1.65  # KITTI's documented camera height [m]
STILL_DEG = 0.002  # consecutive ground-truth rotations closer than this [deg] count as not changing
LENGTHS = (10, 20, 30, 40, 50)  # the segment lengths of the shared subsets [m]


def _vehicle_angles(T: np.ndarray, T_vc: np.ndarray, n: int) -> np.ndarray:
    """(n, 3) yaw, pitch, roll changes of the first n pairs of KITTI poses T, in the mounting's vehicle axes."""
    return trajectory.kitti_to_vehicle_rotations(T[: n + 1], T_vc)


def _slope(gt_yaw: np.ndarray, yaw: np.ndarray) -> float:
    return float(np.linalg.lstsq(np.column_stack([gt_yaw, np.ones_like(gt_yaw)]), yaw - gt_yaw, rcond=None)[0][0])


def settled(gt: np.ndarray) -> int:
    """The number of pairs at the start over which the rotation changes (n, 3) [rad] stay the same (to
    STILL_DEG per component between consecutive pairs): 1 when the second pair already differs."""
    step = np.degrees(np.abs(np.diff(gt, axis=0))).max(axis=1)
    moved = np.nonzero(step > STILL_DEG)[0]
    return int(moved[0]) + 1 if len(moved) else len(gt)


def timing_fit(gt_yaw: np.ndarray, yaw: np.ndarray) -> tuple[float, float, float]:
    """(bias [rad], slope, lead [frames]) of yaw - gt_yaw on (1, gt_yaw, central difference of gt_yaw)."""
    A = np.column_stack([np.ones_like(gt_yaw), gt_yaw, np.gradient(gt_yaw)])
    c = np.linalg.lstsq(A, yaw - gt_yaw, rcond=None)[0]
    return float(c[0]), float(c[1]), float(c[2])


def _yaw_only_r_err(G: np.ndarray, T_vc: np.ndarray, yaw: np.ndarray, first: int = 0) -> float:
    """Devkit r_err [deg/100 m] of the ground truth's motion with its yaw changes replaced by `yaw`, over
    the segments starting at frame `first` or later."""
    n = len(yaw)
    m = trajectory.kitti_to_vehicle_motions(G[: n + 1], T_vc)
    ang = _vehicle_angles(G, T_vc, n)
    T = trajectory.lift_to_kitti(np.column_stack([m[:, :2], yaw]), ang[:, 1], ang[:, 2], T_vc)
    seg = metrics.kitti_segments(G[: n + 1, :3, :], T, LENGTHS)
    keep = seg["first"] >= first
    return float(np.degrees(seg["r_err"][keep]).mean() * 100) if keep.any() else float("nan")


def _timing(G: np.ndarray, T_vc: np.ndarray, gt: np.ndarray, yaw: np.ndarray, refs: dict) -> None:
    k0 = settled(gt)
    print(f"  ground truth's rotation the same over the first {k0} pairs")
    k0 = k0 if k0 > 1 else 0  # one pair: nothing to leave out
    lead = timing_fit(gt[k0:, 0], yaw[k0:])[2]
    for name, y in {"egoga": yaw, **refs}.items():
        b, sl, ld = timing_fit(gt[k0:, 0], y[k0:])
        print(f"  {name}: after them, yaw error bias {np.degrees(b):+.4f} deg/pair, slope {sl:+.4f}, "
              f"images lead the poses by {ld:+.3f} frames")
    back = yaw - lead * np.gradient(gt[:, 0])
    print(f"  egoga's yaw alone, r_err [deg/100 m]: all segments {_yaw_only_r_err(G, T_vc, yaw):.2f}; "
          f"from frame {k0} on {_yaw_only_r_err(G, T_vc, yaw, k0):.2f}; moved back by the lead "
          f"{_yaw_only_r_err(G, T_vc, back):.2f}; both {_yaw_only_r_err(G, T_vc, back, k0):.2f}")


def _essential(fe: ImageRotation, q0, q1):
    """The pair's rotation (the essential matrix's nearer the identity, as the front end takes it), the
    translation's direction (ImageRotation.forward_sign: more inliers in front of both cameras) and the
    inliers."""
    found = fe.essential(q0, q1)
    if found is None:
        return None
    E, mask = found
    keep = mask.ravel() > 0
    R1, R2, t = cv2.decomposeEssentialMat(E)
    R = R1 if _angle(R1) <= _angle(R2) else R2
    x1 = np.hstack([q0[keep], np.ones((keep.sum(), 1))]) @ fe.K_inv.T
    x2 = np.hstack([q1[keep], np.ones((keep.sum(), 1))]) @ fe.K_inv.T
    return R, ImageRotation.forward_sign(R, t.ravel(), x1, x2), keep


def _focal_angles(fe: ImageRotation, q0, q1, R, t, scales) -> list[float]:
    """The pair's rotation angle refitted with the focal length times each of `scales`."""
    out = []
    for s in scales:
        K = fe.K.copy()
        K[0, 0] *= s
        K[1, 1] *= s
        Ki = np.linalg.inv(K)
        x1 = np.hstack([q0, np.ones((len(q0), 1))]) @ Ki.T
        x2 = np.hstack([q1, np.ones((len(q1), 1))]) @ Ki.T
        sol = least_squares(essential_residuals(R, t, x1, x2, K[0, 0]), np.zeros(5), loss="soft_l1",
                            f_scale=0.5, x_scale=1e-3)
        out.append(_angle(_exp_so3(sol.x[:3]) @ R))
    return out


def _road_translation(road: ImageRotation, a, b, mask, R, t) -> float:
    """|t| [m] of one pair: `road` tracks more, weaker corners on the road ahead than the front end does
    (400 at quality 0.001, window 15 px), and ImageRotation.road_distance triangulates them and fits the
    plane at `road`'s height (NaN when too few)."""
    r0, r1 = road.tracks(a, b, mask=mask, quality=0.001, min_distance=5)
    return road.road_distance(r0, r1, R, t, a.shape)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", required=True)
    ap.add_argument("--run", required=True, help="folder of default egoga runs, one per sequence")
    ap.add_argument("--sequences", default="00,01,06,07")
    ap.add_argument("--focal", action="store_true", help="refit the turning pairs at scaled focal lengths")
    ap.add_argument("--road", action="store_true", help="the road-point triangulation scale")
    ap.add_argument("--timing", action="store_true", help="the ground truth's settled start and time lead")
    args = ap.parse_args(argv)
    root, scales = Path(args.root), (0.98, 0.99, 1.0, 1.01, 1.02)
    cv2.setNumThreads(1)
    for seq in args.sequences.split(","):
        ds = open_dataset("kitti", root=root, sequence=seq)
        cam = config_mod.resolve_camera(config_mod.load_config(None, {"device": "cpu"}), ds.camera)
        T_vc = config_mod.T_vehicle_camera(cam)
        rows = list(csv.DictReader(open(Path(args.run) / seq / f"{seq}_frames.csv")))[1:]
        n = len(rows)
        G = trajectory.to_homogeneous(ds.gt_T_world_cam)
        gt = _vehicle_angles(G, T_vc, n)
        th, dp, dr = (np.array([float(r[k]) for r in rows]) for k in ("dtheta", "dpitch", "droll"))
        yaw = trajectory.align_axes(th, dp, dr, cam.axes_pitch)[0]
        turn = np.abs(gt[:, 0]) > TURN
        print(f"{seq}: {n} pairs, {turn.sum()} turning, ground truth's turn {np.degrees(gt[turn, 0].sum()):+.2f} deg")
        print(f"  egoga: yaw-error slope on the yaw {_slope(gt[:, 0], yaw):+.4f}, "
              f"turn {np.degrees(yaw[turn].sum()):+.2f}")
        refs = {}
        for ref in sorted((root / "results").glob(f"KITTI_{seq}_*.txt")):
            T = trajectory.to_homogeneous(formats.read_kitti_poses(ref))
            if len(T) > n:
                ry = _vehicle_angles(T, T_vc, n)[:, 0]
                refs[ref.stem.split("_", 2)[2]] = ry
                print(f"  {ref.stem.split('_', 2)[2]}: yaw-error slope {_slope(gt[:, 0], ry):+.4f}, "
                      f"turn {np.degrees(ry[turn].sum()):+.2f}")
        if args.timing:
            _timing(G, T_vc, gt, yaw, refs)
        if not (args.focal or args.road):
            continue
        fe = ImageRotation.for_camera(cam, T_vc)
        # asphalt corners, the plane at KITTI's documented height
        road_fe = ImageRotation(fe.K, fe.R_vc, features=400, window_px=15, fb_px=0.3, road_height=HEIGHT)
        mask = road_fe.road_mask(ds[0].image.shape)
        focal = np.zeros(len(scales))
        gt_angle, road, gt_t = 0.0, [], []
        for k in range(n):
            if not (args.road or turn[k]):
                continue
            a, b = ds[k].image, ds[k + 1].image
            q0, q1 = fe.tracks(a, b)
            found = _essential(fe, q0, q1) if len(q0) >= fe.min_inliers else None
            if found is None:
                continue
            R, t, keep = found
            rel = np.linalg.inv(G[k]) @ G[k + 1]
            if args.focal and turn[k]:
                focal += _focal_angles(fe, q0[keep], q1[keep], R, t, scales)
                gt_angle += _angle(rel[:3, :3])
            if args.road:
                road.append(_road_translation(road_fe, a, b, mask, R, t))
                gt_t.append(np.linalg.norm(rel[:3, 3]))
        if args.focal and gt_angle > 0:
            k_fit = np.interp(0.0, (focal / gt_angle - 1.0)[::-1], np.array(scales)[::-1])
            print("  focal x " + " / ".join(f"{s:.2f}" for s in scales) + ": turn over the ground truth's " +
                  " / ".join(f"{v / gt_angle:.4f}" for v in focal) + f"; it agrees at focal x {k_fit:.4f}")
        if args.road:
            road, gt_t = np.array(road), np.array(gt_t)
            ok = np.isfinite(road) & (gt_t > 0.3)
            est = sum(np.hypot(float(r["dx"]), float(r["dy"])) for r in rows)
            print(f"  road triangulation at {HEIGHT} m: path over the ground truth's "
                  f"{road[ok].sum() / gt_t[ok].sum():.4f} ({ok.sum()} pairs); egoga's run {est / gt_t.sum():.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
