"""Users' own logs and the mistakes they hold: each gives a typed error naming the file and the problem
(through the CLI one line on stderr, exit code 2 and no result folder), or is read as meant; never a
traceback, a silently shifted frame or a result folder of old and new files mixed.

Every log is generated here (Pillow PNGs of smooth noise); nothing needs the KITTI data.
"""

from __future__ import annotations

import json
import os
import struct
import warnings
import zlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from conftest import one_line_error
from egoga import evaluation as ev
from egoga import formats as fm
from egoga import metrics as mt
from egoga.cli import app
from egoga.datasets import FolderDataset, KittiDataset
from egoga.datasets.base import sequence_id
from egoga.errors import CalibrationError, ConfigError, DataError, FrameError, PosesError
from egoga.pipeline import OdometryPipeline

W, H = 160, 64
P0 = "P0: 150 0 80 0 0 150 20 0 0 0 1 0\n"
K = "K: 150 0 80 0 150 20 0 0 1\n"
runner = CliRunner()


def _texture(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    small = Image.fromarray(rng.integers(0, 256, (H // 4, W // 4), dtype=np.uint8))
    return np.asarray(small.resize((W, H), Image.BILINEAR))


def _poses_text(n: int, step: float = 1.0) -> str:
    """KITTI poses of a camera moving ``step`` m forward a frame."""
    return "".join(f"1 0 0 0 0 1 0 0 0 0 1 {step * i}\n" for i in range(n))


def _folder(tmp_path: Path, n: int = 4, names=None, calib: str = K, name: str = "log") -> Path:
    root = tmp_path / name
    root.mkdir()
    for i, stem in enumerate(names or [f"img_{i:03d}" for i in range(n)]):
        Image.fromarray(_texture(i)).save(root / f"{stem}.png")
    (root / "calib.txt").write_text(calib)
    return root


def _kitti(tmp_path: Path, n: int = 4, seq: str = "00", other: bool = True) -> Path:
    """ROOT/sequences/SEQ/{image_0, calib.txt, times.txt}, ROOT/poses/SEQ.txt and (``other``) 01.txt."""
    d = tmp_path / "sequences" / seq
    (d / "image_0").mkdir(parents=True)
    for i in range(n):
        Image.fromarray(_texture(i)).save(d / "image_0" / f"{i:06d}.png")
    (d / "calib.txt").write_text(P0)
    (d / "times.txt").write_text("".join(f"{0.1 * i:.6e}\n" for i in range(n)))
    (tmp_path / "poses").mkdir()
    (tmp_path / "poses" / f"{seq}.txt").write_text(_poses_text(n, 0.7))
    if other:
        (tmp_path / "poses" / "01.txt").write_text(_poses_text(40, 1.0))
    return d


# -- 1. --max-frames ---------------------------------------------------------------------------

@pytest.mark.parametrize("n", [0, -2])
def test_max_frames_below_one_is_refused(tmp_path, n):
    """-n 0 crashed (IndexError) and -n -2 dropped the last two frames as a slice does."""
    _kitti(tmp_path)
    out = tmp_path / "out"
    res = runner.invoke(app, ["run", "-d", "kitti", "-r", str(tmp_path), "-s", "00", "-n", str(n), "-o", str(out),
                              "--device", "cpu", "--no-plot"])
    assert res.exit_code == 2 and "Traceback" not in res.output
    assert not out.exists()
    with pytest.raises(ConfigError, match="max_frames must be a whole number of frames, at least 1"):
        KittiDataset(root=tmp_path, sequence="00", max_frames=n, pitch=0.01, height=1.65)
    with pytest.raises(ConfigError, match="max_frames must be a whole number of frames, at least 1"):
        FolderDataset(root=_folder(tmp_path), max_frames=n)


# -- 2. folder times.txt / poses.txt one line per image -------------------------------------------

def test_folder_times_in_nanoseconds_are_named(tmp_path):
    """times.txt of a ROS log in nanoseconds (1.7e18 + 1e8 per frame), read as seconds: the run went on with
    every speed 1e9 times too slow. Its median interval is named in a warning; seconds give none."""
    root = _folder(tmp_path, n=4)
    (root / "times.txt").write_text("".join(f"{1_700_000_000_000_000_000 + 100_000_000 * i}\n" for i in range(4)))
    with pytest.warns(UserWarning, match=r"folder log: frames 1e\+08 s apart, .* milliseconds or nanoseconds"):
        OdometryPipeline(FolderDataset(root=root), {"device": "cpu"}).run()
    (root / "times.txt").write_text("".join(f"{0.1 * i}\n" for i in range(4)))
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        OdometryPipeline(FolderDataset(root=root), {"device": "cpu"}).run()
    assert not [w for w in seen if "apart" in str(w.message)]


def test_folder_times_and_poses_longer_than_the_images(tmp_path):
    """A missing image shifted every later frame onto the previous frame's time and pose: a times.txt or
    poses.txt of another length than the image list is refused, with --max-frames too (which reads the first
    lines of files that match)."""
    root = _folder(tmp_path, n=3)
    (root / "times.txt").write_text("10.0\n10.05\n10.2\n10.3\n")
    with pytest.raises(PosesError, match="holds 4 timestamps but the folder has 3 images: it must hold one line "
                                         "per image") as ei:
        FolderDataset(root=root)
    assert ei.value.path == str(root / "times.txt")
    (root / "times.txt").write_text("10.0\n10.05\n10.2\n")
    (root / "poses.txt").write_text(_poses_text(4))
    with pytest.raises(PosesError, match="holds 4 poses but the folder has 3 images") as ei:
        FolderDataset(root=root)
    assert ei.value.path == str(root / "poses.txt")
    (root / "times.txt").write_text("10.0\n10.05\n10.2\n10.3\n")
    for what in ("times", "poses"):
        with pytest.raises(PosesError, match=f"holds 4 {'timestamps' if what == 'times' else what} but the "
                                             "folder has 3 images"):
            FolderDataset(root=root, max_frames=2)
        (root / "times.txt").write_text("10.0\n10.05\n10.2\n")
    (root / "poses.txt").write_text(_poses_text(3))
    ds = FolderDataset(root=root, max_frames=2)  # the first lines of files that match the folder
    assert len(ds) == 2
    np.testing.assert_allclose(ds.timestamps, [10.0, 10.05])
    np.testing.assert_allclose(ds.gt_T_world_cam[:, 2, 3], [0.0, 1.0])


# -- 3. eval pairs by time ---------------------------------------------------------------------

def _cam(z: np.ndarray, x: np.ndarray | None = None) -> np.ndarray:
    T = np.tile(np.eye(4)[:3], (len(z), 1, 1))
    T[:, 2, 3] = z
    if x is not None:
        T[:, 0, 3] = x
    return T


def _gap_run(tmp_path: Path, times_txt: bool):
    """A KITTI ground truth of 60 frames (with times.txt or without) and an `egoga run`-style estimate
    of it that skips frame 20: NN_poses_kitti.txt and its TUM twin."""
    n = 60
    t = 0.1 * np.arange(n) + 0.003 * np.sin(np.arange(n))  # KITTI's times wander around 10 Hz
    z = np.cumsum(np.r_[0, 1.0 + 0.2 * np.sin(np.arange(n - 1) / 3)])  # the speed changes
    gt = _cam(z, 0.01 * z**1.5)
    (tmp_path / "poses").mkdir(parents=True)
    fm.write_kitti_poses(tmp_path / "poses" / "00.txt", gt)
    if times_txt:
        (tmp_path / "sequences" / "00").mkdir(parents=True)
        (tmp_path / "sequences" / "00" / "times.txt").write_text("".join(f"{v:.6e}\n" for v in t))
        t = fm.read_times(tmp_path / "sequences" / "00" / "times.txt")
    keep = np.r_[0:20, 21:n]
    est = gt[keep].copy()
    est[:, 2, 3] *= 1.02
    run = tmp_path / "run"
    run.mkdir()
    fm.write_kitti_poses(run / "00_poses_kitti.txt", est)
    fm.write_tum(run / "00_poses_tum.txt", t[keep], est)
    return tmp_path / "poses" / "00.txt", run, gt, est, keep


def test_eval_pairs_a_gapped_run_by_time(tmp_path):
    """A run that skipped frame 20 was paired pose by pose with --truncate-gt: every later pose against
    the next frame's ground truth. With the ground truth's times.txt the KITTI file (through its TUM
    twin) and the TUM file are associated by time, and score what the run estimated."""
    gt_path, run, gt, est, keep = _gap_run(tmp_path, times_txt=True)
    direct = mt.kitti_segment_errors(gt[keep], est, (10, 20), step=1)
    for est_path in (run / "00_poses_kitti.txt", run / "00_poses_tum.txt"):
        for truncate in (False, True):
            (pair,) = ev.load_pairs([gt_path, est_path], truncate_gt=truncate)
            np.testing.assert_array_equal(pair.T_gt, gt[keep])
            np.testing.assert_array_equal(pair.T_est, est)
        rep = ev.evaluate_files([gt_path, est_path], lengths=(10, 20), step=1)
        assert rep.sequences[0].frames == 59
        assert rep.sequences[0].kitti["t_err_pct"] == pytest.approx(direct["t_err_pct"], rel=1e-12)
    # the run folder against the poses folder: the same
    (pair,) = ev.load_pairs([tmp_path / "poses", run])
    np.testing.assert_array_equal(pair.T_gt, gt[keep])


def test_eval_refuses_pose_by_pose_where_it_mispairs(tmp_path):
    """Without the ground truth's timestamps: a gapped estimate, KITTI or TUM, is refused (the old message
    pointed to --truncate-gt, which pairs them wrongly), and so is a TUM ground truth against a KITTI estimate
    without timestamps, whose gaps cannot be seen. A TUM estimate without a gap pairs pose by pose."""
    gt_path, run, gt, est, keep = _gap_run(tmp_path, times_txt=False)
    for truncate in (False, True):
        for name in ("00_poses_kitti.txt", "00_poses_tum.txt"):
            with pytest.raises(PosesError, match=r"skips frames \(its timestamps step from .* at pose 20\)") as ei:
                ev.load_pairs([gt_path, run / name], truncate_gt=truncate)
            assert "--truncate-gt" not in str(ei.value)
    res = runner.invoke(app, ["eval", str(gt_path), str(run / "00_poses_tum.txt"), "--truncate-gt"])
    one_line_error(res, "skips frames")
    alone = tmp_path / "alone"  # a KITTI estimate with no TUM file beside it: no timestamps anywhere
    alone.mkdir()
    fm.write_kitti_poses(alone / "est.txt", est[:20])
    fm.write_tum(tmp_path / "gt.tum", 0.1 * np.arange(len(gt)), gt)
    with pytest.raises(PosesError, match="paired with the TUM trajectory .*give both as TUM files") as ei:
        ev.load_pairs([tmp_path / "gt.tum", alone / "est.txt"], truncate_gt=True)
    assert ei.value.path == str(alone / "est.txt")
    # an estimate of the first frames, without a gap, still pairs pose by pose with --truncate-gt
    fm.write_tum(run / "00_poses_tum.txt", 0.1 * np.arange(20), est[:20])
    fm.write_kitti_poses(run / "00_poses_kitti.txt", est[:20])
    for name in ("00_poses_kitti.txt", "00_poses_tum.txt"):
        (pair,) = ev.load_pairs([gt_path, run / name], truncate_gt=True)
        np.testing.assert_array_equal(pair.T_gt, gt[:20])


# -- 4. TUM timestamps in order ----------------------------------------------------------------

def test_tum_timestamps_out_of_order_name_the_line(tmp_path):
    """Scored in file order, a TUM file whose lines are not in time order paired each pose with the wrong
    ground truth's; a repeated timestamp is as ambiguous."""
    p = tmp_path / "est.tum"
    p.write_text("# t x y z qx qy qz qw\n0.0 0 0 0 0 0 0 1\n0.2 0 0 2 0 0 0 1\n0.1 0 0 1 0 0 0 1\n")
    with pytest.raises(PosesError, match=r"line 4: timestamp 0.1 is not after the previous one \(0.2, line 3\)"):
        fm.read_tum(p)
    p.write_text("0.0 0 0 0 0 0 0 1\n0.0 0 0 1 0 0 0 1\n")
    with pytest.raises(PosesError, match="line 2: timestamp 0.0 is not after"):
        fm.read_tum(p)
    res = runner.invoke(app, ["eval", str(p), str(p)])
    one_line_error(res, str(p), "line 2")


# -- 5. results written whole ------------------------------------------------------------------

# An egoga result lists its entries in its summary.json: only such a folder's entries are replaced.
_SUMMARY = json.dumps({"egoga_version": "test", "files": ["a.txt", "b.txt", "c.txt", "summary.json"]})


def _old_results(out: Path) -> None:
    out.mkdir()
    for name in ("a.txt", "b.txt", "c.txt"):
        (out / name).write_text("old\n")
    (out / "summary.json").write_text(_SUMMARY)


def _new_results(tmp: Path) -> None:
    for name in ("a.txt", "b.txt", "c.txt"):
        fm.atomic_write_text(tmp / name, "new\n")
    fm.atomic_write_text(tmp / "summary.json", _SUMMARY)


def _listing(out: Path) -> dict:
    return {p.name: p.read_text() for p in out.iterdir() if p.name != "summary.json"}


def test_staged_folder_checks_every_destination_first(tmp_path):
    """A folder in the way of a file (or a file in the way of a folder) failed at its own rename, after
    the entries before it were replaced: old and new results mixed. It is refused before any rename."""
    out = tmp_path / "out"
    _old_results(out)
    (out / "b.txt").unlink()
    (out / "b.txt").mkdir()
    (out / "b.txt" / "mine").write_text("a user's file\n")
    with pytest.raises(DataError, match="a folder of this name is in the way of the file written") as ei:
        with fm.staged_folder(out) as tmp:
            _new_results(tmp)
    assert ei.value.path == str(out / "b.txt")
    assert (out / "a.txt").read_text() == "old\n" and (out / "b.txt" / "mine").is_file()
    assert sorted(p.name for p in out.iterdir()) == ["a.txt", "b.txt", "c.txt", "summary.json"]  # no temporary folder


@pytest.mark.parametrize("failure", [OSError(28, "No space left on device"), KeyboardInterrupt()])
def test_staged_folder_rolls_back_a_failed_or_interrupted_move(tmp_path, monkeypatch, failure):
    """A rename failing (or Ctrl-C) part-way puts the results already moved back out and the previous
    ones back in: the folder holds the old results, whole."""
    out = tmp_path / "out"
    _old_results(out)
    real = os.replace

    def replace(src, dst):
        s = Path(src)
        if s.name == "b.txt" and s.parent.name.startswith(".egoga-") and not s.parent.name.startswith(".egoga-old"):
            raise failure
        real(src, dst)

    monkeypatch.setattr(fm.os, "replace", replace)
    with pytest.raises(DataError if isinstance(failure, OSError) else KeyboardInterrupt):
        with fm.staged_folder(out) as tmp:
            _new_results(tmp)
    assert _listing(out) == {"a.txt": "old\n", "b.txt": "old\n", "c.txt": "old\n"}
    monkeypatch.undo()
    with fm.staged_folder(out) as tmp:
        _new_results(tmp)
    assert _listing(out) == {"a.txt": "new\n", "b.txt": "new\n", "c.txt": "new\n"}


def test_staged_folder_creates_the_folder_only_with_the_results(tmp_path):
    """A new results folder (and the folders above it) appears only with the results in it: a failed
    write leaves none, not even an empty one."""
    out = tmp_path / "new" / "deep" / "out"
    with pytest.raises(RuntimeError):
        with fm.staged_folder(out) as tmp:
            _new_results(tmp)
            raise RuntimeError("failed half-way")
    assert list(tmp_path.iterdir()) == []
    with fm.staged_folder(out) as tmp:
        _new_results(tmp)
    assert _listing(out) == {"a.txt": "new\n", "b.txt": "new\n", "c.txt": "new\n"}
    assert sorted(p.name for p in out.parent.iterdir()) == ["out"]
    umask = os.umask(0o022)
    os.umask(umask)
    assert out.stat().st_mode & 0o777 == 0o777 & ~umask  # not mkdtemp's 0o700


# -- 6. the sequence id ------------------------------------------------------------------------

def test_sequence_id_is_normalised_or_refused():
    assert sequence_id("06/") == "06" and sequence_id("06") == "06" and sequence_id("my_log") == "my_log"
    for bad in ("", "/", ".", "..", "06/image_0", "../06", " 06"):
        with pytest.raises(ConfigError, match="without a path separator"):
            sequence_id(bad)


def test_kitti_sequence_with_a_trailing_slash(tmp_path):
    """sequence="00/" read no ground truth (poses/00/.txt) and left nothing out of the LUT, the pitch and
    the height: its own poses counted as another sequence's. It reads as "00"."""
    _kitti(tmp_path)
    ds = KittiDataset(root=tmp_path, sequence="00/", height=1.65)
    ref = KittiDataset(root=tmp_path, sequence="00", height=1.65)
    assert ds.sequence == "00" and ds.gt_T_world_cam is not None
    np.testing.assert_array_equal(ds.gt_T_world_cam, ref.gt_T_world_cam)
    assert ds.camera.pitch == ref.camera.pitch
    assert ds.lut_source(np.eye(4)).sources == [str(tmp_path / "poses" / "01.txt")]
    with pytest.raises(ConfigError, match="without a path separator"):
        KittiDataset(root=tmp_path, sequence="../sequences/00")


def test_cli_sequence_with_a_trailing_slash_and_no_empty_out_folder(tmp_path):
    """-s 00/ failed after the whole run (a temporary path in the message) and left an empty --out."""
    _kitti(tmp_path, other=False)
    out = tmp_path / "results" / "run"
    res = runner.invoke(app, ["run", "-d", "kitti", "-r", str(tmp_path), "-s", "00/", "-n", "3", "-o", str(out),
                              "--device", "cpu", "--no-plot", "--no-progress"])
    assert res.exit_code == 0, res.output
    assert (out / "00_poses_kitti.txt").is_file()
    res = runner.invoke(app, ["run", "-d", "kitti", "-r", str(tmp_path), "-s", "00/x", "-o", str(tmp_path / "o2"),
                              "--device", "cpu", "--no-plot"])
    one_line_error(res, "without a path separator")
    assert not (tmp_path / "o2").exists()


# -- 7. / 13. calib.txt ------------------------------------------------------------------------

def test_calib_duplicate_key_names_both_lines(tmp_path):
    root = _folder(tmp_path, calib=P0 + "camera_height: 1.2\nP0: 100 0 50 0 0 100 50 0 0 0 1 0\n")
    with pytest.raises(CalibrationError, match=r"line 3: a second P0 entry \(the first is on line 1\)") as ei:
        FolderDataset(root=root)
    assert ei.value.path == str(root / "calib.txt")


def test_calib_with_a_byte_order_mark(tmp_path):
    """A BOM (Windows editors) glued itself to the first key: "no P0" for a file that has one."""
    root = _folder(tmp_path, calib="")
    (root / "calib.txt").write_bytes(b"\xef\xbb\xbf" + P0.encode())
    assert FolderDataset(root=root).camera.fx == 150


def test_calib_misspelt_key_is_refused_and_an_unread_one_named(tmp_path):
    """``camera_heigth: 1.2`` was passed over, and the run took 1.65 m: every forward motion 37 % long, with
    no word. A key near one the folder reads is refused, naming the one meant; another key it does not
    read is named in a warning; KITTI's own calib.txt keys (the other cameras, the laser) pass quietly."""
    root = _folder(tmp_path, calib=K + "camera_heigth: 1.2\n")
    with pytest.raises(CalibrationError, match=r"unknown key 'camera_heigth': did you mean 'camera_height'\?") as ei:
        FolderDataset(root=root)
    assert ei.value.path == str(root / "calib.txt")
    (root / "calib.txt").write_text(K + "baseline: 0.54\n")
    with pytest.warns(UserWarning, match=r"keys not read, ignored: baseline \(the keys read: P0, K, D, "):
        assert FolderDataset(root=root).camera.height == 1.65
    (root / "calib.txt").write_text(P0 + "camera_height: 1.65\npitch: 0\nP1: 150 0 80 -80 0 150 20 0 0 0 1 0\nTr: "
                                    + " ".join(["0"] * 12) + "\n")
    (root / "times.txt").write_text("".join(f"{0.1 * i}\n" for i in range(4)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert FolderDataset(root=root).camera.fx == 150


# -- 8. / 9. file names ------------------------------------------------------------------------

def test_folder_names_that_are_timestamps_sort_by_value(tmp_path):
    """Digit runs compared one by one put .2 before .067: the frames out of order, each paired with
    another's time."""
    stems = ["1317384505.0", "1317384505.067", "1317384505.133", "1317384505.2", "1317384506"]
    root = _folder(tmp_path, names=stems[::-1])  # written in another order than they sort
    ds = FolderDataset(root=root)
    assert [p.stem for p in ds.files] == stems
    np.testing.assert_array_equal(ds[1].image, _texture(3))  # 1317384505.067 was written fourth


def test_kitti_non_numeric_file_is_named(tmp_path):
    """One "000001 (1).png" turned frame-number indexing off: the frames after a gap shifted silently."""
    seq = _kitti(tmp_path)
    (seq / "image_0" / "000002.png").unlink()
    Image.fromarray(_texture(9)).save(seq / "image_0" / "000001 (1).png")
    with pytest.raises(FrameError, match="not a frame number") as ei:
        KittiDataset(root=tmp_path, sequence="00", pitch=0.01, height=1.65)
    assert ei.value.path == str(seq / "image_0" / "000001 (1).png")


def test_hidden_files_are_left_out_with_a_warning(tmp_path):
    """macOS's ._000000.png resource forks are not frames."""
    seq = _kitti(tmp_path)
    (seq / "image_0" / "._000000.png").write_bytes(b"\x00\x05\x16\x07 AppleDouble")
    with pytest.warns(UserWarning, match=r"1 hidden file\(s\) left out \(the first: ._000000.png\)"):
        ds = KittiDataset(root=tmp_path, sequence="00", pitch=0.01, height=1.65)
    assert [p.name for p in ds.files] == [f"{i:06d}.png" for i in range(4)]


# -- 10. / 11. frames --------------------------------------------------------------------------

def _gray16(seed: int, top: int) -> np.ndarray:
    return (_texture(seed).astype(np.uint32) * top // 255).astype(np.uint16)


def test_16_bit_depth_from_more_than_the_first_frame(tmp_path):
    """A dark first frame (maximum under 256) set 8 bits for a 12-bit log: every later frame clipped
    to white. The depth is the first, middle and last frames'; a frame brighter than that is an error."""
    root = _folder(tmp_path, n=0)
    tops = [200, 4095, 4095, 4095, 4095]
    for i, top in enumerate(tops):
        Image.fromarray(_gray16(i, top)).save(root / f"img_{i:03d}.png")
    ds = FolderDataset(root=root)
    assert ds.bits == 12
    np.testing.assert_array_equal(ds[3].image, (_gray16(3, 4095) >> 4).astype(np.uint8))
    Image.fromarray(_gray16(1, 65535)).save(root / "img_001.png")  # not sampled, brighter
    ds = FolderDataset(root=root)
    with pytest.raises(FrameError, match="frame uses 16 bits, more than the 12 .* set bit_depth:") as ei:
        ds[1]
    assert ei.value.path == str(root / "img_001.png")


def test_16_bit_clipping_warns_once_per_folder(tmp_path):
    """With bit_depth: set, brighter frames clip with one warning for the folder, not one a frame."""
    root = _folder(tmp_path, n=0, calib=K + "bit_depth: 10\n")
    for i in range(4):
        Image.fromarray(_gray16(i, 4095)).save(root / f"img_{i:03d}.png")
    res = runner.invoke(app, ["run", "-d", "folder", "-r", str(root), "-o", str(tmp_path / "out"),
                              "--device", "cpu", "--no-plot", "--no-progress"])
    assert res.exit_code == 0, res.output
    assert res.stderr.count("exceed 10 bits") == 1, res.stderr


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def test_png_header_of_a_huge_size_is_a_frame_error(tmp_path):
    """A corrupt header claiming 100000 x 100000 pixels raised Pillow's DecompressionBombError."""
    root = _folder(tmp_path, n=2)
    bomb = root / "img_000.png"
    bomb.write_bytes(b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", struct.pack(">IIBBBBB", 100000, 100000, 8, 0, 0, 0, 0))
                     + _png_chunk(b"IDAT", zlib.compress(b"\x00" * 16)) + _png_chunk(b"IEND", b""))
    with pytest.raises(FrameError, match="cannot read image: .*pixels") as ei:
        FolderDataset(root=root)
    assert ei.value.path == str(bomb)
    res = runner.invoke(app, ["run", "-d", "folder", "-r", str(root), "-o", str(tmp_path / "out"),
                              "--device", "cpu", "--no-plot"])
    one_line_error(res, str(bomb))
    assert not (tmp_path / "out").exists()


# -- 12. eval --delta --------------------------------------------------------------------------

@pytest.mark.parametrize("delta", ["nan", "inf"])
def test_eval_delta_not_finite(tmp_path, delta):
    p = tmp_path / "gt.txt"
    fm.write_kitti_poses(p, _cam(np.arange(30.0)))
    res = runner.invoke(app, ["eval", str(p), str(p), "--delta", delta])
    one_line_error(res, "RPE delta in frames must be a positive integer")
    with pytest.raises(ConfigError, match="positive integer"):
        mt.rpe_pairs(np.zeros((5, 3)), float(delta))


# -- 14. / 15. ---------------------------------------------------------------------------------

def test_folder_root_dot_is_named_after_the_folder(tmp_path, monkeypatch):
    """-r . wrote files named "_poses_kitti.txt" (Path(".").name is "")."""
    root = _folder(tmp_path)
    monkeypatch.chdir(root)
    assert FolderDataset(root=".").sequence == "log"
    assert FolderDataset(root=".", sequence="mine").sequence == "mine"


def test_pipeline_takes_a_partial_config(tmp_path):
    """OdometryPipeline(ds, {"device": "cpu"}) raised KeyError 'camera': a partial dict (or None) is
    resolved over the defaults, as Estimator does."""
    root = _folder(tmp_path, n=3)
    with pytest.warns(UserWarning, match="built-in road motions"):
        r = OdometryPipeline(FolderDataset(root=root), {"device": "cpu"}, out_dir=tmp_path / "out").run()
    assert r.frames == 3 and r.device == "cpu"
    assert json.loads((tmp_path / "out" / "config.json").read_text())["device"] == "cpu"
    assert OdometryPipeline(FolderDataset(root=root), None).config["camera"] is not None
    with pytest.raises(ConfigError, match="unknown key 'devise'"):
        OdometryPipeline(FolderDataset(root=root), {"devise": "cpu"})
    # a run's own config.json (with the resolved camera and the version it writes for reference) resolves to
    # itself: the same poses
    written = json.loads((tmp_path / "out" / "config.json").read_text())
    assert "resolved_camera" in written and "egoga_version" in written
    with pytest.warns(UserWarning, match="built-in road motions"):
        again = OdometryPipeline(FolderDataset(root=root), written).run()
    np.testing.assert_array_equal(again.poses, r.poses)


# -- configs as a library user hands them in ------------------------------------------------------

def test_a_config_of_numpy_scalars_runs_and_writes_its_config(tmp_path):
    """{"ga": {"population": np.int64(64)}} passed validation and the run failed after every frame: config.json
    could not be written (int64 is not JSON serializable). Numpy scalars are the numbers they hold."""
    root = _folder(tmp_path, n=3)
    numpy = {"device": "cpu", "ga": {"population": np.int64(32), "seed": np.uint64(2)},
             "camera": {"pitch": np.float32(0.02)}, "lut": {"seed": np.int64(1)},
             "rotation": {"span_pairs": np.int64(3), "standstill": np.bool_(True)}}
    python = {"device": "cpu", "ga": {"population": 32, "seed": 2}, "camera": {"pitch": 0.02}, "lut": {"seed": 1},
              "rotation": {"span_pairs": 3, "standstill": True}}
    with pytest.warns(UserWarning, match="built-in road motions"):
        r = OdometryPipeline(FolderDataset(root=root), numpy, out_dir=tmp_path / "out").run()
    written = json.loads((tmp_path / "out" / "config.json").read_text())
    assert written["ga"]["population"] == 32 and written["camera"]["pitch"] == 0.02
    assert written == r.config
    assert OdometryPipeline(FolderDataset(root=root), python).resolved_config() == r.config


def test_a_relative_lut_path_override_is_written_back_absolute(tmp_path, monkeypatch):
    """{"lut": {"path": "lut06.csv"}} was kept relative: config.json held "lut06.csv", which --config then
    resolved against the config file's folder (LUT file not found). Relative to the working directory, made
    absolute on loading, as a config file's is against its folder."""
    from egoga import config as config_mod
    from egoga import lut as lut_mod

    root = _folder(tmp_path, n=3)
    work = tmp_path / "work"
    work.mkdir()
    road = lut_mod.road_motions()
    lut_mod.build_lut(road.motions, road.dt, 64, weights=road.weight).save(work / "lut06.csv")
    monkeypatch.chdir(work)
    absolute = str((work / "lut06.csv").resolve())
    assert config_mod.load_config(None, {"lut": {"path": "lut06.csv"}})["lut"]["path"] == absolute
    r = OdometryPipeline(FolderDataset(root=root), {"device": "cpu", "lut": {"path": "lut06.csv"}},
                         out_dir=tmp_path / "out").run()
    assert json.loads((tmp_path / "out" / "config.json").read_text())["lut"]["path"] == absolute
    monkeypatch.chdir(tmp_path)  # elsewhere: the written config feeds back
    again = OdometryPipeline(FolderDataset(root=root), config_mod.load_config(tmp_path / "out" / "config.json")).run()
    np.testing.assert_array_equal(again.poses, r.poses)


def test_pipeline_takes_a_config_file(tmp_path):
    """OdometryPipeline(ds, "my.toml") raised AttributeError ('str' object has no attribute 'items'): a str or
    Path is a config file, loaded over the dataset's config_defaults as egoga run does; another type is a
    ConfigError."""
    from pathlib import Path as P

    from egoga import config as config_mod
    from egoga.datasets import IndoorDataset

    f = tmp_path / "my.toml"
    f.write_text('device = "cpu"\n[ga]\nseed = 5\n')
    root = _folder(tmp_path, n=3)
    for config in (str(f), P(f)):
        pipe = OdometryPipeline(FolderDataset(root=root), config)
        assert pipe.config == config_mod.load_config(f) and pipe.config["ga"]["seed"] == 5
    indoor = IndoorDataset(sequence="straight-noise-1", frames=4)
    pipe = OdometryPipeline(indoor, str(f))
    assert pipe.config == config_mod.load_config(f, base=indoor.config_defaults)
    assert pipe.config["ga"]["prior_seeds"] == indoor.config_defaults["ga"]["prior_seeds"]
    with pytest.raises(ConfigError, match="config file not found"):
        OdometryPipeline(FolderDataset(root=root), tmp_path / "missing.toml")
    for bad in (3, ["device", "cpu"], b"my.toml"):
        with pytest.raises(ConfigError, match=r"config must be a dict of sections, a config file \(str or Path\) "
                                              r"or None, got"):
            OdometryPipeline(FolderDataset(root=root), bad)
