"""The whole CPU pipeline on the built-in synthetic sequence, whose motion is known exactly.

The rendered road is exactly planar and the camera's mounting fixed, the world of the paper's eq. 9:
these tests search its three motion genes (``PLANAR``); the attitude genes, which real cameras need,
are measured on a pitching camera at the end.

Tolerances are set against the BEV grid: one cell is ``bev.res`` = 0.1 m. The cost is evaluated with
bilinear taps, so a correct registration lands well inside a cell (measured on 25 frames, ga.seed
0-5: mean |error| 2-5 mm in dx and dy, worst pair 5 cm; yaw mean 0.016-0.022 deg, worst 0.17 deg).

* mean |dx|, |dy| error < res / 10 = 1 cm: sub-cell accuracy on average (2-4x the measured means);
* max |dx|, |dy| error < res = one cell: no pair was registered onto a neighbouring cell's minimum;
* mean yaw error < 0.05 deg (2-3x the measured mean);
* max yaw error < the rotation that moves the BEV's far corner by one cell,
  atan(res / hypot(x_max, y_max)) = 0.23 deg for the default 25 m x +-4 m grid.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from egoga import config as config_mod
from egoga.datasets import SyntheticDataset
from egoga.pipeline import OdometryPipeline

FRAMES = 25  # ~3 s of CPU estimation per run at ~8-10 pairs/s


#: The paper's 3-DoF search (no attitude genes).
PLANAR = {"plane_seed_sigma": [0.0] * 4, "plane_mutation_sigma": [0.0] * 4}


def _run(ga_seed: int = 0):
    cfg = config_mod.load_config(None, {"device": "cpu", "ga": {"seed": ga_seed, **PLANAR}})
    ds = SyntheticDataset(frames=FRAMES)
    return ds, OdometryPipeline(ds, cfg).run()


@pytest.fixture(scope="module")
def base():
    return _run(0)


def _bounds(cfg):
    bev = cfg["bev"]
    res = bev["res"]
    far_corner = math.hypot(max(abs(bev["x_min"]), abs(bev["x_max"])),
                            max(abs(bev["y_min"]), abs(bev["y_max"])))
    return res, math.degrees(math.atan(res / far_corner))


def _check_accuracy(ds, r):
    res, yaw_max_deg = _bounds(r.config)
    assert res == pytest.approx(0.1)
    assert yaw_max_deg == pytest.approx(0.226, abs=1e-3)

    # independent of egoga.metrics: the estimate against the renderer's own motions
    assert r.motions.shape == ds.motions.shape == (FRAMES - 1, 3)
    err = r.motions - ds.motions
    err[:, 2] = np.degrees(np.arctan2(np.sin(err[:, 2]), np.cos(err[:, 2])))
    a = np.abs(err)
    assert a[:, 0].mean() < res / 10 and a[:, 1].mean() < res / 10, a.mean(axis=0)
    assert a[:, 0].max() < res and a[:, 1].max() < res, a.max(axis=0)
    assert a[:, 2].mean() < 0.05, a[:, 2].mean()
    assert a[:, 2].max() < yaw_max_deg, a[:, 2].max()

    # the summary reports the same statistics (ground truth through gt_vehicle_poses)
    e = r.summary["per_frame_error"]
    assert e["frames"] == FRAMES - 1
    assert e["dx_mean_abs_m"] == pytest.approx(a[:, 0].mean(), rel=1e-9, abs=1e-12)
    assert e["dx_max_abs_m"] == pytest.approx(a[:, 0].max(), rel=1e-9, abs=1e-12)
    assert e["dy_mean_abs_m"] == pytest.approx(a[:, 1].mean(), rel=1e-9, abs=1e-12)
    assert e["dy_max_abs_m"] == pytest.approx(a[:, 1].max(), rel=1e-9, abs=1e-12)
    assert e["dtheta_mean_abs_deg"] == pytest.approx(a[:, 2].mean(), rel=1e-9, abs=1e-12)
    assert e["dtheta_max_abs_deg"] == pytest.approx(a[:, 2].max(), rel=1e-9, abs=1e-12)
    # no pair needed the fallback: every frame is textured and overlaps the next
    assert r.summary["flagged_pairs"] == {"textureless": 0, "no_overlap": 0, "low_confidence": 0, "implausible": 0,
                                         "fallback": 0}


def test_known_motion_recovered(base):
    ds, r = base
    assert r.frames == FRAMES and r.poses.shape == (FRAMES, 3)
    assert r.device == "cpu"
    assert r.summary["lut_size"] == 64  # default: K = population, built from other seeds
    assert not any(str(ds.seed) == s.split()[-1] for s in r.summary["lut_sources"])  # never its own motion
    _check_accuracy(ds, r)
    # the pose chain is the composition of the estimated motions (T_k+1 = T_k * M_k);
    # float32 motions composed in double: 1e-6 m over ~25 m of path
    from egoga.trajectory import compose_motions

    np.testing.assert_allclose(compose_motions(r.motions), r.poses, atol=1e-6)
    # the drift of the whole 25 m path stays within one cell after SE(2) alignment
    assert r.summary["ate"]["rmse_m"] < 0.1


def test_same_config_and_seed_is_bit_identical(base):
    _, r1 = base
    _, r2 = _run(0)
    assert np.array_equal(r1.poses, r2.poses)
    assert np.array_equal(r1.motions, r2.motions)
    assert [f["evaluations"] for f in r1.per_frame] == [f["evaluations"] for f in r2.per_frame]


def test_other_ga_seed_differs_but_is_accurate(base):
    _, r1 = base
    ds, r2 = _run(1)
    assert r2.config["ga"]["seed"] == 1
    assert not np.array_equal(r1.motions, r2.motions)  # the seed does reach the search
    _check_accuracy(ds, r2)


def test_attitude_genes_follow_a_pitching_camera():
    """A camera pitching on its suspension (KITTI-like, 0.15 deg between frames): the default search's
    attitude genes recover the pitch changes the renderer applied, and the planar motion comes out more
    accurate than with the paper's three genes on the same frames.

    Measured (ga.seed 0): dpitch correlation 0.92 with the truth, error std 0.00035 rad (0.41 of the
    changes' own std); mean |dx| error 3.6 cm against 6.9 cm for the 3-DoF search, which reads every
    pitch change as motion.
    """
    ds = SyntheticDataset(frames=FRAMES, body_pitch=0.003)
    true_dpitch = np.diff(ds.pitch_offsets)
    assert true_dpitch.std() > 0.0005  # the camera really pitches from frame to frame (0.05 deg std)
    runs = {}
    for name, ga in (("attitude", {}), ("planar", PLANAR)):
        runs[name] = OdometryPipeline(ds, config_mod.load_config(None, {"device": "cpu", "ga": ga})).run()
    dp = np.array([f["dpitch"] for f in runs["attitude"].per_frame[1:]])
    assert np.corrcoef(dp, true_dpitch)[0, 1] > 0.8
    assert np.std(dp - true_dpitch) < 0.6 * true_dpitch.std()  # measured 0.41
    assert all(f["dpitch"] == 0.0 for f in runs["planar"].per_frame)
    dx_err = {k: np.abs(r.motions[:, 0] - ds.motions[:, 0]).mean() for k, r in runs.items()}
    assert dx_err["attitude"] < 0.75 * dx_err["planar"], dx_err
