"""Tests of egoga.formats: KITTI / TUM / CSV / times files, quaternions and atomic writes."""

from __future__ import annotations

import json
import os
import stat

import numpy as np
import pytest

from egoga import formats as fm
from egoga.errors import DataError, PosesError


def _random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return fm.quaternion_to_rotation(q)


def _random_poses(rng: np.random.Generator, n: int) -> np.ndarray:
    T = np.empty((n, 3, 4))
    T[:, :, :3] = _random_rotations(rng, n)
    T[:, :, 3] = rng.normal(0.0, 100.0, (n, 3))
    return T


def _listing(d) -> list[str]:
    return sorted(os.listdir(d))


# --------------------------------------------------------------------------------------------------
# quaternions


def _special_rotations() -> np.ndarray:
    out = [np.eye(3)]
    for axis in np.eye(3).tolist() + [[1, 1, 0], [1, -1, 1], [0, 1, 1]]:
        a = np.asarray(axis, float) / np.linalg.norm(axis)
        for angle in (np.pi, np.pi - 1e-9, np.pi / 2, 1e-9, -2.0):
            K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
            out.append(np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K)  # Rodrigues
    return np.array(out)


def test_quaternion_round_trip_random_and_special_rotations():
    rng = np.random.default_rng(10)
    R = np.concatenate([_random_rotations(rng, 2000), _special_rotations()])
    q = fm.rotation_to_quaternion(R)
    assert q.shape == (len(R), 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-14)
    assert np.all(q[:, 3] >= 0)
    np.testing.assert_allclose(fm.quaternion_to_rotation(q), R, atol=2e-15 * 10)


