"""Hard input for the whole pipeline, mid-sequence: each case behaves as specified.

* a truncated, corrupt or empty PNG, or a frame of another size, after the first chunk of frames: a
  FrameError naming the file (also through a disturbance), through the CLI one ``error: <file>: ...``
  line, exit code 2 and no output file (test_bad_input.py covers the same defects at frame 2 of 4);
* a black, saturated or uniform frame: its two pairs flagged ``textureless`` + ``fallback``, the motion
  the constant-velocity prior, the trajectory finite, the next pairs registered again;
* a duplicated frame: without the speed gate, zero motion for that pair (the zero-motion seed), with a
  LUT that holds no stop; with it (a road camera's default), a repeated frame and the pair after it
  flagged ``implausible`` + ``fallback`` with the constant-velocity motion, and a lasting change of
  speed let through after kSpeedGateMaxRun pairs;
* a motion faster than every LUT entry: found by following the prior, or flagged ``low_confidence`` +
  ``fallback`` (a best cost no better than that of unrelated frames);
* a long run: resident memory grows only by the per-frame records.

Sequences are synthetic road frames (155 x 47 camera, a quarter of the built-in one) written as PNG
folders (images + calib.txt + poses.txt), run on the CPU with the synthetic sequence's LUT passed as a
file (the folder dataset has no LUT source of its own).
"""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from egoga import _core, formats, trajectory
from egoga import config as config_mod
from egoga.cli import app
from egoga.datasets import FolderDataset, SyntheticDataset
from egoga.datasets.base import Dataset, Frame
from egoga.datasets.synthetic import DEFAULT_CAMERA
from egoga.disturb import DisturbedDataset
from egoga.errors import FrameError
from egoga.lut import load_lut
from egoga.pipeline import OdometryPipeline

D = DEFAULT_CAMERA
SMALL = replace(D, width=155, height_px=47, fx=D.fx / 4, fy=D.fy / 4, cx=D.cx / 4, cy=D.cy / 4)
RES = 0.1  # the default BEV cell [m]
#: A lighter search for the file-defect cases, where only the error matters.
LIGHT = {"bev": {"res": 0.2}, "ga": {"population": 16, "max_iter": 10}}


@pytest.fixture(scope="module")
def lut_file(tmp_path_factory):
    """The synthetic sequence's default LUT (motions of 8 other seeds: 0.39-1.0 m per frame, no stop)."""
    path = tmp_path_factory.mktemp("lut") / "lut.csv"
    ds = SyntheticDataset(frames=2, camera=SMALL)
    OdometryPipeline(ds, config_mod.load_config(None, {"device": "cpu"})).build_lut().save(path)
    return path


def make_folder(root: Path, motions: np.ndarray | None = None, frames: int = 12) -> SyntheticDataset:
    """Render a synthetic sequence with the given per-frame motions into ROOT (PNGs, calib.txt, poses.txt)."""
    ds = SyntheticDataset(frames=frames if motions is None else len(motions) + 1, camera=SMALL)
    if motions is not None:
        ds.motions = np.asarray(motions, float)
        ds.gt_vehicle_poses = trajectory.compose_motions(ds.motions)
    root.mkdir(parents=True)
    for i in range(len(ds)):
        Image.fromarray(ds[i].image).save(root / f"{i:06d}.png")
    c = SMALL
    (root / "calib.txt").write_text(f"P0: {c.fx} 0 {c.cx} 0 0 {c.fy} {c.cy} 0 0 0 1 0\n"
                                    f"camera_height: {c.height}\npitch: {c.pitch}\n")
    T = trajectory.vehicle_to_kitti(ds.gt_vehicle_poses, config_mod.T_vehicle_camera(c))
    formats.write_kitti_poses(root / "poses.txt", T)
    return ds


#: The rendered road is exactly planar under a fixed mounting, so these cases search the paper's three
#: motion genes only: at 155x47 pixels the attitude genes add ~4 cm of search noise to every pair and
#: the one-cell tolerances below would then measure that instead of the hard input.
PLANAR = {"plane_seed_sigma": [0.0] * 4, "plane_mutation_sigma": [0.0] * 4}
#: Nor does the rendered camera pitch as the car accelerates, which a folder of road frames is taken to
#: do (odometry.accel_scale 0.01): the ramp below, at 10 m/s^2, would be read 10 % long.
RIGID = {"accel_scale": 0.0}


