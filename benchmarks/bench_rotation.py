"""Throughput of the image rotation front end (egoga.rotation) on a real sequence, by how it is spread
over the CPU: Python threads (OpenCV's own threads on or off) or worker processes.

    python benchmarks/bench_rotation.py --root ../shared/data/kitti --sequence 07 --workers 16

One line per variant: pairs/s over every pair of the sequence (frames decoded first), and the result
is checked to be the same rotations in every variant.

    python benchmarks/bench_rotation.py --root ../shared/data/kitti --accuracy 00,01,06,07 --windows 21,11

The tracking window's trade-off instead: per window size, the per-pair rotation errors against the
ground truth (mean |.| of yaw, pitch and roll changes in the vehicle frame, pairs that pass the
sigma gate, with their bias and std) and the time per pair on one OpenCV thread, over every pair of
each sequence; ``--skip 13`` leaves each sequence's first 13 pairs unscored.

    python benchmarks/bench_rotation.py --root ../shared/data/kitti --gt-fit 01,07

Whether the images agree with the ground truth's rotations: every other pair's essential-matrix
inliers fitted by least squares on the Sampson distance with the rotation free (5 parameters), held
at the ground truth's (the translation's direction free, 2 parameters), and with only its yaw held.
Printed: the RMS residual [px], the median rise of the sum of squares in units of the free fit's mean
square (a rise of a few is noise; hundreds mean the tracks reject the held rotation), and the mean
angle between the free and the ground truth's rotation, in all and about the camera's y axis.

    python benchmarks/bench_rotation.py --root ../shared/data/kitti --direction 00,01,06,07

Whether the pair's translation direction, held where the car's motion says it lies, takes the per-sequence
biases out of the rotation changes (the five-point fit trades a rotation for a shift of the direction of
travel along each axis): the front end's inliers of every pair refitted on the Sampson distance with the
direction's elevation held at the mounting pitch or at the ground truth's, with its azimuth following the
car's kinematics (the core's ``kinematic_dy``, as the default's lateral motion: the vehicle origin
``lever_arm`` ahead of a rear axle that does not slide, turned ``crab_angle``; the pair's forward motion is the
ground truth's), and with the whole direction at the ground truth's. Printed per sequence and fit: the bias and
mean |error| of the yaw, pitch and roll changes against the ground truth [millidegrees a pair].

    python benchmarks/bench_rotation.py --root ../shared/data/kitti --closure 07,00

The front end's own noise, with no ground truth: for frames k = 0, 2, 4, ... the rotation from frame k
to k+2 against the composition of the two pairs' (k to k+1, then k+1 to k+2), each split into yaw,
pitch and roll as the front end splits it, over pairs that pass the run's sigma gate
(rotation.max_sigma_deg, 0.03 deg on a real road; the pipeline's grey-level matching of the second
frame is not applied). Printed per sequence: the closure's std and robust std (1.4826 MAD) in yaw,
pitch and roll [deg], its largest value, and its robust std over the median of what the three fits'
own first-order sigmas predict for it (sqrt(s01^2 + s12^2 + s02^2)).
What the closure does not see: an error that telescopes (one frame's own offset, which its two pairs
share with opposite signs) and an error proportional to the motion (a bias, an angle leaking into
another axis) both cancel in it, while both enter a pair's change in full. So it gives a floor of the
pairs' noise: at most its std over sqrt(2) if the three errors are independent, and less in
proportion as the skip pair, twice the baseline, is noisier than a pair.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from egoga import config as config_mod
from egoga.datasets import open_dataset
from egoga.rotation import ImageRotation
from egoga.trajectory import rotation_angles, rotation_matrix

_FE = None


def _init(K, R_vc, cv_threads):
    global _FE
    cv2.setNumThreads(cv_threads)
    _FE = ImageRotation(K, R_vc)


def _estimate(ab):
    e = _FE.estimate(*ab)
    return None if e is None else e.as_prior()


def accuracy(root: str, sequences: list[str], windows: list[int], skip: int = 0) -> list[dict]:
    """Per-pair rotation errors and time per pair for each Lucas-Kanade window size (see the module doc);
    the first ``skip`` pairs of each sequence are estimated (and timed) but not scored."""
    from egoga.trajectory import kitti_to_vehicle_rotations, to_homogeneous

    cv2.setNumThreads(1)
    data = []
    for seq in sequences:
        ds = open_dataset("kitti", root=root, sequence=seq)
        cam = config_mod.resolve_camera(config_mod.load_config(None, {"device": "cpu"}), ds.camera)
        data.append((seq, cam, config_mod.T_vehicle_camera(cam), to_homogeneous(ds.gt_T_world_cam),
                     [ds[i].image for i in range(len(ds))]))
    rows = []
    for w in windows:
        seconds, pairs, row = 0.0, 0, {"window_px": w, "sequences": {}}
        for seq, cam, T_vc, G, imgs in data:
            fe = ImageRotation.for_camera(cam, T_vc, window_px=w)
            errs, gated = [], 0
            gt = kitti_to_vehicle_rotations(G, T_vc)
            for k in range(len(imgs) - 1):
                t0 = time.perf_counter()
                e = fe.estimate(imgs[k], imgs[k + 1])
                seconds += time.perf_counter() - t0
                pairs += 1
                if e is None or not e.precise(fe.max_sigma) or k < skip:
                    continue
                gated += 1
                errs.append(np.array(e.as_prior()) - gt[k])
            err = np.degrees(np.array(errs)) if errs else np.full((1, 3), np.nan)
            names = ("dtheta", "dpitch", "droll")
            row["sequences"][seq] = {"pairs": len(imgs) - 1, "skipped": min(skip, len(imgs) - 1), "gated": gated,
                                     "mean_abs_err_deg": dict(zip(names, map(float, np.abs(err).mean(axis=0)))),
                                     "bias_deg": dict(zip(names, map(float, err.mean(axis=0)))),
                                     "std_deg": dict(zip(names, map(float, err.std(axis=0))))}
        row["ms_per_pair"] = 1e3 * seconds / max(pairs, 1)
        rows.append(row)
        print(f"window {w:3d} px: {row['ms_per_pair']:6.1f} ms/pair | " + " | ".join(
            f"{seq} " + " / ".join(f"{v:.4f}" for v in r["mean_abs_err_deg"].values()) + f" ({r['gated']}/{r['pairs']})"
            for seq, r in row["sequences"].items()), flush=True)
        for seq, r in row["sequences"].items():
            print(f"    {seq} bias / std [deg a pair], yaw pitch roll: " + "  ".join(
                f"{r['bias_deg'][g]:+.4f} / {r['std_deg'][g]:.4f}" for g in ("dtheta", "dpitch", "droll")), flush=True)
    return rows


def _sampson_fit(Rg, tg, free: list, x1, x2, f: float):
    """Least squares of the Sampson distances [px] about the rotation Rg and translation direction tg:
    a rotation vector over the camera axes ``free`` (0 x, 1 y: the yaw's, 2 z) applied to Rg, and two
    offsets of the direction orthogonal to tg. Returns (sum of squares, rotation vector)."""
    from scipy.optimize import least_squares

    from egoga.rotation import essential_residuals

    sol = least_squares(essential_residuals(Rg, tg, x1, x2, f, free), np.zeros(len(free) + 2))
    w = np.zeros(3)
    w[free] = sol.x[:len(free)]
    return float(sol.fun @ sol.fun), w


def _sequence(root: str, seq: str):
    """A KITTI sequence's dataset, resolved camera, front end (the default's) and ground-truth poses (N, 4, 4)."""
    from egoga.trajectory import to_homogeneous

    ds = open_dataset("kitti", root=root, sequence=seq)
    cam = config_mod.resolve_camera(config_mod.load_config(None, {"device": "cpu"}), ds.camera)
    return ds, cam, ImageRotation.for_camera(cam, config_mod.T_vehicle_camera(cam)), to_homogeneous(ds.gt_T_world_cam)


def gt_fit(root: str, sequences: list[str]) -> list[dict]:
    """The free and the held fits of each sequence (see the module doc)."""
    cv2.setNumThreads(1)
    rows = []
    for seq in sequences:
        ds, _, fe, G = _sequence(root, seq)
        f = float(fe.K[0, 0])
        out = []
        for k in range(0, len(ds) - 1, 2):
            q0, q1 = fe.tracks(ds[k].image, ds[k + 1].image)
            found = fe.essential(q0, q1)
            if found is None:
                continue
            keep = found[1].ravel() > 0
            x1, x2 = fe._normalised(q0[keep]), fe._normalised(q1[keep])
            Tg = np.linalg.inv(G[k + 1]) @ G[k]  # x_k+1 = R x_k + t, as the essential matrix's
            Rg, tg = Tg[:3, :3], Tg[:3, 3] / np.linalg.norm(Tg[:3, 3])
            ss, w = _sampson_fit(Rg, tg, [0, 1, 2], x1, x2, f)
            ms = ss / len(x1)
            held = _sampson_fit(Rg, tg, [], x1, x2, f)[0]
            yaw_held = _sampson_fit(Rg, tg, [0, 2], x1, x2, f)[0]
            out.append((math.sqrt(ms), math.sqrt(held / len(x1)), (held - ss) / ms, (yaw_held - ss) / ms,
                        math.degrees(float(np.linalg.norm(w))), math.degrees(float(w[1]))))
        o = np.array(out)
        row = {"sequence": seq, "pairs": len(o), "rms_free_px": float(o[:, 0].mean()),
               "rms_gt_rotation_px": float(o[:, 1].mean()), "median_rise": float(np.median(o[:, 2])),
               "median_rise_yaw_held": float(np.median(o[:, 3])), "mean_angle_deg": float(o[:, 4].mean()),
               "mean_yaw_offset_deg": float(o[:, 5].mean())}
        rows.append(row)
        print(f"{seq}: {row['pairs']} pairs, RMS {row['rms_free_px']:.3f} px free, {row['rms_gt_rotation_px']:.3f} px "
              f"at the ground truth's rotation; sum of squares up {row['median_rise']:.0f} x the free fit's mean "
              f"square (median; {row['median_rise_yaw_held']:.0f} x with only the yaw held); rotations "
              f"{row['mean_angle_deg']:.4f} deg apart, about the camera's y axis {row['mean_yaw_offset_deg']:+.4f} deg",
              flush=True)
    return rows


def _direction(elev: float, azim: float) -> np.ndarray:
    """A unit direction in camera axes (x right, y down, z ahead) of elevation `elev` (up positive) and
    azimuth `azim` (right positive) [rad]."""
    return np.array([math.sin(azim) * math.cos(elev), -math.sin(elev), math.cos(azim) * math.cos(elev)])


def _direction_refits(fe: ImageRotation, R, x1, x2, c, cg, pitch: float, lever: float, crab: float) -> dict:
    """One pair's (yaw, pitch, roll) changes from the fits of ``direction_fit``: `R` and `c` are the
    five-point fit's rotation and direction of travel (camera k+1's centre in camera k's axes), `cg` the
    ground truth's."""
    from scipy.optimize import least_squares

    from egoga import _core
    from egoga.rotation import _exp_so3, _sampson, travel_elevation, vehicle_rotation_angles

    f, R_vc, d = float(fe.K[0, 0]), fe.R_vc, float(np.linalg.norm(cg))
    dx = float((R_vc @ cg)[0])  # the truth's forward motion in vehicle axes

    def kinematic(Rp, elev_v):  # vehicle axes: the core's lateral model (a rear axle that does not slide)
        th = vehicle_rotation_angles(R_vc @ Rp.T @ R_vc.T)[0]
        a = math.atan2(_core.kinematic_dy(dx, th, lever, crab), dx)
        return R_vc.T @ np.array([math.cos(a) * math.cos(elev_v), math.sin(a) * math.cos(elev_v), math.sin(elev_v)])

    def refit(centre, extra0):
        def res(p):
            Rp = _exp_so3(p[:3]) @ R
            return f * _sampson(Rp, -Rp @ centre(Rp, p[3:]), x1, x2)
        sol = least_squares(res, np.concatenate([np.zeros(3), extra0]))
        return fe._to_angles(_exp_so3(sol.x[:3]) @ R)

    az0, cv = math.atan2(c[0], c[2]), R_vc @ c
    elev_gt = travel_elevation(cg)
    return {"free (the front end)": fe._to_angles(R),
            "elevation at the mounting": refit(lambda Rp, p: _direction(pitch, p[0]), [az0]),
            "elevation at the truth's": refit(lambda Rp, p: _direction(elev_gt, p[0]), [az0]),
            "azimuth from the kinematics": refit(lambda Rp, p: kinematic(Rp, p[0]),
                                                 [math.atan2(cv[2], math.hypot(cv[0], cv[1]))]),
            "direction at the truth's": refit(lambda Rp, p: cg / d, [])}


