"""The default method with each of its parts taken out, one at a time: issue 5's report table.

    python benchmarks/bench_ablation.py --root ../shared/data/kitti --seeds 0,1,2 --out ablation.json
    python benchmarks/bench_ablation.py --root ../shared/data/kitti --rows default,no_image_rotation
    python benchmarks/bench_ablation.py --root ../shared/data/kitti --rows no_confidence_fallback,no_speed_gate \
        --config disturbed.toml       # under every row: here a [disturb] section

Every row is the default configuration with one part switched off (``ROWS``: the config overrides that
do it), run over the shared subsets at each GA seed, and scored as ``bench_accuracy.py`` scores a run:
KITTI segment errors pooled over the subsets (10-50 m on the short subsets), per subset, and per-frame
errors pooled over all pairs. ``flat output`` is no run of its own: it is the default runs' planar
motions written without the 3-D lift (every camera pose level, at the mounting's pitch), so it tells what
the lift is worth on the same searches. ``paper`` switches every part off at once (the paper's 3-gene
search on raw grey levels, plain MSE over the whole BEV, no image front end, no gates, flat output),
keeping the bird's-eye view that the paper's image-plane warp lacks.

Speed: the core's milliseconds per pair (``summary.json``'s ``seconds``: the register_frame calls) and the
image front end's (``rotation_seconds``, threads over a chunk's pairs beside the core), summed over the
subsets and divided by their pairs; CPU backend unless ``--device``. Every row's effective camera height
is the default's calibrated table (``egoga.calibration.kitti_height``), which was made from the default's
own runs: a part that moves the runs' scale would move that table too, so a row's t_err may differ by a
few hundredths from what the method without that part reaches with its own table.
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from pathlib import Path

import numpy as np

from egoga import config as config_mod
from egoga import metrics, trajectory
from egoga.datasets import open_dataset
from egoga.pipeline import OdometryPipeline

#: row name -> (what it takes out, the issue's step it belongs to, config overrides)
ROWS: dict[str, tuple[str, str, dict]] = {
    "default": ("nothing: the default", "", {}),
    "no_attitude_genes": ("the pitch and roll genes (the mounting's attitude held)", "ground-plane calibration",
                          {"ga": {"plane_seed_sigma": [0.0, 0.0, 0.0, 0.0],
                                  "plane_mutation_sigma": [0.0, 0.0, 0.0, 0.0]}}),
    "documented_height": ("the calibrated effective height (the documented 1.65 m)", "ground-plane calibration",
                          {"camera": {"height": 1.65}}),
    "raw_grey_levels": ("the photometric normalisation (the paper's raw grey levels)", "cost",
                        {"odometry": {"normalize_intensity": False}}),
    "plain_mse": ("the residual clamp (the paper's plain MSE)", "cost", {"ga": {"residual_clamp": 0.0}}),
    "whole_bev": ("the corridor on the car's path (the whole BEV)", "cost",
                  {"ga": {"corridor_half_width": 0.0}}),
    "coarse_bev": ("the fine BEV (0.2 m cells, supersample 2: a pyramid's coarse level alone)", "coarse-to-fine",
                   {"bev": {"res": 0.2, "supersample": 2}}),
    "no_image_rotation": ("the image front end (yaw and pitch changes searched by the GA, the roll change held at 0; "
                          "no road distance, no standstill)", "rotation from the far field",
                          {"rotation": {"source": "none"}}),
    "no_confidence_fallback": ("the low-confidence fallback", "confidence", {"odometry": {"min_confidence": 0.0}}),
    "no_speed_gate": ("the speed gate", "confidence", {"odometry": {"max_accel": 0.0}}),
    "flat_output": ("the 3-D lift (the default runs written level)", "3-D lift", {}),
    "no_road_distance": ("the road distance (the gate's reference and the weighed forward motion)", "later",
                         {"rotation": {"road_distance": False}}),
    "no_distance_weight": ("the road distance weighed into the forward motion", "later",
                           {"odometry": {"distance_weight": 0.0}}),
    "no_accel_scale": ("the body's pitch under acceleration", "later", {"odometry": {"accel_scale": 0.0}}),
    "searched_lateral": ("the car's kinematics (the lateral motion searched)", "later",
                         {"odometry": {"lateral": "search"}}),
    "paper": ("every part above but the coarse BEV (the paper's search, on the fine BEV)", "all",
              {"ga": {"plane_seed_sigma": [0.0, 0.0, 0.0, 0.0], "plane_mutation_sigma": [0.0, 0.0, 0.0, 0.0],
                      "residual_clamp": 0.0, "corridor_half_width": 0.0},
               "camera": {"height": 1.65},
               "odometry": {"normalize_intensity": False, "min_confidence": 0.0, "max_accel": 0.0,
                            "distance_weight": 0.0, "accel_scale": 0.0, "lateral": "search"},
               "rotation": {"source": "none"}}),
}


def _flat(pipe: OdometryPipeline, result) -> np.ndarray:
    """The run's planar poses as KITTI camera poses without the 3-D lift."""
    return trajectory.to_homogeneous(trajectory.vehicle_to_kitti(result.poses, pipe.T_vehicle_camera))