def _cfg(lut_path, **overrides):
    ga = {**PLANAR, **overrides.pop("ga", {})}
    odo = {**RIGID, **overrides.pop("odometry", {})}
    return config_mod.load_config(None, {"device": "cpu", "lut": {"path": str(lut_path)}, "ga": ga, "odometry": odo,
                                         **overrides})


def _run(root: Path, lut_path, out=None, chunk: int = 32, **overrides):
    return OdometryPipeline(FolderDataset(root=root), _cfg(lut_path, **overrides), out_dir=out, chunk=chunk).run()


def _frame(root: Path, i: int) -> Path:
    return root / f"{i:06d}.png"


# -- file defects after the first chunk -------------------------------------------------------------

BAD = 6  # frame 6 of 8: with chunk=2, decoded ahead while the estimator runs frames 4-5


def _truncated(p: Path):
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])


def _zeroed_idat(p: Path):
    data = bytearray(p.read_bytes())
    i = data.index(b"IDAT") + 40
    data[i:i + 32] = bytes(32)  # the zlib stream is broken, the header intact
    p.write_bytes(bytes(data))


def _empty(p: Path):
    p.write_bytes(b"")


def _other_size(p: Path):
    Image.fromarray(np.full((46, 155), 128, np.uint8)).save(p)


DEFECTS = {
    "truncated_png": (_truncated, r"cannot decode image: image file is truncated"),
    "corrupt_zlib_stream": (_zeroed_idat, r"cannot decode image: broken data stream"),
    "empty_file": (_empty, r"cannot decode image: cannot identify image file"),
    "frame_other_size": (_other_size, r"frame is 155x46 pixels, the sequence's frames are 155x47"),
}


@pytest.mark.parametrize("disturbed", [False, True], ids=["plain", "disturbed"])
@pytest.mark.parametrize("name", list(DEFECTS))
def test_file_defect_mid_sequence_names_the_file(tmp_path, lut_file, name, disturbed):
    brk, problem = DEFECTS[name]
    root = tmp_path / "seq"
    make_folder(root, frames=8)
    brk(_frame(root, BAD))
    out = tmp_path / "out"
    extra = {"disturb": {"noise_sigma": 5.0, "occluder_fraction": 0.2}} if disturbed else {}
    with pytest.raises(FrameError) as ei:
        _run(root, lut_file, out=out, chunk=2, **LIGHT, **extra)
    assert ei.value.path == str(_frame(root, BAD))
    assert str(ei.value).startswith(f"{_frame(root, BAD)}: ")
    assert __import__("re").search(problem, ei.value.problem), ei.value.problem
    assert not out.exists()  # all or nothing: not even the folder


@pytest.mark.parametrize("name", list(DEFECTS))
def test_file_defect_mid_sequence_through_cli(tmp_path, lut_file, name):
    brk, problem = DEFECTS[name]
    root = tmp_path / "seq"
    make_folder(root, frames=8)
    brk(_frame(root, BAD))
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"lut": {"path": str(lut_file)}, **LIGHT}))
    out = tmp_path / "out"
    out.mkdir()
    res = CliRunner().invoke(app, ["run", "--dataset", "folder", "--root", str(root), "--out", str(out),
                                   "--device", "cpu", "--no-plot", "--config", str(cfg)])
    assert res.exit_code == 2, res.output
    assert res.stdout == ""
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith(f"error: {_frame(root, BAD)}: ")
    assert __import__("re").search(problem, lines[0])
    assert list(out.iterdir()) == []


def test_in_memory_frame_of_another_size_is_a_frame_error(lut_file):
    """A dataset that does not check sizes itself: the pipeline's check names it, and so does the
    disturbance's, indexed on its own."""
    base = SyntheticDataset(frames=8, camera=SMALL)

    class Odd(Dataset):
        name, sequence, camera, timestamps = "odd", "odd", SMALL, base.timestamps

        def __getitem__(self, i):
            img = base[i].image
            return Frame(img[:-1] if i == 6 else img, float(self.timestamps[i]), f"<odd frame {i}>")

    for extra in ({}, {"disturb": {"blur_px": 3.0}}):
        pipe = OdometryPipeline(Odd(), _cfg(lut_file, **LIGHT, **extra), chunk=2)
        with pytest.raises(FrameError, match=r"frame is 155x46 uint8 \(width x height\), the camera expects 155x47 "
                           ) as ei:
            pipe.run()
        assert ei.value.path == "<odd frame 6>"
    # the disturbance's own check, before it disturbs anything (the pipeline's would name it as well)
    d = DisturbedDataset(Odd(), {"blur_px": 3.0})
    assert d[5].image.shape == (SMALL.height_px, SMALL.width)
    with pytest.raises(FrameError, match=r"frame is 155x46 uint8 \(width x height\), the camera expects 155x47 ") as ei:
        d[6]
    assert ei.value.path == "<odd frame 6>"