def direction_fit(root: str, sequences: list[str]) -> list[dict]:
    """The rotation changes refitted with the translation's direction held (see the module doc)."""
    from egoga.trajectory import kitti_to_vehicle_rotations

    cv2.setNumThreads(1)
    rows = []
    for seq in sequences:
        ds, cam, fe, G = _sequence(root, seq)
        gt = kitti_to_vehicle_rotations(G, config_mod.T_vehicle_camera(cam))
        fits, truth = {}, []
        for k in range(len(ds) - 1):
            q0, q1 = fe.tracks(ds[k].image, ds[k + 1].image)
            found = fe.essential(q0, q1)
            if found is None:
                continue
            R1, R2, t = cv2.decomposeEssentialMat(found[0])
            R = R1 if np.trace(R1) >= np.trace(R2) else R2
            keep = found[1].ravel() > 0
            x1, x2 = fe._normalised(q0[keep]), fe._normalised(q1[keep])
            c = -R.T @ fe.forward_sign(R, t.ravel(), x1, x2)  # camera k+1's centre in camera k's axes
            Tg = np.linalg.inv(G[k + 1]) @ G[k]
            cg = -Tg[:3, :3].T @ Tg[:3, 3]
            for name, v in _direction_refits(fe, R, x1, x2, c, cg, float(cam.pitch), float(cam.lever_arm or 0.0),
                                             float(cam.crab_angle or 0.0)).items():
                fits.setdefault(name, []).append(v)
            truth.append(gt[k])
        g = np.array(truth)
        row = {"sequence": seq, "pairs": len(g), "fits": {}}
        print(f"{seq}: {len(g)} pairs; yaw / pitch / roll change against the ground truth [mdeg a pair]", flush=True)
        for name, v in fits.items():
            e = 1e3 * np.degrees(np.array(v) - g)
            row["fits"][name] = {"bias_mdeg": [float(x) for x in e.mean(axis=0)],
                                 "mean_abs_mdeg": [float(x) for x in np.abs(e).mean(axis=0)]}
            print(f"    {name:28s} bias " + " / ".join(f"{x:+6.2f}" for x in e.mean(axis=0)) + "   mean |.| "
                  + " / ".join(f"{x:6.2f}" for x in np.abs(e).mean(axis=0)), flush=True)
        rows.append(row)
    return rows