def run_row(name: str, args, seeds: list[int], sequences: list[str]) -> dict:
    overrides = ROWS[name][2]
    out = {"row": name, "takes_out": ROWS[name][0], "step": ROWS[name][1], "overrides": overrides, "seeds": []}
    for seed in seeds:
        ov = copy.deepcopy(overrides)
        ov["device"] = args.device
        ov.setdefault("ga", {})["seed"] = seed
        cfg = config_mod.load_config(args.config, ov)
        pairs, per_seq, errs = [], {}, []
        core_s = front_s = 0.0
        n_pairs = 0
        lengths = None
        for seq in sequences:
            ds = open_dataset("kitti", root=args.root, sequence=seq)
            pipe = OdometryPipeline(ds, cfg)
            r = pipe.run()
            s = r.summary
            gt = pipe.gt_kitti_poses()
            if gt is None:
                raise SystemExit(f"{seq}: no ground-truth poses under {args.root}/poses to score the row against")
            T_gt = trajectory.to_homogeneous(gt)
            T_est = trajectory.to_homogeneous(r.T_cam0_cam)
            if lengths is not None and s["kitti"]["lengths"] != lengths:  # pooled segments must share their lengths
                raise SystemExit(f"{seq} scores {s['kitti']['lengths']} m segments and {sequences[0]} {lengths}: "
                                 "run sequences of such different lengths apart")
            lengths = s["kitti"]["lengths"]
            runs = {"lifted": T_est, "flat": _flat(pipe, r)}
            if name == "paper":  # the paper's output is level too
                runs = {"lifted": runs["flat"], "flat": runs["flat"]}
            for key, T in runs.items():
                k = metrics.kitti_segment_errors(T_gt, T, lengths)
                per_seq.setdefault(key, {})[seq] = {"t_err_pct": k["t_err_pct"],
                                                    "r_err_deg_per_100m": k["r_err_deg_per_100m"]}
            pairs.append((T_gt, runs))
            e = s["per_frame_error"]
            errs.append((e["frames"], e["dx_mean_abs_m"], e["dy_mean_abs_m"], e["dtheta_mean_abs_deg"]))
            core_s += float(s["seconds"])
            front_s += float(s.get("rotation_seconds") or 0.0)
            n_pairs += int(s["pairs"])
            lifted = per_seq["lifted"][seq]
            print(f"  {name} seed {seed} {seq}: t_err {lifted['t_err_pct']:.2f} % (flat "
                  f"{per_seq['flat'][seq]['t_err_pct']:.2f}) r_err {lifted['r_err_deg_per_100m']:.2f} "
                  f"| core {1e3 * s['seconds'] / s['pairs']:.1f} ms/pair", flush=True)
        pooled = {}
        for key in ("lifted", "flat"):
            p = metrics.kitti_segment_errors_pooled([(g, rs[key]) for g, rs in pairs], lengths=lengths)
            pooled[key] = {"t_err_pct": p["t_err_pct"], "r_err_deg_per_100m": p["r_err_deg_per_100m"]}
        w = np.array([v[0] for v in errs], float)
        frame = {key: float(np.dot(w, [v[i + 1] for v in errs]) / w.sum())
                 for i, key in enumerate(("dx_m", "dy_m", "dtheta_deg"))}
        out["seeds"].append({"seed": seed, "pooled": pooled, "per_sequence": per_seq, "per_frame_mean_abs": frame,
                             "core_ms_per_pair": 1e3 * core_s / n_pairs,
                             "front_end_ms_per_pair": 1e3 * front_s / n_pairs})
        print(f"{name} seed {seed}: pooled t_err {pooled['lifted']['t_err_pct']:.3f} % r_err "
              f"{pooled['lifted']['r_err_deg_per_100m']:.2f} (flat {pooled['flat']['t_err_pct']:.3f} / "
              f"{pooled['flat']['r_err_deg_per_100m']:.2f})", flush=True)
    return out