# -- textureless frames ---------------------------------------------------------------------------

@pytest.mark.parametrize("normalize", [False, True], ids=["raw", "normalized"])
@pytest.mark.parametrize("level", [0, 255, 128], ids=["black", "saturated", "uniform_grey"])
def test_textureless_frame_mid_sequence_falls_back_to_the_prior(tmp_path, lut_file, level, normalize):
    # normalize_intensity must not stretch a uniform frame's nothing into texture
    root = tmp_path / "seq"
    ds = make_folder(root, frames=8)
    K = 4
    Image.fromarray(np.full((SMALL.height_px, SMALL.width), level, np.uint8)).save(_frame(root, K))
    r = _run(root, lut_file, **LIGHT, odometry={"normalize_intensity": normalize})
    flags = [f["flags"] for f in r.per_frame]
    assert np.all(np.isfinite(r.poses)) and r.frames == 8
    for k in (K, K + 1):  # the pairs into and out of the frame
        assert set(flags[k]) == {"textureless", "fallback"}, flags
        assert math.isnan(r.per_frame[k]["cost"]) and r.per_frame[k]["evaluations"] == 0
    assert all(flags[k] == [] for k in range(1, 8) if k not in (K, K + 1)), flags
    assert r.per_frame[K]["texture_std"] == 0.0
    # the constant-velocity prior: the last registered motion, exactly, for both pairs
    np.testing.assert_array_equal(r.motions[K - 1], r.motions[K - 2])
    np.testing.assert_array_equal(r.motions[K], r.motions[K - 2])
    # registered pairs (before and after) within one BEV cell; the prior within one cell too
    err = np.abs(r.motions - ds.motions)
    assert err[:, :2].max() < RES, err
    assert r.summary["flagged_pairs"] == {"textureless": 2, "no_overlap": 0, "low_confidence": 0, "implausible": 0,
                                         "fallback": 2}
    if normalize:  # and the normalisation ran: the same frames without it give other costs
        unmapped = _run(root, lut_file, **LIGHT, odometry={"normalize_intensity": False})
        raw = [f["texture_std"] for f in unmapped.per_frame]
        ts = [f["texture_std"] for f in r.per_frame]
        assert ts[0] == raw[0] and ts[K] == raw[K] == 0.0  # the first frame sets the reference unmapped
        # texture_std is the camera's (the map's gain taken out): the raw frames' to the map's rounding to 8 bits
        # (measured up to 0.05 grey levels), where the mapped BEVs read 0.32-1.04 off
        assert all(0 < abs(ts[k] - raw[k]) < 0.2 for k in range(1, K)), (ts, raw)
        # frames 1-3 mapped onto the reference's grey-level spread: their searches' costs are other ones
        assert all(r.per_frame[k]["cost"] != unmapped.per_frame[k]["cost"] for k in range(1, K))


def test_black_first_frame_falls_back_with_no_motion(tmp_path, lut_file):
    root = tmp_path / "seq"
    ds = make_folder(root, frames=5)
    Image.fromarray(np.zeros((SMALL.height_px, SMALL.width), np.uint8)).save(_frame(root, 0))
    r = _run(root, lut_file)
    assert set(r.per_frame[0]["flags"]) == {"first", "textureless"}
    assert set(r.per_frame[1]["flags"]) == {"textureless", "fallback"}
    np.testing.assert_array_equal(r.motions[0], [0.0, 0.0, 0.0])  # no prior yet: no motion
    assert np.all(np.isfinite(r.poses))
    assert np.abs(r.motions[1:] - ds.motions[1:])[:, :2].max() < RES  # registered from the next pair on


# -- duplicated frames ----------------------------------------------------------------------------