def test_quaternion_matches_known_values_and_sign_is_canonical():
    c = np.sqrt(0.5)
    Rz90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(fm.rotation_to_quaternion(Rz90), [0.0, 0.0, c, c], atol=1e-15)
    np.testing.assert_allclose(fm.rotation_to_quaternion(np.diag([1.0, -1.0, -1.0])), [1, 0, 0, 0], atol=0)
    rng = np.random.default_rng(11)
    q = rng.normal(size=(500, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q_back = fm.rotation_to_quaternion(fm.quaternion_to_rotation(q))
    np.testing.assert_allclose(q_back, q * np.sign(q[:, 3:4]), atol=1e-14)  # same up to sign


# --------------------------------------------------------------------------------------------------
# KITTI


def test_kitti_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(12)
    T = _random_poses(rng, 50)
    path = tmp_path / "poses.txt"
    fm.write_kitti_poses(path, T)
    back = fm.read_kitti_poses(path)
    np.testing.assert_array_equal(back, T)
    lines = path.read_text().splitlines()
    assert len(lines) == 50 and all(len(line.split()) == 12 for line in lines)
    # 4x4 input writes the same file
    T4 = np.zeros((50, 4, 4))
    T4[:, :3] = T
    T4[:, 3, 3] = 1.0
    fm.write_kitti_poses(tmp_path / "p4.txt", T4)
    assert (tmp_path / "p4.txt").read_text() == path.read_text()
    assert _listing(tmp_path) == ["p4.txt", "poses.txt"]  # no temporary files left


def _kitti_lines(n: int) -> list[str]:
    return [" ".join(["1", "0", "0", str(i), "0", "1", "0", "0", "0", "0", "1", "0"]) for i in range(n)]


@pytest.mark.parametrize(
    "edit,message",
    [
        (
            lambda lines: lines.__setitem__(16, " ".join(lines[16].split()[:11])),
            "line 17: expected 12 numbers, got 11",
        ),
        (lambda lines: lines.__setitem__(3, lines[3] + " 7"), "line 4: expected 12 numbers, got 13"),
        (
            lambda lines: lines.__setitem__(5, lines[5].replace("1", "nan", 1)),
            "line 6: non-finite number 'nan'",
        ),
        (
            lambda lines: lines.__setitem__(2, lines[2].replace("1", "inf", 1)),
            "line 3: non-finite number 'inf'",
        ),
        (lambda lines: lines.__setitem__(8, lines[8].replace("0", "x0", 1)), "line 9: 'x0' is not a number"),
        (lambda lines: lines.__setitem__(10, ""), "line 11: expected 12 numbers, got 0"),
        (lambda lines: lines.__setitem__(7, lines[7].replace("1", "2", 1)), "line 8: the 3x3 part is not a rotation"),
        (lambda lines: lines.__setitem__(12, "-" + lines[12]), "line 13: the 3x3 part is not a rotation"),  # det -1
    ],
)
def test_read_kitti_poses_reports_the_bad_line(tmp_path, edit, message):
    lines = _kitti_lines(20)
    edit(lines)
    path = tmp_path / "bad.txt"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(PosesError) as info:
        fm.read_kitti_poses(path)
    assert message in str(info.value)
    assert info.value.path == str(path)


def test_read_kitti_poses_empty_missing_and_trailing_blank_lines(tmp_path):
    empty = tmp_path / "empty.txt"
    empty.write_text("\n\n")
    with pytest.raises(PosesError, match="empty"):
        fm.read_kitti_poses(empty)
    with pytest.raises(PosesError, match="not found") as info:
        fm.read_kitti_poses(tmp_path / "missing.txt")
    assert info.value.path.endswith("missing.txt")
    with pytest.raises(PosesError, match="directory"):
        fm.read_kitti_poses(tmp_path)
    ok = tmp_path / "ok.txt"
    ok.write_text("\n".join(_kitti_lines(3)) + "\n\n  \n")
    T = fm.read_kitti_poses(ok)
    assert T.shape == (3, 3, 4)
    np.testing.assert_array_equal(T[:, 0, 3], [0.0, 1.0, 2.0])


def test_writers_refuse_non_finite_poses_and_leave_nothing(tmp_path):
    T = _random_poses(np.random.default_rng(13), 5)
    T[3, 1, 2] = np.nan
    with pytest.raises(PosesError, match="pose 3"):
        fm.write_kitti_poses(tmp_path / "x.txt", T)
    with pytest.raises(PosesError):
        fm.write_tum(tmp_path / "x.tum", np.arange(5.0), T)
    with pytest.raises(PosesError):
        fm.write_csv(tmp_path / "x.csv", np.arange(2), [0.0, np.inf], np.zeros((2, 3)))
    assert _listing(tmp_path) == []


# --------------------------------------------------------------------------------------------------
# atomic writes


def test_atomic_write_replaces_and_keeps_a_normal_mode(tmp_path):
    path = tmp_path / "out.json"
    fm.atomic_write_text(path, "first\n")
    fm.atomic_write_text(path, "second\r\nline\n")
    assert path.read_bytes() == b"second\r\nline\n"  # no newline translation
    plain = tmp_path / "plain.txt"
    with open(plain, "w") as f:
        f.write("x")
    assert stat.S_IMODE(path.stat().st_mode) == stat.S_IMODE(plain.stat().st_mode)
    assert _listing(tmp_path) == ["out.json", "plain.txt"]


def test_atomic_write_failure_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    path = tmp_path / "poses.txt"
    fm.atomic_write_text(path, "old\n")

    def broken_replace(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(fm.os, "replace", broken_replace)
    with pytest.raises(DataError, match="No space left"):
        fm.write_kitti_poses(path, _random_poses(np.random.default_rng(14), 3))
    monkeypatch.undo()
    assert path.read_text() == "old\n"
    assert _listing(tmp_path) == ["poses.txt"]


def test_atomic_write_interrupted_mid_write_cleans_up(tmp_path, monkeypatch):
    def broken_fsync(fd):
        raise KeyboardInterrupt

    monkeypatch.setattr(fm.os, "fsync", broken_fsync)
    with pytest.raises(KeyboardInterrupt):
        fm.atomic_write_text(tmp_path / "a.txt", "data")
    monkeypatch.undo()
    assert _listing(tmp_path) == []


def test_atomic_write_into_a_missing_folder_raises_data_error(tmp_path):
    with pytest.raises(DataError, match="cannot write") as info:
        fm.atomic_write_text(tmp_path / "nope" / "a.txt", "x")
    assert info.value.path.endswith("a.txt")


# --------------------------------------------------------------------------------------------------
# TUM


def test_tum_round_trip_full_precision(tmp_path):
    rng = np.random.default_rng(15)
    T = _random_poses(rng, 40)
    t = 1.3e9 + np.cumsum(rng.uniform(0.09, 0.11, 40))  # epoch-like stamps need all 17 digits
    path = tmp_path / "traj.tum"
    fm.write_tum(path, t, T)
    t_back, T_back = fm.read_tum(path)
    np.testing.assert_array_equal(t_back, t)
    np.testing.assert_array_equal(T_back[:, :, 3], T[:, :, 3])
    np.testing.assert_allclose(T_back[:, :, :3], T[:, :, :3], atol=1e-14)
    assert all(len(line.split()) == 8 for line in path.read_text().splitlines())


def test_tum_column_order(tmp_path):
    T = np.zeros((1, 4, 4))
    T[0, :3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]  # 90 deg about z
    T[0, :3, 3] = [1.0, 2.0, 3.0]
    T[0, 3, 3] = 1.0
    path = tmp_path / "one.tum"
    fm.write_tum(path, [0.5], T)
    values = [float(v) for v in path.read_text().split()]
    c = np.sqrt(0.5)
    np.testing.assert_allclose(values, [0.5, 1.0, 2.0, 3.0, 0.0, 0.0, c, c], atol=1e-15)


def test_read_tum_skips_comments_and_rejects_bad_lines(tmp_path):
    path = tmp_path / "t.tum"
    path.write_text("# timestamp tx ty tz qx qy qz qw\n0 1 2 3 0 0 0 2\n")
    t, T = fm.read_tum(path)
    np.testing.assert_array_equal(t, [0.0])
    np.testing.assert_allclose(T[0, :, :3], np.eye(3))  # normalised quaternion
    path.write_text("0 1 2 3 0 0 0\n")
    with pytest.raises(PosesError, match="line 1: expected 8 numbers, got 7"):
        fm.read_tum(path)
    path.write_text("0 1 2 3 0 0 0 0\n")
    with pytest.raises(PosesError, match="zero quaternion"):
        fm.read_tum(path)


# --------------------------------------------------------------------------------------------------
# CSV and times


def test_csv_round_trip_and_header(tmp_path):
    rng = np.random.default_rng(16)
    poses = np.stack([rng.normal(0, 50, 30), rng.normal(0, 50, 30), rng.uniform(-np.pi, np.pi, 30)], axis=1)
    frames = np.arange(30) + 5
    t = np.cumsum(rng.uniform(0.09, 0.11, 30))
    path = tmp_path / "poses.csv"
    fm.write_csv(path, frames, t, poses)
    assert path.read_text().splitlines()[0] == "frame,timestamp,x,y,yaw"
    f_back, t_back, p_back = fm.read_csv(path)
    np.testing.assert_array_equal(f_back, frames)
    assert f_back.dtype == np.int64
    np.testing.assert_array_equal(t_back, t)
    np.testing.assert_array_equal(p_back, poses)


def test_read_csv_rejects_bad_header_and_rows(tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("frame,t,x,y,yaw\n0,0,0,0,0\n")
    with pytest.raises(PosesError, match="line 1: expected header"):
        fm.read_csv(path)
    path.write_text("frame,timestamp,x,y,yaw\n0,0,0,0,0\n1,0.1,0,0\n")
    with pytest.raises(PosesError, match="line 3: expected 5 numbers, got 4"):
        fm.read_csv(path)
    path.write_text("frame,timestamp,x,y,yaw\n0.5,0,0,0,0\n")
    with pytest.raises(PosesError, match="line 2: frame number"):
        fm.read_csv(path)


def test_read_times(tmp_path):
    path = tmp_path / "times.txt"
    path.write_text("0.000000e+00\n1.037359e-01\n2.073820e-01\n")
    np.testing.assert_allclose(fm.read_times(path), [0.0, 0.1037359, 0.207382])
    path.write_text("0\n0.1\n0.1 0.2\n")
    with pytest.raises(PosesError, match="line 3: expected 1 number, got 2"):
        fm.read_times(path)
    path.write_text("0\n0.2\n0.1\n")
    with pytest.raises(PosesError, match="line 3: timestamp 0.1 is not after"):
        fm.read_times(path)
    path.write_text("0\nnan\n")
    with pytest.raises(PosesError, match="line 2: non-finite"):
        fm.read_times(path)
    path.write_text("")
    with pytest.raises(PosesError, match="empty"):
        fm.read_times(path)


@pytest.mark.kitti
def test_read_real_kitti_files(kitti_root):
    T = fm.read_kitti_poses(kitti_root / "poses" / "00.txt")
    t = fm.read_times(kitti_root / "times" / "00.txt")
    assert T.shape == (4541, 3, 4) and t.shape == (4541,)
    np.testing.assert_allclose(T[0], np.eye(4)[:3], atol=1e-6)
    np.testing.assert_allclose(np.diff(t).mean(), 0.1, atol=0.005)  # KITTI's 10 Hz


def test_staged_folder_moves_everything_or_nothing(tmp_path):
    out = tmp_path / "out"
    summary = json.dumps({"egoga_version": "test", "files": ["a.txt", "runs", "summary.json"]})
    with fm.staged_folder(out) as tmp:
        fm.atomic_write_text(tmp / "a.txt", "a\n")
        (tmp / "runs").mkdir()
        fm.atomic_write_text(tmp / "runs" / "x.txt", "new\n")
        fm.atomic_write_text(tmp / "summary.json", summary)
    assert sorted(p.name for p in out.iterdir()) == ["a.txt", "runs", "summary.json"]
    assert (out / "runs" / "x.txt").read_text() == "new\n"
    # A failure inside the block moves nothing and leaves no temporary folder.
    with pytest.raises(RuntimeError):
        with fm.staged_folder(out) as tmp:
            fm.atomic_write_text(tmp / "b.txt", "b\n")
            raise RuntimeError("failed half-way")
    assert sorted(p.name for p in out.iterdir()) == ["a.txt", "runs", "summary.json"]
    # A folder of the previous result (it lists it) is replaced whole.
    (out / "runs" / "old.txt").write_text("stale\n")
    with fm.staged_folder(out) as tmp:
        (tmp / "runs").mkdir()
        fm.atomic_write_text(tmp / "runs" / "y.txt", "y\n")
        fm.atomic_write_text(tmp / "summary.json", summary)
    assert sorted(p.name for p in (out / "runs").iterdir()) == ["y.txt"]
    assert sorted(p.name for p in out.iterdir()) == ["runs", "summary.json"]  # a.txt: the previous result's


def test_staged_folder_os_error_is_a_data_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder\n")
    with pytest.raises(DataError, match="cannot create the results folder"):
        with fm.staged_folder(blocker / "out"):
            pass


def test_to_jsonable():
    x = {1: (np.float32(0.5), np.int64(3), np.array([1.0, np.nan]), np.bool_(True)), "inf": float("inf")}
    assert fm.to_jsonable(x) == {"1": [0.5, 3, [1.0, None], True], "inf": None}
    assert json.loads(json.dumps(fm.to_jsonable(x))) == fm.to_jsonable(x)