def _gated_change(fe: ImageRotation, a: np.ndarray, b: np.ndarray):
    """The estimate from image a to b that passes the run's sigma gate, or None."""
    e = fe.estimate(a, b)
    return None if e is None or not e.precise(fe.max_sigma) else e


def closure(root: str, sequences: list[str]) -> list[dict]:
    """The closure of the front end's rotation changes over frame triples (see the module doc)."""
    cv2.setNumThreads(1)
    rows = []
    for seq in sequences:
        ds = open_dataset("kitti", root=root, sequence=seq)
        cfg = config_mod.load_config(None, {"device": "cpu"})
        cam = config_mod.resolve_camera(cfg, ds.camera)
        fe = ImageRotation.for_camera(cam, config_mod.T_vehicle_camera(cam),
                                      max_sigma=math.radians(config_mod.max_sigma_deg(cfg, cam)))  # the run's gate
        imgs = [ds[i].image for i in range(len(ds))]
        gaps, predicted = [], []
        for k in range(0, len(imgs) - 2, 2):
            e01, e12, e02 = (_gated_change(fe, imgs[a], imgs[b]) for a, b in ((k, k + 1), (k + 1, k + 2), (k, k + 2)))
            if e01 is None or e12 is None or e02 is None:
                continue
            composed = rotation_angles(rotation_matrix(e01.dtheta, e01.dpitch, e01.droll)
                                       @ rotation_matrix(e12.dtheta, e12.dpitch, e12.droll))
            gap = np.array([e02.dtheta, e02.dpitch, e02.droll]) - composed
            gap[0] = (gap[0] + np.pi) % (2 * np.pi) - np.pi
            gaps.append(gap)
            predicted.append(np.sqrt(np.square(e01.sigma) + np.square(e12.sigma) + np.square(e02.sigma)))
        g = np.degrees(np.array(gaps)) if gaps else np.full((1, 3), np.nan)
        std = g.std(axis=0)
        robust = 1.4826 * np.median(np.abs(g - np.median(g, axis=0)), axis=0)  # one outlier does not carry it
        ratio = robust / np.degrees(np.median(np.array(predicted), axis=0)) if predicted else np.full(3, np.nan)
        names = ("dtheta", "dpitch", "droll")
        rows.append({"sequence": seq, "triples": len(gaps), "closure_std_deg": dict(zip(names, map(float, std))),
                     "closure_robust_std_deg": dict(zip(names, map(float, robust))),
                     "closure_max_abs_deg": dict(zip(names, map(float, np.abs(g).max(axis=0)))),
                     "robust_over_predicted": dict(zip(names, map(float, ratio)))})
        fmt = lambda v: " / ".join(f"{x:.4f}" for x in v)  # noqa: E731
        print(f"{seq}: {len(gaps)} triples; closure yaw / pitch / roll [deg]: std {fmt(std)}, robust std "
              f"{fmt(robust)}, largest {fmt(np.abs(g).max(axis=0))}; robust std over the fits' prediction "
              + " / ".join(f"{x:.2f}" for x in ratio), flush=True)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", required=True)
    ap.add_argument("--sequence", default="07")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", default=None)
    ap.add_argument("--accuracy", default=None, help="comma-separated sequences: the window trade-off instead")
    ap.add_argument("--windows", default="21,15,11,9", help="window sizes for --accuracy (odd pixels)")
    ap.add_argument("--skip", type=int, default=0,
                    help="--accuracy: leave each sequence's first N pairs unscored (KITTI 00 / 06's ground truth "
                         "carries one extrapolated motion over its first 13 / 11)")
    ap.add_argument("--gt-fit", default=None, help="comma-separated sequences: the ground-truth rotation fit instead")
    ap.add_argument("--closure", default=None, help="comma-separated sequences: the rotation's closure instead")
    ap.add_argument("--direction", default=None,
                    help="comma-separated sequences: the rotation with the translation's direction held instead")
    args = ap.parse_args(argv)
    if args.direction:
        rows = direction_fit(args.root, [s.strip() for s in args.direction.split(",")])
        if args.out:
            Path(args.out).write_text(json.dumps({"date": time.strftime("%Y-%m-%d"), "direction": rows},
                                                 indent=2) + "\n")
        return 0
    if args.closure:
        rows = closure(args.root, [s.strip() for s in args.closure.split(",")])
        if args.out:
            Path(args.out).write_text(json.dumps({"date": time.strftime("%Y-%m-%d"), "closure": rows}, indent=2) + "\n")
        return 0
    if args.gt_fit:
        rows = gt_fit(args.root, [s.strip() for s in args.gt_fit.split(",")])
        if args.out:
            Path(args.out).write_text(json.dumps({"date": time.strftime("%Y-%m-%d"), "gt_fit": rows}, indent=2) + "\n")
        return 0
    if args.accuracy:
        rows = accuracy(args.root, [s.strip() for s in args.accuracy.split(",")],
                        [int(w) for w in args.windows.split(",")], skip=max(int(args.skip), 0))
        if args.out:
            Path(args.out).write_text(json.dumps({"date": time.strftime("%Y-%m-%d"), "runs": rows}, indent=2) + "\n")
        return 0
    ds = open_dataset("kitti", root=args.root, sequence=args.sequence)
    cfg = config_mod.load_config(None, {"device": "cpu"})
    cam = config_mod.resolve_camera(cfg, ds.camera)
    T_vc = config_mod.T_vehicle_camera(cam)
    fe = ImageRotation.for_camera(cam, T_vc)
    imgs = [ds[i].image for i in range(len(ds))]
    pairs = list(zip(imgs[:-1], imgs[1:]))
    rows, ref = [], None
    default_threads = cv2.getNumThreads()
    variants = [("threads", args.workers, default_threads), ("threads", args.workers, 1),
                ("processes", args.workers, 1), ("threads", 1, default_threads)]
    for kind, workers, cv_threads in variants:
        if kind == "threads":
            cv2.setNumThreads(cv_threads)
            _init(fe.K, fe.R_vc, cv_threads)
            pool = ThreadPoolExecutor(max_workers=workers)
        else:
            pool = ProcessPoolExecutor(max_workers=workers, initializer=_init, initargs=(fe.K, fe.R_vc, cv_threads))
            list(pool.map(_estimate, pairs[: 2 * workers]))  # start the workers (imports) before timing
        with pool:
            t0 = time.perf_counter()
            out = list(pool.map(_estimate, pairs, chunksize=1))
            dt = time.perf_counter() - t0
        cv2.setNumThreads(default_threads)
        same = ref is None or all((a is None and b is None) or np.array_equal(a, b) for a, b in zip(out, ref))
        ref = ref or out
        rows.append({"kind": kind, "workers": workers, "opencv_threads": cv_threads, "pairs_per_s": len(pairs) / dt,
                     "same_rotations": bool(same)})
        print(f"{kind:9s} workers {workers:3d} opencv threads {cv_threads:3d}: {len(pairs) / dt:8.1f} pairs/s"
              f"  (same rotations: {same})", flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps({"date": time.strftime("%Y-%m-%d"), "sequence": ds.sequence,
                                              "cpus": os.cpu_count(), "runs": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