DUP = 3  # frame 4 is a byte copy of frame 3
#: The speed gate off: the image's own answer for a duplicated frame (odometry.max_accel 0).
NO_GATE = {"max_accel": 0.0}


def _duplicated(root: Path, stop: bool = True, scale: float = 1.0) -> np.ndarray:
    """Synthetic road frames (1.08 m per pair at 10 Hz, times `scale`) with frame DUP + 1 a byte copy of
    frame DUP; the ground-truth motions. stop: the car stood still for that one pair (the ground truth
    too: a stop no car at 10 m/s makes in 0.1 s); otherwise the camera repeated a frame while the car
    drove on, so the pair after it sees two pairs' motion."""
    m = SyntheticDataset(frames=7, camera=SMALL).motions * scale
    if stop:
        m[DUP] = 0.0
    make_folder(root, m)
    shutil.copyfile(_frame(root, DUP), _frame(root, DUP + 1))
    return m


def _check_zero_motion(r, m):
    est = r.motions[DUP]
    assert abs(est[0]) < RES / 2 and abs(est[1]) < RES / 2 and abs(math.degrees(est[2])) < 0.1, est
    assert r.per_frame[DUP + 1]["flags"] == []
    assert np.abs(r.motions - m)[:, :2].max() < RES  # and the pairs after it


def test_duplicated_frame_is_zero_motion_with_the_default_lut(tmp_path, lut_file):
    """Without the speed gate, a LUT with no stop (0.39-1.0 m a pair) finds the duplicated frame's exact
    match all the same: the seed population's last slot holds no motion at all (seed_candidate). (A LUT
    entry at rest would seed the same stop, so no pipeline run can tell it is there; that a LUT file's
    zero row is read back is test_lut.py::test_save_load_round_trip's.)"""
    root = tmp_path / "seq"
    m = _duplicated(root)
    r = _run(root, lut_file, odometry=NO_GATE)
    _check_zero_motion(r, m)


def test_duplicated_frame_does_not_tilt_the_acceleration_correction(tmp_path, lut_file):
    """With odometry.accel_scale on (a road camera's default), the stop of a duplicated frame is one speed
    far off among the window's 5-7: the Theil-Sen slope ignores it, so the pairs after it keep their
    one-cell accuracy (a least-squares slope read 3-9 m/s^2 there, 3-9 % of the motion). The stop
    itself stays zero whatever the factor. (The speed gate, which would keep the stop out of the
    window, is off here.)"""
    root = tmp_path / "seq"
    m = _duplicated(root)
    r = _run(root, lut_file, odometry={"accel_scale": 0.01, **NO_GATE})
    assert r.summary["accel_scale"] == 0.01
    _check_zero_motion(r, m)
    accel = [f["accel"] for f in r.per_frame]
    assert max(abs(a) for a in accel) < 2.0, accel
    # the correction reached the core and acted: the pairs after the duplicate measure an acceleration
    # (frames 5, 6: -1.61 and -0.76 m/s^2, measured) and read shorter than a rigid run's by accel_scale *
    # accel (1.6 and 0.8 %: 16 and 8 mm, so more than 5 mm). Measured within 0.1 mm of that; 3 mm is
    # below both corrections.
    after = [k for k in range(DUP + 2, len(accel)) if accel[k] != 0.0]
    assert after, accel
    rigid = _run(root, lut_file, odometry={"accel_scale": 0.0, **NO_GATE})
    for k in after:
        expected = rigid.motions[k - 1, 0] * (1.0 + 0.01 * accel[k])
        assert abs(r.motions[k - 1, 0] - expected) < 0.003, (k, r.motions[k - 1], rigid.motions[k - 1], accel[k])
        assert abs(r.motions[k - 1, 0] - rigid.motions[k - 1, 0]) > 0.005, (k, r.motions[k - 1], rigid.motions[k - 1])