def _row_view(res: dict, output: str) -> dict:
    """Means over the seeds of one row's figures, for the lifted or the flat output."""
    seeds = res["seeds"]
    mean = lambda f: float(np.mean([f(s) for s in seeds]))  # noqa: E731
    seqs = list(seeds[0]["per_sequence"][output])
    return {"t_err": mean(lambda s: s["pooled"][output]["t_err_pct"]),
            "t_range": (min(s["pooled"][output]["t_err_pct"] for s in seeds),
                        max(s["pooled"][output]["t_err_pct"] for s in seeds)),
            "r_err": mean(lambda s: s["pooled"][output]["r_err_deg_per_100m"]),
            "seq": {q: (mean(lambda s, q=q: s["per_sequence"][output][q]["t_err_pct"]),
                        mean(lambda s, q=q: s["per_sequence"][output][q]["r_err_deg_per_100m"])) for q in seqs},
            "frame": {k: mean(lambda s, k=k: s["per_frame_mean_abs"][k]) for k in ("dx_m", "dy_m", "dtheta_deg")},
            "core": mean(lambda s: s["core_ms_per_pair"]), "front": mean(lambda s: s["front_end_ms_per_pair"])}


def table(results: list[dict]) -> str:
    seqs = list(results[0]["seeds"][0]["per_sequence"]["lifted"])
    head = ("| taken out | issue step | pooled t_err % (range) / r_err | " + " | ".join(seqs) +
            " | per pair: forward [cm] / lateral [cm] / yaw [deg] | core / front end [ms a pair] |")
    lines = [head, "|" + "---|" * (5 + len(seqs))]
    for res in results:
        views = [(res["takes_out"], "lifted")]
        if res["row"] == "default":
            views.append((ROWS["flat_output"][0], "flat"))
        for label, output in views:
            v = _row_view(res, output)
            step = ROWS["flat_output"][1] if output == "flat" else res["step"]
            cells = " | ".join(f"{v['seq'][q][0]:.2f} / {v['seq'][q][1]:.2f}" for q in seqs)
            lines.append(f"| {label} | {step} | {v['t_err']:.2f} ({v['t_range'][0]:.2f}–{v['t_range'][1]:.2f}) / "
                         f"{v['r_err']:.2f} | {cells} | {100 * v['frame']['dx_m']:.2f} / {100 * v['frame']['dy_m']:.2f}"
                         f" / {v['frame']['dtheta_deg']:.3f} | {v['core']:.1f} / {v['front']:.1f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", required=True)
    ap.add_argument("--sequences", default="00,07,06,01")
    ap.add_argument("--seeds", default="0,1,2", help="GA seeds, comma-separated")
    ap.add_argument("--rows", default=None, help=f"rows, comma-separated [default: all of {', '.join(ROWS)}]; "
                                                 "the default row always runs first, and flat_output comes with it")
    ap.add_argument("--device", default="cpu", help="cpu | cuda | cuda:N | auto; it overrides a --config file's device")
    ap.add_argument("--config", default=None, help="a config file under every row (e.g. a [disturb] section: the "
                                                   "parts' worth on a disturbed log)")
    ap.add_argument("--out", default=None, help="JSON file of every run's figures and the table, written again "
                                                "after each row")
    args = ap.parse_args(argv)
    rows = [v.strip() for v in args.rows.split(",")] if args.rows else list(ROWS)
    unknown = [r for r in rows if r not in ROWS]
    if unknown:
        ap.error(f"unknown rows {unknown} (known: {', '.join(ROWS)})")
    rows = ["default"] + [r for r in rows if r not in ("default", "flat_output")]
    seeds = [int(v) for v in args.seeds.split(",")]
    sequences = [v.strip() for v in args.sequences.split(",")]
    results = []
    for name in rows:
        results.append(run_row(name, args, seeds, sequences))
        text = table(results)
        if args.out:  # after each row: an interrupted run keeps the rows it finished
            tmp = Path(args.out).with_name(Path(args.out).name + ".part")
            tmp.write_text(json.dumps({"date": time.strftime("%Y-%m-%d"), "device": args.device,
                                       "config": args.config, "seeds": seeds, "sequences": sequences,
                                       "rows": results, "table": text}, indent=2) + "\n")
            tmp.replace(args.out)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
