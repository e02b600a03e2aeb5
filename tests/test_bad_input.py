"""Bad input: each defect gives a typed error naming the file and the problem; through the CLI one line
on stderr, exit code 2 and no result file left behind. Bad config values are ConfigErrors naming the key.

The fake KITTI trees are generated (Pillow PNGs of smooth noise), so nothing here needs the KITTI data.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from egoga import config as config_mod
from egoga.cli import app
from egoga.datasets import KittiDataset
from egoga.errors import CalibrationError, ConfigError, DataError, EgogaError, FrameError, PosesError
from egoga.pipeline import OdometryPipeline

N, W, H = 4, 160, 64
P0 = "P0: 150 0 80 0 0 150 20 0 0 0 1 0\n"  # ground from ~4 m (bottom row) to the horizon (row 20)


def _texture(seed: int, w: int = W, h: int = H) -> np.ndarray:
    rng = np.random.default_rng(seed)
    small = Image.fromarray(rng.integers(0, 256, (h // 4, w // 4), dtype=np.uint8))
    return np.asarray(small.resize((w, h), Image.BILINEAR))


def make_tree(root: Path, n: int = N) -> Path:
    """ROOT/sequences/00/{image_0/*.png, calib.txt, times.txt}, no poses/ (an unannotated sequence)."""
    seq = root / "sequences" / "00"
    (seq / "image_0").mkdir(parents=True)
    for i in range(n):
        Image.fromarray(_texture(i)).save(seq / "image_0" / f"{i:06d}.png")
    (seq / "calib.txt").write_text(P0)
    (seq / "times.txt").write_text("".join(f"{0.1 * i:.6e}\n" for i in range(n)))
    return seq


def _frame(seq: Path, i: int) -> Path:
    return seq / "image_0" / f"{i:06d}.png"


def _write_poses(root: Path, count: int) -> Path:
    (root / "poses").mkdir(exist_ok=True)
    p = root / "poses" / "00.txt"
    p.write_text("".join(f"1 0 0 0 0 1 0 0 0 0 1 {1.0 * i}\n" for i in range(count)))
    return p


# Each defect: (break the tree, error class, the file at fault relative to the sequence folder or
# ROOT, a regex the problem must match). "at_run" marks defects found while decoding, after the
# dataset opened.
def _corrupt(seq):
    _frame(seq, 2).write_bytes(b"\x89PNX this is not a png at all" * 8)


def _other_size(seq):
    Image.fromarray(_texture(9, 120, 48)).save(_frame(seq, 2))


def _corrupt_first(seq):
    _frame(seq, 0).write_bytes(b"garbage")


def _no_calib(seq):
    (seq / "calib.txt").unlink()


def _p0_11(seq):
    (seq / "calib.txt").write_text("P0: 150 0 80 0 0 150 20 0 0 0 1\n")


def _p0_text(seq):
    (seq / "calib.txt").write_text("P0: 150 0 80 0 0 fy 20 0 0 0 1 0\n")


def _calib_no_colon(seq):
    (seq / "calib.txt").write_text("P0 150 0 80 0 0 150 20 0 0 0 1 0\n")


def _p0_nan(seq):
    (seq / "calib.txt").write_text("P0: nan 0 80 0 0 150 20 0 0 0 1 0\n")


def _p0_zero_fx(seq):
    (seq / "calib.txt").write_text("P0: 0 0 80 0 0 150 20 0 0 0 1 0\n")


def _p0_skew(seq):
    (seq / "calib.txt").write_text("P0: 150 3 80 0 0 150 20 0 0 0 1 0\n")


def _p0_bottom_row(seq):
    (seq / "calib.txt").write_text("P0: 150 0 80 0 0 150 20 0 0 0 0 0\n")


def _pose_not_rotation(seq):
    p = _write_poses(seq.parents[1], N)
    lines = p.read_text().splitlines()
    lines[1] = "1 0 0 0 0 2 0 1 0 0 1 1"  # a scaled axis on line 2
    p.write_text("\n".join(lines) + "\n")


def _no_p0(seq):
    (seq / "calib.txt").write_text("P1: 150 0 80 0 0 150 20 0 0 0 1 0\n")


def _short_poses(seq):
    _write_poses(seq.parents[1], N - 2)


def _bad_pose_line(seq):
    p = _write_poses(seq.parents[1], N)
    lines = p.read_text().splitlines()
    lines[2] = "1 0 0 0 0 1 0 0 0 0 1"  # 11 numbers on line 3
    p.write_text("\n".join(lines) + "\n")


def _empty_folder(seq):
    for p in (seq / "image_0").iterdir():
        p.unlink()


def _short_times(seq):
    (seq / "times.txt").write_text("0.0\n0.1\n")


def _times_not_increasing(seq):
    (seq / "times.txt").write_text("0.0\n0.1\n0.1\n0.3\n")


CALIB = "sequences/00/calib.txt"
FRAME0 = "sequences/00/image_0/000000.png"
FRAME2 = "sequences/00/image_0/000002.png"
DEFECTS = {
    "corrupt_frame": (_corrupt, FrameError, FRAME2, r"cannot decode image", True),
    "frame_other_size": (_other_size, FrameError, FRAME2,
                         r"frame is 120x48 pixels, the sequence's frames are 160x64", True),
    "corrupt_first_frame": (_corrupt_first, FrameError, FRAME0, r"cannot read image", False),
    "missing_calib": (_no_calib, CalibrationError, CALIB, r"calibration file not found", False),
    "p0_11_numbers": (_p0_11, CalibrationError, CALIB, r"P0 must hold 12 numbers.*got 11", False),
    "p0_not_numeric": (_p0_text, CalibrationError, CALIB, r"line 1: P0 .*not a number", False),
    "calib_no_colon": (_calib_no_colon, CalibrationError, CALIB, r"line 1: expected 'key: values'", False),
    "p0_nan": (_p0_nan, CalibrationError, CALIB, r"fx is not finite", False),
    "p0_zero_fx": (_p0_zero_fx, CalibrationError, CALIB, r"focal lengths must be positive.*fx=0", False),
    "no_p0": (_no_p0, CalibrationError, CALIB, r"no P0 .* or K .* entry", False),
    "p0_skew": (_p0_skew, CalibrationError, CALIB, r"P0\[0\]\[1\] \(skew\) is 3\.0", False),
    "p0_bottom_row": (_p0_bottom_row, CalibrationError, CALIB, r"bottom row of P0's 3x3 part must be \(0, 0, 1\)",
                      False),
    "pose_not_rotation": (_pose_not_rotation, PosesError, "poses/00.txt", r"line 2: the 3x3 part is not a rotation",
                          False),
    "short_poses": (_short_poses, PosesError, "poses/00.txt", r"holds 2 poses but the sequence has 4 frames",
                    False),
    "bad_pose_line": (_bad_pose_line, PosesError, "poses/00.txt", r"line 3: expected 12 numbers, got 11",
                      False),
    "empty_image_folder": (_empty_folder, FrameError, "sequences/00/image_0", r"holds no images", False),
    "short_times": (_short_times, PosesError, "sequences/00/times.txt",
                    r"holds 2 timestamps but the sequence has 4 frames", False),
    "times_not_increasing": (_times_not_increasing, PosesError, "sequences/00/times.txt",
                             r"line 3: timestamp 0.1 is not after the previous one", False),
}

CPU = {"device": "cpu"}


def _run(root: Path, out: Path | None = None):
    ds = KittiDataset(root=root, sequence="00")
    return OdometryPipeline(ds, config_mod.load_config(None, CPU), out_dir=out).run()


def test_intact_tree_runs(tmp_path):
    """The control: the generated tree without a defect runs (no poses/: the built-in road motions seed
    the LUT, warned)."""
    make_tree(tmp_path)
    with pytest.warns(UserWarning, match="built-in road motions"):
        r = _run(tmp_path, tmp_path / "out")
    assert r.frames == N and r.poses.shape == (N, 3) and np.all(np.isfinite(r.poses))
    assert (tmp_path / "out" / "00_poses_kitti.txt").is_file()


@pytest.mark.parametrize("name", list(DEFECTS))
def test_defect_raises_typed_error(tmp_path, name):
    brk, cls, rel, problem, at_run = DEFECTS[name]
    seq = make_tree(tmp_path)
    brk(seq)
    if at_run:  # the tree opens (frame 0 is fine); decoding frame 2 fails mid-run
        out = tmp_path / "out"
        out.mkdir()  # an earlier run's results: a failed run leaves them as they were
        (out / "00_poses_kitti.txt").write_text("earlier run\n")
        (out / "summary.json").write_text(json.dumps({"egoga_version": "test",
                                                      "files": ["00_poses_kitti.txt", "summary.json"]}))
        ds = KittiDataset(root=tmp_path, sequence="00")
        pipe = OdometryPipeline(ds, config_mod.load_config(None, CPU), out_dir=out)
        with pytest.warns(UserWarning, match="built-in road motions"), pytest.raises(cls) as ei:
            pipe.run()
        # nothing written over them or beside them, no staging folder left
        assert sorted(p.name for p in out.iterdir()) == ["00_poses_kitti.txt", "summary.json"]
        assert (out / "00_poses_kitti.txt").read_text() == "earlier run\n"
    else:  # found as the dataset opens: before a pipeline, which alone writes results, exists
        with pytest.raises(cls) as ei:
            KittiDataset(root=tmp_path, sequence="00")
    e = ei.value
    assert isinstance(e, DataError) and isinstance(e, EgogaError)
    assert e.path == str(tmp_path / rel)
    assert str(e).startswith(str(tmp_path / rel) + ": ")
    assert re.search(problem, e.problem), e.problem


def test_frame_deleted_after_open(tmp_path):
    """A frame listed when the dataset opened but gone when it is decoded: FrameError naming it."""
    seq = make_tree(tmp_path)
    ds = KittiDataset(root=tmp_path, sequence="00")
    _frame(seq, 3).unlink()
    out = tmp_path / "out"
    out.mkdir()  # an existing result folder stays as it was
    pipe = OdometryPipeline(ds, config_mod.load_config(None, CPU), out_dir=out)
    with pytest.warns(UserWarning), pytest.raises(FrameError, match="frame file not found") as ei:
        pipe.run()
    assert ei.value.path == str(_frame(seq, 3))
    assert list(out.iterdir()) == []


@pytest.mark.parametrize("name", list(DEFECTS))
def test_defect_through_cli(tmp_path, name):
    brk, _, rel, problem, _ = DEFECTS[name]
    seq = make_tree(tmp_path)
    brk(seq)
    out = tmp_path / "out"
    out.mkdir()
    res = CliRunner().invoke(app, ["run", "--dataset", "kitti", "--root", str(tmp_path), "--sequence", "00",
                                   "--out", str(out), "--device", "cpu", "--no-plot"])
    assert res.exit_code == 2, res.output
    assert res.stdout == ""
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr  # one line, no traceback
    assert lines[0].startswith(f"error: {tmp_path / rel}: ")
    assert re.search(problem, lines[0])
    assert list(out.iterdir()) == []  # no result file, no temporary folder


def test_intact_tree_through_cli(tmp_path):
    make_tree(tmp_path)
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["run", "--dataset", "kitti", "--root", str(tmp_path), "--sequence", "00",
                                   "--out", str(out), "--device", "cpu", "--no-plot"])
    assert res.exit_code == 0, res.output
    assert "built-in road motions" in res.stderr and "mounting pitch" in res.stderr
    assert len((out / "00_poses_kitti.txt").read_text().splitlines()) == N


# -- config --------------------------------------------------------------------------------------

@pytest.mark.parametrize("overrides, message", [
    ({"ga": {"population": 48}}, r"ga\.population must be a power of two.*48"),
    ({"device": "tpu"}, r"device must be one of auto, cpu, cuda or cuda:N \(N a CUDA device's ordinal\), got 'tpu'"),
    ({"bev": {"res": 0.0}}, r"bev\.res must be finite and positive"),
    ({"bev": {"res": -0.1}}, r"bev\.res must be finite and positive"),
    ({"bev": {"res": "fine"}}, r"bev\.res: invalid value 'fine' \(expected float\)"),
    ({"bev": {"mode": "topdown"}}, r"bev\.mode must be 'project', 'image' or null"),
    ({"bev": {"x_min": 30.0}}, r"bev\.x_max must be greater than bev\.x_min"),
    ({"ga": {"population": "many"}}, r"ga\.population: invalid value 'many' \(expected int\)"),
    ({"ga": {"mutation_sigma": [0.1, 0.1]}}, r"ga\.mutation_sigma: invalid value"),
    ({"ga": 64}, r"ga must be a table of options"),
    ({"lut": {"alpha": 13}}, r"lut\.alpha must be an integer in \[0, 12\]"),
    ({"lut": {"seed": "zero"}}, r"lut\.seed must be an integer"),
    ({"lut": {"seed": -5}}, r"lut\.seed must be an integer in \[0, 2\^32\)"),  # sklearn's k-means crashed on it
    ({"lut": {"alpha": True}}, r"lut\.alpha must be an integer in \[0, 12\]"),
    ({"ga": {"residual_clamp": float("nan")}}, r"ga\.residual_clamp must be finite and >= 0"),  # every pair fell back
    ({"ga": {"residual_clamp": -1.0}}, r"ga\.residual_clamp must be finite and >= 0"),
    ({"ga": {"residual_clamp": True}}, r"ga\.residual_clamp: invalid value True \(expected float, not a boolean\)"),
    ({"ga": {"residual_clamp": 1e160}}, r"ga\.residual_clamp must be finite and >= 0, at most 1e6"),  # confidence NaN
    ({"ga": {"seed": True}}, r"ga\.seed: invalid value True \(expected int, not a boolean\)"),
    ({"ga": {"seed": -1}}, r"ga\.seed: invalid value -1 \(expected an integer in \[0, 2\^64\)\)"),
    ({"ga": {"population": 2**31}},
     r"ga\.population: invalid value 2147483648 \(expected an integer in \[-2\^31, 2\^31\)\)"),
    ({"ga": {"population": np.True_}}, r"ga\.population: invalid value True \(expected int, not a boolean\)"),
    ({"rotation": {"span_pairs": np.int64(51)}}, r"rotation\.span_pairs must be an integer in \[0, 50\].*got 51$"),
    ({"ga": {"mutation_sigma": [True, 0.0, 0.0]}}, r"ga\.mutation_sigma: invalid value \[True, 0\.0, 0\.0\]"),
    ({"bev": {"floor_res": True}}, r"bev\.floor_res: invalid value True"),
    ({"camera": {"height": True}},
     r"camera\.height must be a finite number > 0 \[m\] or null \(the dataset's\), got True"),
    ({"lut": {"path": 3}}, r"lut\.path must be a file name or null"),
    ({"camera": {"pitch": float("nan")}}, r"camera\.pitch must be a finite number in \[-pi/2, pi/2\].* or null"),
    ({"camera": {"pitch": 3.0}}, r"camera\.pitch must be a finite number in \[-pi/2, pi/2\].*, got 3\.0"),
    ({"camera": {"height": -1.65}}, r"camera\.height must be a finite number > 0 \[m\].*, got -1\.65"),
    ({"camera": {"vehicle_rows": -1}}, r"camera\.vehicle_rows must be an integer >= 0 .* or null .*, got -1"),
    ({"camera": {"vehicle_rows": 2.5}}, r"camera\.vehicle_rows must be an integer >= 0"),
    ({"odometry": {"min_texture_std": "low"}}, r"odometry\.min_texture_std must be a finite number"),
    ({"odometry": {"min_texture_std": -1.0}}, r"odometry\.min_texture_std must be a finite number >= 0"),
    ({"odometry": {"normalize_intensity": 1}}, r"odometry\.normalize_intensity must be true, false or null, got 1"),
    ({"gaa": {}}, r"unknown key 'gaa' \(known: bev, camera, device, disturb, ga, lut, odometry, output, rotation\)"),
    ({"ga": {"pop": 64}}, r"override\.ga: unknown key 'pop'"),
    ({"ga": {"corridor_half_width": -1.0}}, r"ga\.corridor_half_width must be in \[0, 1000\] m"),
    ({"ga": {"corridor_tight_radius": -1.0}}, r"ga\.corridor_tight_radius must be in \[0, 1000\] m"),
    ({"rotation": {"source": "imu"}}, r"rotation\.source must be 'image', 'none' or null"),
    ({"rotation": {"lock": ["yaw"]}}, r"rotation\.lock must be a list of distinct genes"),
    ({"rotation": {"lock": ["dtheta", "dtheta"]}}, r"rotation\.lock must be a list of distinct genes"),
    ({"rotation": {"features": 4}}, r"rotation\.features must be an integer in \[8, 100000\]"),
    ({"rotation": {"max_sigma_deg": 0}}, r"rotation\.max_sigma_deg must be a positive number"),
    ({"rotation": {"standstill": 1}}, r"rotation\.standstill must be true or false, got 1"),
    ({"rotation": {"standstill": "no"}}, r"rotation\.standstill must be true or false"),
    ({"rotation": {"road_distance": 0}}, r"rotation\.road_distance must be true or false, got 0"),
    ({"rotation": {"window_px": 10}}, r"rotation\.window_px must be an odd integer in \[5, 101\]"),
    ({"rotation": {"levels": 9}}, r"rotation\.levels must be an integer in \[0, 6\]"),
    ({"rotation": {"span_pairs": -1}}, r"rotation\.span_pairs must be an integer in \[0, 50\]"),
    ({"rotation": {"span_pairs": 51}}, r"rotation\.span_pairs must be an integer in \[0, 50\]"),
    ({"rotation": {"span_pairs": True}}, r"rotation\.span_pairs must be an integer in \[0, 50\]"),
    ({"rotation": {"span_pairs": 2.0}}, r"rotation\.span_pairs must be an integer in \[0, 50\]"),
    ({"odometry": {"accel_scale": 0.5}}, r"odometry\.accel_scale must be a number in \[-0.1, 0.1\]"),
    ({"odometry": {"accel_scale": "yes"}}, r"odometry\.accel_scale must be a number in \[-0.1, 0.1\]"),
    ({"odometry": {"accel_window": 0.0}}, r"odometry\.accel_window must be a number in \[0.05, 10\]"),
    ({"odometry": {"max_accel": -1.0}}, r"odometry\.max_accel must be a number in \[0, 1000\]"),
    ({"odometry": {"max_accel": True}}, r"odometry\.max_accel must be a number in \[0, 1000\]"),
    ({"odometry": {"max_accel": float("nan")}}, r"odometry\.max_accel must be a number in \[0, 1000\]"),
    ({"odometry": {"speed_slack": -0.1}}, r"odometry\.speed_slack must be a number in \[0, 100\]"),
    ({"odometry": {"speed_slack": "a"}}, r"odometry\.speed_slack must be a number in \[0, 100\]"),
    ({"odometry": {"lateral": "holonomic"}}, r"odometry\.lateral must be 'kinematic', 'search' or null"),
    ({"odometry": {"lever_arm": 12.0}}, r"odometry\.lever_arm must be a number in \[-10, 10\]"),
    ({"odometry": {"lever_arm": True}}, r"odometry\.lever_arm must be a number in \[-10, 10\]"),
    ({"odometry": {"crab_angle": 0.5}}, r"odometry\.crab_angle must be a number in \[-0.1, 0.1\]"),
    ({"output": {"roll_leak_per_m": -0.001}}, r"output\.roll_leak_per_m must be a number in \[0, 1\]"),
    ({"output": {"roll_leak_per_m": float("nan")}}, r"output\.roll_leak_per_m must be a number in \[0, 1\]"),
    ({"output": {"roll_leak_per_m": True}}, r"output\.roll_leak_per_m must be a number in \[0, 1\]"),
    ({"output": {"axes_pitch": 0.2}}, r"output\.axes_pitch must be null or a number in \[-0\.1, 0\.1\]"),
    ({"output": {"axes_pitch": "up"}}, r"output\.axes_pitch must be null or a number"),
    ({"output": {"axes_pitch": float("inf")}}, r"output\.axes_pitch must be null or a number"),
])
def test_bad_config_value(overrides, message):
    with pytest.raises(ConfigError, match=message) as ei:
        config_mod.load_config(None, overrides)
    assert isinstance(ei.value, EgogaError)
    assert "\n" not in str(ei.value)  # the CLI prints it as one line


def _leaves(cfg):
    for v in cfg.values():
        if isinstance(v, dict):
            yield from _leaves(v)
        elif isinstance(v, list):
            yield from v
        else:
            yield v


def test_numpy_scalars_in_a_config_are_the_python_numbers_they_hold():
    """np.int64(64) as ga.population passed validation and crashed the run at its end (config.json: int64 is not
    JSON serializable), np.float32 camera.pitch and np.int64 lut.seed, lut.alpha or rotation.span_pairs were
    refused: a numpy scalar (or array) in a config is the Python int, float or bool it holds, before validation.
    A float32 reads as the shortest decimal that rounds to it, as the C++ structs' float fields do."""
    numpy = {"ga": {"population": np.int64(32), "seed": np.uint32(3), "min_overlap": np.float32(0.25),
                    "mutation_sigma": np.array([0.05, 0.02, 0.004]),
                    "seed_sigma": [np.float32(0.1), np.int64(0), 0.005]},
             "camera": {"pitch": np.float32(0.02), "height": np.int32(2)},
             "bev": {"res": np.float64(0.2)},
             "lut": {"seed": np.int64(1), "alpha": np.int64(4)},
             "rotation": {"span_pairs": np.int64(3), "standstill": np.bool_(False), "workers": np.uint8(2)},
             "odometry": {"min_confidence": np.float64(0.1), "normalize_intensity": np.True_}}
    python = {"ga": {"population": 32, "seed": 3, "min_overlap": 0.25, "mutation_sigma": [0.05, 0.02, 0.004],
                     "seed_sigma": [0.1, 0, 0.005]},
              "camera": {"pitch": 0.02, "height": 2},
              "bev": {"res": 0.2},
              "lut": {"seed": 1, "alpha": 4},
              "rotation": {"span_pairs": 3, "standstill": False, "workers": 2},
              "odometry": {"min_confidence": 0.1, "normalize_intensity": True}}
    cfg = config_mod.load_config(None, numpy)
    assert cfg == config_mod.load_config(None, python)
    assert all(type(v) in (int, float, bool, str, type(None)) for v in _leaves(cfg)), cfg
    assert type(cfg["camera"]["height"]) is int and type(cfg["rotation"]["standstill"]) is bool
    json.dumps(cfg)  # what the run writes as config.json


def test_config_file_errors(tmp_path):
    with pytest.raises(ConfigError, match="config file not found"):
        config_mod.load_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[ga\npopulation = 64\n")
    with pytest.raises(ConfigError, match=r"bad\.toml: cannot parse config file"):
        config_mod.load_config(bad)
    lst = tmp_path / "list.json"
    lst.write_text("[1, 2]")
    with pytest.raises(ConfigError, match="a config file is a table of sections"):
        config_mod.load_config(lst)
    unk = tmp_path / "unknown.toml"
    unk.write_text("[ga]\npopulaton = 64\n")
    with pytest.raises(ConfigError, match=rf"{unk}\.ga: unknown key 'populaton'"):
        config_mod.load_config(unk)


def test_config_error_through_cli_is_one_intact_line(tmp_path):
    """The message is printed verbatim: brackets in it are not taken for rich markup."""
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"ga": {"x[/y]": 1}}))
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["run", "-n", "3", "--config", str(cfg), "--out", str(out)])
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert lines == [f"error: {cfg}.ga: unknown key 'x[/y]' (known: " + ", ".join(
        sorted(config_mod.default_config()["ga"])) + ")"]
    assert not out.exists()


def test_unknown_dataset_through_cli(tmp_path):
    res = CliRunner().invoke(app, ["run", "--dataset", "euroc", "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    assert res.stderr.strip().splitlines() == [
        "error: unknown dataset 'euroc'; choose one of folder, indoor, kitti, replay, synthetic"]


# -- a camera's calibration (datasets.base.CameraSpec) ---------------------------------------------

_CAM = dict(width=620, height_px=188, fx=359.4, fy=359.4, cx=303.6, cy=92.6)


@pytest.mark.parametrize("field, value, message", [
    ("pitch", float("nan"),
     r"camera\.pitch must be a finite number in \[-pi/2, pi/2\] \[rad, positive down\], got nan"),
    ("pitch", 2.0, r"camera\.pitch must be a finite number in \[-pi/2, pi/2\]"),
    ("pitch", None, r"camera\.pitch must be a finite number .*got None"),
    ("roll", float("inf"), r"camera\.roll must be a finite number in \[-0\.8, 0\.8\] \[rad\], got inf"),
    ("height", "1.65", r"camera\.height must be a finite number > 0 \[m\], got '1\.65'"),
    ("height", 0.0, r"camera\.height must be a finite number > 0 \[m\], got 0\.0"),
    ("height", True, r"camera\.height must be a finite number > 0 \[m\], got True"),
    ("width", 0, r"camera\.width must be an integer of at least 2 \[px\], got 0"),
    ("height_px", 188.0, r"camera\.height_px must be an integer of at least 2 \[px\], got 188\.0"),
    ("fx", -359.4, r"camera\.fx must be a finite number > 0 \[px\], got -359\.4"),
    ("fy", float("nan"), r"camera\.fy must be a finite number > 0 \[px\], got nan"),
    ("cx", None, r"camera\.cx must be a finite number \[px\], got None"),
    ("bev_mode", "IMAGE", r"camera\.bev_mode must be 'project' or 'image', got 'IMAGE'"),
    ("bev_mode", "floor", r"camera\.bev_mode must be 'project' or 'image', got 'floor'"),
    ("floor_res", -0.01, r"camera\.floor_res must be a finite number >= 0 \[m per pixel, 0: height / fx\], got -0\.01"),
    ("accel_scale", float("nan"), r"camera\.accel_scale must be a finite number or None \[s\^2/m\], got nan"),
    ("lever_arm", float("nan"), r"camera\.lever_arm must be a finite number or None \[m\], got nan"),
    ("crab_angle", None, r"camera\.crab_angle must be a finite number \[rad\], got None"),
    ("axes_pitch", float("nan"), r"camera\.axes_pitch must be a finite number \[rad\], got nan"),
    ("max_sigma_deg", 0.0, r"camera\.max_sigma_deg must be a finite number > 0 or None \[deg\], got 0\.0"),
])
def test_a_bad_camera_spec_is_a_config_error_naming_the_field(field, value, message):
    """CameraSpec checked nothing: pitch=nan failed as "R_vehicle_camera: expected a finite 3x3 rotation",
    bev_mode="IMAGE" as KeyError 'IMAGE', height="1.65" as a nanobind TypeError, axes_pitch=nan after every
    frame. Each field is checked where the spec is made, and again when dataclasses.replace makes one."""
    from dataclasses import replace

    from egoga.datasets.base import CameraSpec

    with pytest.raises(ConfigError, match=message):
        CameraSpec(**{**_CAM, field: value})
    with pytest.raises(ConfigError, match=message):
        replace(CameraSpec(**_CAM), **{field: value})


def test_camera_spec_holds_python_numbers():
    """Numpy scalars (a calibration read with numpy) are the Python numbers they hold; the config's camera
    overrides reach the spec through the same checks."""
    from egoga.datasets.base import CameraSpec
    from egoga.datasets.synthetic import DEFAULT_CAMERA

    cam = CameraSpec(width=np.int64(620), height_px=np.int32(188), fx=np.float64(359.4), fy=359, cx=303.6, cy=92.6,
                     pitch=np.float32(0.02), bev_mode=np.str_("project"), lever_arm=np.float32(0.85))
    assert type(cam.width) is int and type(cam.height_px) is int and type(cam.fy) is float
    assert cam.pitch == 0.02 and cam.lever_arm == 0.85 and type(cam.bev_mode) is str
    assert cam == CameraSpec(width=620, height_px=188, fx=359.4, fy=359.0, cx=303.6, cy=92.6, pitch=0.02,
                             lever_arm=0.85)
    json.dumps(cam.__dict__)
    with pytest.raises(ConfigError, match=r"camera\.pitch must be a finite number in \[-pi/2, pi/2\].* or null "
                                          r"\(the dataset's\), got 2\.0"):  # the config checks it by the spec's rule
        config_mod.load_config(None, {"camera": {"pitch": 2.0}})
    cfg = config_mod.load_config(None)
    cfg["camera"]["pitch"] = 2.0  # past the config's check: the resolved spec refuses it too
    with pytest.raises(ConfigError, match=r"camera\.pitch must be a finite number in \[-pi/2, pi/2\].*got 2\.0"):
        config_mod.resolve_camera(cfg, DEFAULT_CAMERA)


def test_a_folder_calibration_out_of_range_names_its_file(tmp_path):
    """A calib.txt value the camera cannot take (camera_height: -1) is a CalibrationError naming the file."""
    from egoga.datasets import FolderDataset

    root = make_tree(tmp_path) / "image_0"
    (root / "calib.txt").write_text(P0 + "camera_height: -1\n")
    with pytest.raises(CalibrationError, match=r"calib\.txt: camera\.height must be a finite number > 0 \[m\], "
                                               r"got -1\.0") as ei:
        FolderDataset(root=root)
    assert ei.value.path == str(root / "calib.txt")


# -- arrays and values handed to the core (egoga._core) -------------------------------------------

FW, FH = 64, 48  # a camera looking down at a floor: the image is the BEV


def _floor_config():
    from egoga import _core

    cfg = _core.OdometryConfig()
    cam = cfg.camera
    cam.width, cam.height_px, cam.fx, cam.fy, cam.cx, cam.cy, cam.height = FW, FH, 200.0, 200.0, FW / 2, FH / 2, 2.0
    cfg.camera = cam
    bev = cfg.bev
    bev.mode = _core.BevMode.image
    cfg.bev = bev
    cfg.device = _core.Device.cpu
    ga = cfg.ga
    ga.max_iter = 3
    cfg.ga = ga
    return cfg


def _floor_odometry():
    from egoga import _core

    return _core.Odometry(_floor_config(), np.zeros((0, 3), np.float32))


def _image_calls(odo):
    """Every entry point of the core that takes a frame, as name -> call(frame)."""
    from egoga import _core

    return {
        "register_frame": lambda a: odo.register_frame(a, 0.0),
        "register_frames": lambda a: odo.register_frames([a], [0.0]),
        "load_frame": lambda a: odo.load_frame(a, 0),
        "grey_moments": _core.grey_moments,
        "map_grey_levels": lambda a: _core.map_grey_levels(a, (100.0, 20.0), (110.0, 30.0)),
    }


@pytest.mark.parametrize("dtype", ["float64", "float32", "uint16", "int8", "bool"])
def test_a_frame_that_is_not_uint8_is_a_frame_error(dtype):
    """A float frame in [0, 1] was cast to an all-black (textureless) uint8 frame and a 16-bit one wrapped
    round, without an error: nothing is converted, the dtype is named."""
    frame = (_texture(1, FW, FH) / 255.0).astype(dtype) if dtype.startswith("float") else \
        _texture(1, FW, FH).astype(dtype)
    odo = _floor_odometry()
    for call in _image_calls(odo).values():
        with pytest.raises(FrameError, match=rf"2-D uint8 array .* got dtype {dtype} of shape \({FH}, {FW}\)"):
            call(frame)
        call(_texture(1, FW, FH))  # the uint8 frame itself is taken
        odo.reset()
    with pytest.raises(FrameError, match="frame 1 of the batch: a frame must be a 2-D uint8 array"):
        odo.register_frames([_texture(1, FW, FH), frame], [0.0, 0.1])
    with pytest.raises(FrameError, match="got a list"):
        odo.register_frame(_texture(1, FW, FH).tolist(), 0.0)
    assert odo.frames == 0


def test_a_frame_whose_layout_the_core_cannot_take_is_a_frame_error():
    """Sizes and strides are ints in the core: a row stride of 2^31 bytes or more was truncated (wrong
    rows, or a read outside the array in grey_moments, which checks no camera size), and an empty,
    flipped, broadcast or overlapping frame is refused by name on every entry point."""
    from numpy.lib.stride_tricks import as_strided

    buf = np.zeros(FW * FH, np.uint8)  # the views below are refused before anything reads them
    cases = {
        "empty frame": [np.zeros((0, 0), np.uint8), np.zeros((0, FW), np.uint8)],
        "negative or zero row stride": [_texture(1, FW, FH)[::-1], np.broadcast_to(buf[:FW], (FH, FW))],
        "row stride smaller than the frame's width": [as_strided(buf, (FH, FW), (FW // 2, 1))],
        "row stride of 2\\^31 bytes or more": [as_strided(buf, (FH, FW), (2**31, 1)),
                                               as_strided(buf, (FH, FW), (2**32 + FW, 1))],
    }
    odo = _floor_odometry()
    for message, frames in cases.items():
        for frame in frames:
            for call in _image_calls(odo).values():
                with pytest.raises(FrameError, match=message):
                    call(frame)
    assert odo.frames == 0


def test_load_frame_is_refused_while_the_stream_holds_frames():
    """Every BEV slot holds the stream's frames (the reference, the current one, the next): a diagnostic
    load_frame into one made the next register_frame measure against it, without an error. It is a
    UsageError until reset(), and the stream goes on as if it had not been called."""
    from egoga.errors import UsageError

    frames = [_texture(k, FW, FH) for k in range(3)]
    clean, odo = _floor_odometry(), _floor_odometry()
    for k, f in enumerate(frames[:2]):
        clean.register_frame(f, 0.1 * k)
        odo.register_frame(f, 0.1 * k)
    for slot in (0, 1, 2):
        with pytest.raises(UsageError, match=r"load_frame would overwrite .* \(2 frames registered\): call reset"):
            odo.load_frame(frames[0], slot)
    assert odo.register_frame(frames[2], 0.2).genes == clean.register_frame(frames[2], 0.2).genes
    odo.reset()
    assert odo.load_frame(frames[0], 1) == _floor_odometry().load_frame(frames[0], 1)


@pytest.mark.parametrize("camera, bev, message", [
    ({}, {"floor_res": 1e-50}, "cell size .* must be a normal float"),
    ({}, {"floor_res": 1e300}, "cell size .* must be a normal float"),
    ({}, {"floor_res": 1e38}, "grid's extent finite in float"),  # a normal float, 32 cells of it are not
    ({"fx": 1e300, "fy": 1e300}, {}, "cell size .* must be a normal float"),
    ({"height": 1e-60}, {}, "cell size .* must be a normal float"),
    ({"cy": 1e300}, {}, "edges must lie within 65536 px"),
    ({"cx": 1e7, "cy": 1e7}, {}, "edges must lie within 65536 px"),
    ({"cx": -7e4}, {}, "edges must lie within 65536 px"),
    # 8000 x 4000 px: the image is the grid, past the projected grid's 16 M cells (int cell counts)
    ({"width": 8000, "height_px": 4000, "cx": 4000.0, "cy": 2000.0}, {}, r"8000x4000 px exceeds its 16 M cells"),
])
def test_a_floor_grid_the_float_cost_cannot_resolve_is_a_config_error(camera, bev, message):
    """Image mode (the image is the BEV): BevConfig.check takes any floor_res >= 0, and a grid of cell size
    0 or inf in float (floor_res 1e-50 or 1e300, height / fx out of range), or with its edges 1e7 px off
    the principal point, flagged every pair no_overlap for good or gave (0, 0, 0) motions; an image past the
    projected grid's 16 M cells would overflow the backends' int cell counts."""
    from egoga import _core

    cfg = _floor_config()
    cam, b = cfg.camera, cfg.bev
    for k, v in camera.items():
        setattr(cam, k, v)
    for k, v in bev.items():
        setattr(b, k, v)
    cfg.camera, cfg.bev = cam, b
    cfg.check()  # what the camera and the grid options say alone
    with pytest.raises(ConfigError, match=message):
        _core.build_bev_map(cfg.camera, cfg.bev)
    with pytest.raises(ConfigError, match=message):
        _core.Odometry(cfg, np.zeros((0, 3), np.float32))


def test_a_malformed_sequence_argument_is_a_config_error():
    """nb::cast threw std::bad_cast (a RuntimeError that said nothing of what was expected) for a rotation,
    a motion, a corridor or a sigma that is not a sequence of numbers."""
    from egoga import _core

    odo = _floor_odometry()
    odo.register_frame(_texture(0, FW, FH), 0.0)
    frame, cands = _texture(1, FW, FH), np.zeros((1, 3), np.float32)
    for rotation in (("a", 0, 0), 5, "abc"):
        with pytest.raises(ConfigError, match=r"a rotation prior is \(dtheta, dpitch, droll.* got "):
            odo.register_frame(frame, 0.1, rotation)
        with pytest.raises(ConfigError, match=r"a rotation prior is"):
            odo.register_frames([frame], [0.1], [rotation])
    fresh = _floor_odometry()
    with pytest.raises(ConfigError, match=r"a corridor is \(kappa, half_width\).* got 'abc'"):
        fresh.evaluate(0, 1, cands, corridor="abc")
    with pytest.raises(ConfigError, match=r"a motion is three numbers .* got 5"):
        fresh.search(0, 1, 5, 0)
    g = _core.GaConfig()
    with pytest.raises(ConfigError, match=r"a motion is three numbers .* got 0\.1"):
        g.seed_sigma = 0.1
    with pytest.raises(ConfigError, match=r"plane sigmas are four numbers .* got 'abcd'"):
        g.plane_seed_sigma = "abcd"
    assert odo.frames == 1


def test_vehicle_rows_the_image_cannot_hold_are_a_config_error():
    """camera.vehicle_rows over the image's height (less the two rows the BEV needs) is refused by the core's
    camera check, in one line naming the field and the image's height."""
    from egoga.datasets import open_dataset
    from egoga.pipeline import OdometryPipeline

    ds = open_dataset("synthetic", max_frames=3)
    with pytest.raises(ConfigError, match=r"vehicle_rows .* must be in \[0, 186\] for an image 188 px high, got 187"):
        OdometryPipeline(ds, {"device": "cpu", "camera": {"vehicle_rows": 187}}).run()


def test_a_scene_mask_that_does_not_fit_is_a_config_error_before_the_run(tmp_path):
    """camera.scene_mask: a file that is missing, no image, of another size than the frames or black everywhere
    (every pixel the vehicle), and a value that is no path, are each a ConfigError in one line naming the key
    and what is wrong, raised where the run's camera is resolved, before any frame. An array given to CameraSpec
    is checked alike; a 0/1 mask of bools reads as 0 vehicle, else scene."""
    import cv2

    from egoga.datasets import open_dataset
    from egoga.datasets.base import CameraSpec
    from egoga.pipeline import OdometryPipeline

    ds = open_dataset("synthetic", max_frames=3)
    h, w = ds.camera.height_px, ds.camera.width
    cv2.imwrite(str(tmp_path / "small.png"), np.full((h - 1, w), 255, np.uint8))
    cv2.imwrite(str(tmp_path / "black.png"), np.zeros((h, w), np.uint8))
    (tmp_path / "notes.png").write_text("not an image")
    cases = [
        (str(tmp_path / "missing.png"), r"camera\.scene_mask: cannot read .*missing\.png"),
        (str(tmp_path / "notes.png"), r"camera\.scene_mask: .*notes\.png is not an image file OpenCV can read"),
        (str(tmp_path / "small.png"), r"camera\.scene_mask: .*small\.png is 620x187 pixels, the frames 620x188"),
        (str(tmp_path / "black.png"), r"camera\.scene_mask: .*black\.png is black everywhere"),
        (3, r"camera\.scene_mask must be an image file's path or null"),
        ("  ", r"camera\.scene_mask must be an image file's path or null"),
    ]
    for value, message in cases:
        with pytest.raises(ConfigError, match=message):
            OdometryPipeline(ds, {"device": "cpu", "camera": {"scene_mask": value}})
    cam = dict(width=w, height_px=h, fx=300.0, fy=300.0, cx=w / 2, cy=h / 2)
    with pytest.raises(ConfigError, match=r"camera\.scene_mask is 620x187 pixels, the frames 620x188"):
        CameraSpec(**cam, scene_mask=np.ones((h - 1, w), bool))
    with pytest.raises(ConfigError, match=r"camera\.scene_mask is 0 everywhere"):
        CameraSpec(**cam, scene_mask=np.zeros((h, w), bool))
    with pytest.raises(ConfigError, match=r"a 2-D integer or bool array .* got float64 array of shape \(188, 620\)"):
        CameraSpec(**cam, scene_mask=np.ones((h, w)))
    keep = np.ones((h, w), bool)
    keep[-5:] = False
    spec = CameraSpec(**cam, scene_mask=keep)
    assert spec.scene_mask.dtype == np.uint8 and not spec.scene_mask.flags.writeable
    assert set(np.unique(spec.scene_mask)) == {0, 255} and (spec.scene_mask[-5:] == 0).all()
    assert spec.scene_mask_record().startswith("array sha256:")