def test_repeated_frame_falls_back_through_the_speed_gate(tmp_path, lut_file):
    """The camera repeated frame DUP while the car drove on at 0.49 m per pair (the pair after the repeat
    then sees 0.97 m, inside the LUT's reach). With the speed gate (the default for a road camera:
    10 m/s^2 and 2.5 cells, a bound of 0.35 m at 10 Hz), the repeat's zero motion and the double motion
    after it (each 0.49 m off the last three speeds) are flagged implausible and fall back on the
    constant-velocity motion, exactly the last searched pair's: that is what the car did, so every pair
    stays within a cell of the ground truth."""
    root = tmp_path / "seq"
    m = _duplicated(root, stop=False, scale=0.45)
    r = _run(root, lut_file)
    assert r.summary["max_accel"] == config_mod.MAX_ACCEL_ROAD and r.summary["speed_slack"] == pytest.approx(0.25)
    flags = [f["flags"] for f in r.per_frame]
    for k in (DUP + 1, DUP + 2):
        assert set(flags[k]) == {"implausible", "fallback"}, flags
        np.testing.assert_array_equal(r.motions[k - 1], r.motions[DUP - 1])
    assert all(flags[k] == [] for k in range(1, len(flags)) if k not in (DUP + 1, DUP + 2)), flags
    assert r.summary["flagged_pairs"]["implausible"] == 2 and r.summary["flagged_pairs"]["fallback"] == 2
    assert np.abs(r.motions - m)[:, :2].max() < RES, r.motions - m
    # Without the gate the repeat reads as a stop and the next pair as two: each a whole pair off.
    r0 = _run(root, lut_file, odometry=NO_GATE)
    assert abs(r0.motions[DUP, 0]) < RES and abs(r0.motions[DUP + 1, 0] - 2 * m[DUP + 1, 0]) < RES, r0.motions


def test_stop_of_one_interval_is_gated_when_it_is_too_abrupt(tmp_path, lut_file):
    """The gate's other side: a real stop of one interval from 4.9 m/s (which no car brakes to in 0.1 s)
    is gated too, so that pair keeps the previous motion, one pair long; the pairs after it are found again."""
    root = tmp_path / "seq"
    m = _duplicated(root, stop=True, scale=0.45)
    r = _run(root, lut_file)
    assert set(r.per_frame[DUP + 1]["flags"]) == {"implausible", "fallback"}
    np.testing.assert_array_equal(r.motions[DUP], r.motions[DUP - 1])
    after = [k for k in range(len(m)) if k != DUP]
    assert np.abs(r.motions[after] - m[after])[:, :2].max() < RES


def test_speed_gate_lets_a_lasting_change_through(tmp_path, lut_file):
    """A speed that jumps and stays (frames dropped without a gap in the timestamps: here 0.45 -> 0.95 m per
    pair, 0.5 m off a bound of 0.35 m, both inside the LUT's reach) is gated for at most kSpeedGateMaxRun
    pairs; then the search is taken again and the gate starts over from the new speed."""
    jump = np.array([[0.45 if k < 4 else 0.95, 0.0, 0.0] for k in range(14)])
    root = tmp_path / "seq"
    make_folder(root, jump)
    r = _run(root, lut_file)
    flags = [f["flags"] for f in r.per_frame[1:]]
    gated = [k for k, f in enumerate(flags) if "implausible" in f]
    assert gated == list(range(4, 4 + _core.SPEED_GATE_MAX_RUN)), flags
    tail = 4 + _core.SPEED_GATE_MAX_RUN
    assert np.abs(r.motions[tail:] - jump[tail:])[:, :2].max() < RES, r.motions[tail:]
    assert all(f == [] for f in flags[tail:]), flags


def _stop_with_traffic(patch_px: int):
    """The synthetic road (full size) braking gradually to rest, 8 pairs at rest, then pulling away
    (0.1 m per pair less or more each pair: 10 m/s^2, inside the speed gate). While it stands, a textured
    block (the road's own texture from a later frame, a quarter of the frame wide and high) rises in the
    road ahead by `patch_px` rows a frame: a car in front pulling away, which on the BEV moves as the
    road would if the camera reversed. Returns the dataset, the stop's first pair and its length."""
    from egoga.datasets.base import Dataset, Frame

    mot = [0.6, 0.5, 0.4, 0.3, 0.2, 0.1] + [0.0] * 8 + [0.1, 0.2, 0.3, 0.4, 0.5]
    src = SyntheticDataset(frames=len(mot) + 1)
    src.motions = np.array([[d, 0.0, 0.0] for d in mot])
    src.gt_vehicle_poses = trajectory.compose_motions(src.motions)
    s, n = 6, 8
    h, w = src.camera.height_px, src.camera.width
    ph, pw = h // 4, w // 4
    cols = slice(w // 2 - pw // 2, w // 2 + pw // 2)
    block = src[12].image[h - ph:, cols]

    class Stopped(Dataset):
        name, sequence, camera = "synthetic", "stop", src.camera
        gt_vehicle_poses = src.gt_vehicle_poses
        timestamps = src.timestamps

        def __len__(self):
            return len(src)

        def __getitem__(self, i):
            img = src[i].image.copy()
            if 1 <= i - s <= n - 1:  # it comes and goes within the stop
                top = h - ph - 4 - patch_px * (i - s)
                img[top:top + ph, cols] = block
            return Frame(image=img, timestamp=float(src.timestamps[i]))

        def lut_source(self, T_vehicle_camera):
            return src.lut_source(T_vehicle_camera)

    return Stopped(), s, n


def test_a_stop_with_traffic_pulling_away_stays_at_rest():
    """At rest, the image's tracks fit one pure-rotation homography (the front end's model "rotation"), so
    the pair is taken as no translation (rotation.standstill, flag stationary) whatever moves on the BEV.
    Measured: without it the block pulling away at 2 px a frame is read as the car reversing, -0.69 m over
    the 8 pairs of the stop (+0.33 m with the block standing still: it appears and leaves); with it,
    exactly 0. The braking and pulling-away pairs (0.1-0.6 m) are not taken as at rest and stay within
    0.06 m of the truth."""
    ds, s, n = _stop_with_traffic(2)
    r = OdometryPipeline(ds, config_mod.load_config(None, {"device": "cpu"})).run()
    assert r.summary["stationary_pairs"] == n, r.summary
    assert r.summary["flagged_pairs"]["fallback"] == 0, r.summary["flagged_pairs"]
    assert [k for k in range(1, len(ds)) if "stationary" in r.per_frame[k]["flags"]] == list(range(s + 1, s + n + 1))
    np.testing.assert_array_equal(r.motions[s:s + n, :2], 0.0)
    gt = ds.gt_vehicle_poses
    moving = [k for k in range(len(ds) - 1) if not s <= k < s + n]
    assert np.abs(r.motions[moving, 0] - trajectory.relative_motions(gt)[moving, 0]).max() < 0.1
    off = OdometryPipeline(ds, config_mod.load_config(None, {"device": "cpu", "rotation": {"standstill": False}})).run()
    assert off.summary["stationary_pairs"] == 0
    assert off.motions[s:s + n, 0].sum() < -0.3, off.motions[s:s + n, 0]  # the lure is real


# -- motion faster than every LUT entry -----------------------------------------------------------

def test_fast_motion_reached_through_the_prior(tmp_path, lut_file):
    """Speed ramping up by 0.1 m per frame (10 m/s^2 at 10 Hz, a hard stop's deceleration) from 1.2 to 2.3 m/frame,
    2.3 times the LUT's fastest entry: the constant-velocity seeds follow it (mean error within half a
    cell, every pair within 1.5 cells), nothing flagged. (At 0.15 m per frame the prior lags: 0.18 m errors.)"""
    assert load_lut(lut_file).motions[:, 0].max() < 1.01
    ramp = np.array([[1.2 + 0.1 * k, 0.0, 0.0] for k in range(12)])
    root = tmp_path / "seq"
    make_folder(root, ramp)
    r = _run(root, lut_file)
    err = np.abs(r.motions - ramp)[:, :2]
    # Mean well inside a cell; single pairs at 2 m/frame on a 155x47 image land up to ~0.1 m off
    # (measured 0.07-0.10 m over search versions), so the bound on the worst pair is 1.5 cells.
    assert err.mean() < RES / 2 and err.max() < 1.5 * RES, err
    assert all(f["flags"] == [] for f in r.per_frame[1:])


@pytest.mark.parametrize("speed", [5.0, 30.0])
def test_fast_motion_out_of_reach_is_found_or_flagged(tmp_path, lut_file, speed):
    m = np.tile([speed, 0.0, 0.0], (4, 1))
    root = tmp_path / "seq"
    make_folder(root, m)
    r = _run(root, lut_file)
    for k, rec in enumerate(r.per_frame[1:]):
        found = abs(r.motions[k, 0] - speed) < RES and abs(r.motions[k, 1]) < RES
        assert found or "fallback" in rec["flags"], (k, r.motions[k], rec["flags"])
        if not found:  # the search's best is no better than unrelated frames: flagged as such
            assert "low_confidence" in rec["flags"] and rec["confidence"] < 0.5, rec


# -- long run -------------------------------------------------------------------------------------

_LONG_RUN = """
import json, sys
sys.path.insert(0, sys.argv[1])
import bench_memory
from threadpoolctl import threadpool_limits
from egoga import config as config_mod
cfg = config_mod.load_config(None, {"device": "cpu", "bev": {"res": 0.4, "supersample": 1},
                                    "ga": {"population": 16, "max_iter": 10}})
with threadpool_limits(limits=1, user_api="openmp"):  # one thread: fast on a busy machine as on an idle one
    res = bench_memory.long_run(1000, 160, cfg, sample_every=100, warmup=200)
print(json.dumps(res))
"""


def test_long_run_memory_grows_only_by_the_frame_records():
    """1000 frames at 160 x 49 (benchmarks/bench_memory.py, CI size): after 200 frames of warm-up the resident
    memory grows by at most 1.5x the per-frame records' own size (list over-allocation, allocator pages)
    plus 1 MiB (page and arena granularity, the frames decoded ahead). Measured: 0.7 MB over 800 frames,
    records 0.92 KB each, bound 2.1 MB. A leaked 160 x 49 frame per pair (7.8 KB) would add 6.3 MB.

    In a fresh interpreter: inside the suite's process, memory that earlier tests left for the collector
    can be handed back in the middle of the run (seen: -24 MB), which says nothing of this run."""
    import subprocess
    import sys

    bench_dir = Path(__file__).resolve().parents[1] / "benchmarks"
    proc = subprocess.run([sys.executable, "-c", _LONG_RUN, str(bench_dir)], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert [s["frame"] for s in res["samples"]][-1] == 999 and len(res["samples"]) == 11
    assert 500 < res["record_bytes"] < 2000  # ~15 values in a dict
    after = 1000 - 1 - 200
    bound_mb = after * 1.5 * res["record_bytes"] / 1e6 + 1.048576
    assert 0 <= res["growth_after_warmup_mb"] < bound_mb, res
    # The coarse search of this run (0.4 m cells, 16 candidates, 10 generations) scores pairs at confidence
    # 0.21-0.99, so a pair may dip under the 0.25 threshold and fall back (measured: 1 of 999 with
    # normalize_intensity, 0 without); every frame is still registered, none lost.
    assert res["flagged_pairs"]["fallback"] <= 5 and res["flagged_pairs"]["no_overlap"] == 0, res["flagged_pairs"]


def test_a_bonnet_in_view_is_read_by_neither_the_bev_nor_the_front_end():
    """The built-in road, 40 frames, with the vehicle's own bonnet over the bottom 20 rows (`disturb.bonnet_rows`:
    a fixed textured surface that moves with the camera, over the BEV's nearest road). Read, it pulls the pairs
    towards no motion and hands the front end tracks that do not move: forward error 0.045 m a pair and r_err 26.6
    (measured) against the clean road's 0.018 m and 2.7. With `camera.vehicle_rows = 20` nothing reads those rows,
    the normalisation's moments included: the poses are those of the clean road under the same mask, to the bit.
    The mask's own cost is the near road it takes away (20 of the image's 188 rows), and at 40 frames a single GA
    seed's forward error scatters with it (masked over read, seeds 0-5: 0.74, 0.39, 0.42, 0.55, 0.40, 0.54): the
    forward errors are compared as their means over GA seeds 0-3 (0.026 m masked against 0.051 read, measured);
    its r_err 2.3 is the clean road's again."""
    from egoga import config as config_mod
    from egoga.datasets import open_dataset
    from egoga.pipeline import OdometryPipeline

    src = open_dataset("synthetic", max_frames=40)

    def run(bonnet, rows, seed=0):
        over = {"device": "cpu", "disturb": {"bonnet_rows": bonnet}, "camera": {"vehicle_rows": rows or None},
                "ga": {"seed": seed}}
        return OdometryPipeline(src, config_mod.load_config(None, over, base=src.config_defaults)).run()

    read, masked, clean_masked = run(20, 0), run(20, 20), run(0, 20)
    err = read.summary["per_frame_error"]["dx_mean_abs_m"], read.summary["kitti"]["r_err_deg_per_100m"]
    assert err[0] > 0.04 and err[1] > 10.0, err
    np.testing.assert_array_equal(masked.poses, clean_masked.poses)
    dx = lambda r: r.summary["per_frame_error"]["dx_mean_abs_m"]  # noqa: E731
    read_dx = [dx(read)] + [dx(run(20, 0, seed)) for seed in (1, 2, 3)]
    masked_dx = [dx(masked)] + [dx(run(20, 20, seed)) for seed in (1, 2, 3)]
    assert np.mean(masked_dx) < 0.6 * np.mean(read_dx), (masked_dx, read_dx)
    assert masked.summary["kitti"]["r_err_deg_per_100m"] < 0.2 * err[1]


def test_a_curved_bonnet_is_read_by_nothing_under_its_scene_mask(tmp_path):
    """A bonnet whose edge is 30 rows high mid-image and drops to 12 at the sides (`disturb.bonnet_curve` 0.6) on
    the built-in road, 40 frames. Its exact mask as a PNG (`camera.scene_mask`, black on the bonnet) makes the poses
    those of the clean road under the same mask, to the bit: neither the BEV, the normalisation's moments, the
    front end's corners and tracks nor its texture test reads a bonnet pixel. Masking the whole band instead
    (`camera.vehicle_rows = 30`) also throws away the road beside the bonnet: t_err 2.72 % against the mask's 1.70
    over 80 frames (measured; the bonnet read: 10.0 %, r_err 42.7)."""
    import cv2

    from egoga import config as config_mod
    from egoga.datasets import open_dataset
    from egoga.disturb import DisturbedDataset, check_spec
    from egoga.pipeline import OdometryPipeline

    src = open_dataset("synthetic", max_frames=40)
    bonnet = {"bonnet_rows": 30, "bonnet_curve": 0.6}
    scene = DisturbedDataset(src, check_spec(bonnet)).bonnet_scene((src.camera.height_px, src.camera.width))
    assert (scene == 0).sum(axis=0).max() == 30 and (scene == 0).sum(axis=0).min() == 12
    cv2.imwrite(str(tmp_path / "mask.png"), scene)

    def run(disturb, camera):
        over = {"device": "cpu", "disturb": disturb, "camera": camera}
        return OdometryPipeline(src, config_mod.load_config(None, over, base=src.config_defaults)).run()

    mask = {"scene_mask": str(tmp_path / "mask.png")}
    read, masked, clean_masked = run(bonnet, {}), run(bonnet, mask), run({}, mask)
    band = run(bonnet, {"vehicle_rows": 30})
    np.testing.assert_array_equal(masked.poses, clean_masked.poses)
    t = {k: r.summary["kitti"]["t_err_pct"] for k, r in (("read", read), ("mask", masked), ("band", band))}
    assert t["mask"] < t["band"] < t["read"], t
    assert masked.summary["kitti"]["r_err_deg_per_100m"] < 0.2 * read.summary["kitti"]["r_err_deg_per_100m"]
    assert masked.summary["scene_mask"] == str(tmp_path / "mask.png")


def test_the_frames_own_pitch_reads_past_a_bonnet_under_its_mask():
    """A road camera's pitch as its frames' direction of travel shows it (a folder without `pitch:`, the KITTI
    check: `frames_pitch_seen`) skips a pair whose median corner flow is under 2 px. A bonnet's corners do not
    move, so with a curved bonnet 40 rows high over the built-in road no pair counts and no pitch is read
    (measured: None for 0.0215 on the clean frames). Given the camera's scene pixels, no corner is taken on it:
    0.0188 (the truth 0.02; the mask takes the nearest road's tracks too)."""
    from egoga.datasets import open_dataset
    from egoga.datasets.kitti import frames_pitch_seen
    from egoga.disturb import DisturbedDataset, check_spec

    src = open_dataset("synthetic", max_frames=61)
    cam = src.camera
    K = [[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1]]
    clean = frames_pitch_seen((src[i].image for i in range(61)), K)
    dd = DisturbedDataset(src, check_spec({"bonnet_rows": 40, "bonnet_curve": 0.5}))
    scene = dd.bonnet_scene((cam.height_px, cam.width))
    assert clean is not None and abs(clean[0] - cam.pitch) < 0.003
    assert frames_pitch_seen((dd[i].image for i in range(61)), K) is None
    masked = frames_pitch_seen((dd[i].image for i in range(61)), K, scene=scene)
    assert masked is not None and masked[1] >= 50 and abs(masked[0] - cam.pitch) < 0.003, masked
