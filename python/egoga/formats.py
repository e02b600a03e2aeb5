"""Trajectory file formats (``shared/CONVENTIONS.md``, "Files written") and atomic file writes.

* KITTI: N lines of 12 numbers, the row-major 3x4 ``T_world_cam`` of each frame.
* TUM: ``timestamp tx ty tz qx qy qz qw`` per line, full precision.
* Native CSV: ``frame,timestamp,x,y,yaw`` with a header row, vehicle frame.
* KITTI ``times.txt``: one timestamp (s) per line.

Numbers are written with Python's ``repr`` (the shortest text that reads back to the same double), so
every writer round-trips exactly through its reader. Every writer goes through
:func:`atomic_write_text`: a reader never sees a half-written file, and a failed write leaves nothing
behind. Readers raise :class:`~egoga.errors.PosesError` naming the file and the line at fault.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Union

import numpy as np
from numpy.typing import ArrayLike

from egoga.errors import ConfigError, DataError, PosesError

__all__ = [
    "CSV_HEADER",
    "ROOT_READS",
    "STAGING_PREFIX",
    "atomic_write_text",
    "check_out_path",
    "check_results_folder",
    "previous_result",
    "quaternion_to_rotation",
    "read_csv",
    "read_kitti_poses",
    "read_times",
    "read_tum",
    "rotation_to_quaternion",
    "staged_folder",
    "to_jsonable",
    "write_csv",
    "write_kitti_poses",
    "write_tum",
]

PathLike = Union[str, "os.PathLike[str]"]

#: Header row of the native CSV trajectory.
CSV_HEADER = "frame,timestamp,x,y,yaw"


# --------------------------------------------------------------------------------------------------
# Atomic writes


def _umask() -> int:
    """The process umask, read without changing it where /proc allows."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    umask = os.umask(0o022)  # no other portable way to read it
    os.umask(umask)
    return umask


def _default_file_mode() -> int:
    """Mode a plain ``open(path, "w")`` would give: 0o666 minus the process umask."""
    return 0o666 & ~_umask()


def atomic_write_text(path: PathLike, text: str, encoding: str = "utf-8") -> None:
    """Write ``text`` to ``path`` atomically.

    The text goes to a temporary file in the same directory, which is flushed, fsynced and then renamed
    over ``path`` with :func:`os.replace`; the directory is fsynced afterwards (best effort). On any
    failure the temporary file is removed and ``path`` is left as it was. Newlines are written as
    given (no platform translation). OS errors are raised as :class:`~egoga.errors.DataError`.
    """
    target = Path(path)
    directory = target.parent
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=directory)
    except OSError as e:
        raise DataError(target, f"cannot write: {e.strerror or e}") from e
    try:
        with os.fdopen(fd, "w", encoding=encoding, newline="") as f:
            os.fchmod(f.fileno(), _default_file_mode())
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp_name, target)
    except BaseException as e:
        with contextlib.suppress(OSError):
            os.unlink(tmp_name)
        if isinstance(e, OSError):
            raise DataError(target, f"cannot write: {e.strerror or e}") from e
        raise
    with contextlib.suppress(OSError):  # make the rename itself durable
        dir_fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)


#: Prefix of the entries :func:`staged_folder` makes inside a results folder while it writes (and removes
#: again): no result's entries, so the checks of a folder's entries pass them over.
STAGING_PREFIX = ".egoga-"


#: The folders of a dataset root that a dataset reads (KITTI: the ground truth, the frames, the timestamps).
ROOT_READS = ("poses", "sequences", "times")


def check_out_path(out: PathLike | None, inputs=(), roots=(), what: str = "--out") -> None:
    """Refuse (ConfigError) an output ``out`` that would replace or mix with the data it comes from.

    ``out`` may not be, hold or lie inside one of ``inputs`` (what a command reads whole: run folders,
    pose files), and may not be or hold one of the dataset ``roots``, nor lie inside a root's folders of
    :data:`ROOT_READS`: a KITTI root's ``poses/``, whose files every later run reads as ground truth and
    LUT source, or an image folder, whose next run reads the trajectory plot as a frame. A folder of its
    own in a root (``ROOT/results/06``) is read by no dataset and is fine. None entries are skipped;
    paths are compared resolved, so a link (a tree of links to the shared data) is no way round it.
    """
    if out is None:
        return
    o = Path(out).resolve()
    checks = [(Path(p), Path(p), True) for p in inputs if p is not None]
    for root in (Path(r) for r in roots if r is not None):
        checks.append((root, root, False))
        checks += [(root, root / d, True) for d in ROOT_READS if (root / d).exists()]
    for given, p, whole in checks:
        r = p.resolve()
        relation = ("is" if o == r else "holds" if o in r.parents else
                    "lies inside" if whole and r in o.parents else None)
        if relation is not None:
            what_in = "the input" if p == given else f"the {p.name}/ folder of the dataset root"
            raise ConfigError(f"{what} {out} {relation} {what_in} {given}: results written there would "
                              "replace or mix with the data they come from; choose a folder outside it")


def write_summary(folder: PathLike, summary: dict, jsonable: bool = False) -> list[str]:
    """Write ``summary.json`` last into a staged result `folder` (staged_folder), listing in its ``files``
    every entry the folder holds and summary.json itself: a later result into the same folder replaces
    exactly these. With `jsonable`, numpy values and NaN go through to_jsonable. Returns the entries."""
    folder = Path(folder)
    files = sorted({p.name for p in folder.iterdir()} | {"summary.json"})
    summary["files"] = files
    text = json.dumps(to_jsonable(summary) if jsonable else summary, indent=2)
    atomic_write_text(folder / "summary.json", text + "\n")
    return files


def _listed_entries(summary: Path) -> set[str]:
    """The entries an egoga result lists in its ``summary.json`` (``files``); empty for anything else. A
    result written before summaries listed their files (an ``egoga run`` or ``experiment robustness``
    folder: ``egoga_version`` but no ``files``) owns the fixed names those wrote."""
    try:
        s = json.loads(summary.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return set()
    if not (isinstance(s, dict) and "egoga_version" in s):
        return set()
    files = s.get("files")
    if files is None:
        files = ["summary.json", "config.json"]
        if s.get("experiment") == "robustness":
            files += ["robustness.md", "robustness.csv"]
        elif isinstance(s.get("sequence"), str) and s["sequence"]:
            files += [f"{s['sequence']}_{name}" for name in
                      ("poses_kitti.txt", "poses_tum.txt", "poses.csv", "frames.csv", "trajectory.png")]
    if not isinstance(files, list):
        return set()
    return {f for f in files if isinstance(f, str) and f and "/" not in f and f not in (".", "..")}


def previous_result(out: PathLike) -> set[str]:
    """The entries of the existing folder ``out`` that new results landing there replace: none when it is
    empty, every entry when it holds a previous egoga result and nothing else (each listed by the
    ``files`` of its ``summary.json``; :data:`STAGING_PREFIX` entries passed over). A folder holding
    anything else is refused (DataError): egoga never deletes what it did not write."""
    out = Path(out)
    entries = {p.name for p in out.iterdir() if not p.name.startswith(STAGING_PREFIX)}
    foreign = sorted(entries - _listed_entries(out / "summary.json"))
    if foreign:
        shown = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
        raise DataError(out, f"holds files that are not a previous egoga result ({shown}): write into a new "
                             "or empty folder, or into one that holds only an egoga result (its summary.json "
                             "lists its files)")
    return entries


def check_results_folder(out: PathLike) -> None:
    """Raise DataError now, before a run, where :func:`staged_folder` would refuse ``out`` once the run
    is done: a file, a folder it may not replace the entries of (:func:`previous_result`), or a place
    that is not writable (``out``, or the nearest existing folder above a new one)."""
    out = Path(out)
    try:
        if out.exists() or out.is_symlink():
            if not out.is_dir():
                raise DataError(out, "cannot create the results folder: exists and is not a folder")
            previous_result(out)
            where = out
        else:
            where = next(p for p in out.parents if p.exists())
            if not where.is_dir():
                raise DataError(out, f"cannot create the results folder: {where} is not a folder")
        if not os.access(where, os.W_OK | os.X_OK):
            raise DataError(out, f"cannot create the results folder: {where} is not writable")
    except OSError as e:
        raise DataError(out, f"cannot create the results folder: {e.strerror or e}") from None


@contextlib.contextmanager
def staged_folder(out: PathLike) -> Iterator[Path]:
    """A results folder written all together or not at all, that never holds old and new results mixed.

    Yields a temporary folder. When the block ends without an error, its entries land in ``out``:

    * a new ``out`` is the temporary folder itself (made beside it), renamed into place, so that it
      appears whole, and is never created by a failed run;
    * an existing ``out`` (the temporary folder made inside it: ``out`` may be a mount point) must be
      empty or hold a previous egoga result and nothing else (:func:`previous_result`: the entries
      its ``summary.json`` lists), else it is refused before anything moves, so that no file egoga
      did not write is ever replaced or deleted. Every entry of the previous result is set aside,
      those the new results do not write again too, and the new entries move in by same-filesystem
      renames; a folder entry of the previous result (``poses/``) goes whole, as egoga wrote it, and an
      entry of the other kind than the new one (a folder where a file lands) is refused. A failure or
      an interrupt part-way puts everything back (:func:`_move_all`).

    On an error in the block nothing is moved. The temporary folder is removed in every case, and so
    are the folders above ``out`` made for it when ``out`` was not created. OS errors are raised as
    :class:`~egoga.errors.DataError` naming ``out``.
    """
    out = Path(out)
    made = [p for p in out.parents if not p.exists()]  # innermost first, to be removed again on failure
    try:
        if out.exists() and not out.is_dir():
            raise FileExistsError("exists and is not a folder")
        inside = out.is_dir()
        if inside:
            previous_result(out)  # refused now, before the block computes anything to write
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX if inside else f".{out.name}{STAGING_PREFIX}",
                                    dir=out if inside else out.parent))
    except OSError as e:
        _remove_empty(made)
        raise DataError(out, f"cannot create the results folder: {e.strerror or e}") from None
    try:
        yield tmp
        if out.is_dir():
            _move_all(tmp, out, previous_result(out))  # as the folder is now, after the block
        else:
            os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp's 0o700: the mode a plain mkdir gives instead
            os.replace(tmp, out)
    except OSError as e:
        raise DataError(out, f"cannot write the results: {e.strerror or e}") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        if not out.exists():
            _remove_empty(made)


def _remove_empty(folders: list[Path]) -> None:
    """Remove ``folders`` (innermost first) as far as they are empty."""
    for d in folders:
        with contextlib.suppress(OSError):
            d.rmdir()


def _move_all(src: Path, out: Path, previous: set[str]) -> None:
    """Move every entry of ``src`` into the folder ``out`` in place of the entries ``previous`` (a
    previous result's, :func:`previous_result`): all of them, or none. Each destination is checked
    before the first rename; every previous entry is set aside in a folder inside ``out`` before the
    new ones move in, and on a failure or an interrupt (any exception) the entries moved so far go back
    to ``src`` and the set-aside ones back in place."""
    entries = sorted(src.iterdir())
    for entry in entries:
        dst = out / entry.name
        if (dst.exists() or dst.is_symlink()) and dst.is_dir() != entry.is_dir():
            raise DataError(dst, f"cannot write the results: a {'folder' if dst.is_dir() else 'file'} of this "
                                 f"name is in the way of the {'folder' if entry.is_dir() else 'file'} written")
    stale = sorted(previous - {e.name for e in entries})  # the previous result's, not written again
    old = Path(tempfile.mkdtemp(prefix=f"{STAGING_PREFIX}old-", dir=out))
    moved: list[tuple[Path | None, Path, bool]] = []  # (entry or None, destination, a previous entry set aside)
    try:
        for name in stale:
            os.replace(out / name, old / name)
            moved.append((None, out / name, True))
        for entry in entries:
            dst = out / entry.name
            kept = dst.exists() or dst.is_symlink()
            if kept:
                os.replace(dst, old / entry.name)
            moved.append((entry, dst, kept))
            os.replace(entry, dst)
    except BaseException:
        for entry, dst, kept in reversed(moved):
            with contextlib.suppress(OSError):
                if entry is not None and not os.path.lexists(entry):  # it was moved in: back out
                    os.replace(dst, entry)
                if kept:
                    os.replace(old / dst.name, dst)
        raise
    finally:
        shutil.rmtree(old, ignore_errors=True)


def to_jsonable(x):
    """``x`` with numpy scalars and arrays turned into Python numbers and lists, tuples into lists,
    dict keys into strings, and non-finite floats into None (JSON has no NaN)."""
    if isinstance(x, dict):
        return {str(k): to_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return to_jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    return x


# --------------------------------------------------------------------------------------------------
# Rotations


def rotation_to_quaternion(R: ArrayLike) -> np.ndarray:
    """Unit quaternions ``(qx, qy, qz, qw)`` of rotation matrices (3x3 or (..., 3, 3)), with qw >= 0.

    Shepperd's method: the quaternion component of largest magnitude is found from the diagonal and
    the others divided by it, so the result is accurate for every rotation (including 180 degrees).
    """
    m = np.asarray(R, dtype=float)
    if m.shape[-2:] != (3, 3):
        raise ConfigError(f"expected rotation matrices of shape (..., 3, 3), got {m.shape}")
    m = m.reshape(-1, 3, 3)
    r00, r11, r22 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    # candidates 4*q_i^2 for w, x, y, z
    cand = np.stack([1 + r00 + r11 + r22, 1 + r00 - r11 - r22, 1 - r00 + r11 - r22, 1 - r00 - r11 + r22], 1)
    which = np.argmax(cand, axis=1)
    q = np.empty((len(m), 4))  # (w, x, y, z)
    s = 2.0 * np.sqrt(np.maximum(cand[np.arange(len(m)), which], 0.0))  # 4 * |q_i|
    d21, d02, d10 = m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]
    s01, s02, s12 = m[:, 0, 1] + m[:, 1, 0], m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1]
    # for a rotation s = 4 |q_i| >= 2 (the four candidates sum to 4); other lanes are discarded
    with np.errstate(divide="ignore", invalid="ignore"):
        rows = (
            (0.25 * s, d21 / s, d02 / s, d10 / s),
            (d21 / s, 0.25 * s, s01 / s, s02 / s),
            (d02 / s, s01 / s, 0.25 * s, s12 / s),
            (d10 / s, s02 / s, s12 / s, 0.25 * s),
        )
    for i, comps in enumerate(rows):
        sel = which == i
        q[sel] = np.stack(comps, axis=1)[sel]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1.0
    out = q[:, [1, 2, 3, 0]]
    return out.reshape(np.shape(R)[:-2] + (4,))


def quaternion_to_rotation(q: ArrayLike) -> np.ndarray:
    """Rotation matrices of quaternions ``(qx, qy, qz, qw)`` ((4,) or (..., 4)); normalised first."""
    a = np.asarray(q, dtype=float)
    if a.shape[-1] != 4:
        raise ConfigError(f"expected quaternions of shape (..., 4), got {a.shape}")
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    if np.any(~np.isfinite(n)) or np.any(n < 1e-12):
        raise ConfigError("quaternion of zero or non-finite norm")
    x, y, z, w = np.moveaxis(a / n, -1, 0)
    R = np.empty(a.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - z * w)
    R[..., 0, 2] = 2 * (x * z + y * w)
    R[..., 1, 0] = 2 * (x * y + z * w)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - x * w)
    R[..., 2, 0] = 2 * (x * z - y * w)
    R[..., 2, 1] = 2 * (y * z + x * w)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


# --------------------------------------------------------------------------------------------------
# Reading helpers


def _read_lines(path: PathLike, what: str) -> list[str]:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError as e:
        raise PosesError(p, f"{what} not found") from e
    except IsADirectoryError as e:
        raise PosesError(p, f"is a directory, expected a {what}") from e
    except UnicodeDecodeError as e:
        raise PosesError(p, f"not a text file ({e.reason} at byte {e.start})") from e
    except OSError as e:
        raise PosesError(p, f"cannot read: {e.strerror or e}") from e
    lines = text.splitlines()
    while lines and not lines[-1].strip():  # trailing blank lines only; a blank line inside is an error
        lines.pop()
    if not lines:
        raise PosesError(p, f"is empty (no {what} lines)")
    return lines


def _parse_numbers(
    path: PathLike, lineno: int, line: str, expected: int, sep: str | None = None
) -> list[float]:
    tokens = line.split(sep) if sep else line.split()
    tokens = [t.strip() for t in tokens]
    if len(tokens) != expected:
        got = 0 if not line.strip() else len(tokens)
        raise PosesError(path, f"line {lineno}: expected {expected} number{'s' * (expected != 1)}, got {got}")
    values = []
    for tok in tokens:
        try:
            v = float(tok)
        except ValueError:
            raise PosesError(path, f"line {lineno}: {tok!r} is not a number") from None
        if not np.isfinite(v):
            raise PosesError(path, f"line {lineno}: non-finite number {tok!r}")
        values.append(v)
    return values


def _fmt(x: float) -> str:
    return repr(float(x))


def _as_pose_stack(path: PathLike, T: ArrayLike, name: str) -> np.ndarray:
    m = np.asarray(T, dtype=float)
    if m.ndim != 3 or m.shape[1:] not in ((3, 4), (4, 4)):
        raise ConfigError(f"{name}: expected poses of shape (N, 3, 4) or (N, 4, 4), got {m.shape}")
    if len(m) == 0:
        raise PosesError(path, "refusing to write an empty trajectory")
    bad = np.flatnonzero(~np.all(np.isfinite(m), axis=(1, 2)))
    if bad.size:
        raise PosesError(path, f"refusing to write: pose {bad[0]} has non-finite entries")
    return m[:, :3, :]


# --------------------------------------------------------------------------------------------------
# KITTI


def read_kitti_poses(path: PathLike) -> np.ndarray:
    """Read a KITTI pose file: (N, 3, 4) float64, row k the 3x4 ``T_world_cam`` of frame k.

    Raises :class:`~egoga.errors.PosesError` for a missing or empty file, a line that does not hold
    exactly 12 finite numbers, or one whose 3x3 part is not a rotation (orthonormal to
    ``ROTATION_TOL``, determinant +1; the message names the line). Trailing blank lines are allowed.
    """
    lines = _read_lines(path, "pose file")
    rows = [_parse_numbers(path, i, line, 12) for i, line in enumerate(lines, start=1)]
    T = np.asarray(rows, dtype=float).reshape(-1, 3, 4)
    _check_rotations(path, T[:, :, :3])
    return T


#: Largest |R^T R - I| entry a pose file's rotation may show. KITTI's own poses are orthonormal to 3e-7
#: (00-10); a file printed with 6 significant digits is to ~1e-6. 1e-3 refuses only what is not a
#: rotation at all (a scaled, sheared or mistyped matrix), which no trajectory metric can use.
ROTATION_TOL = 1e-3


def _check_rotations(path: PathLike, R: np.ndarray) -> None:
    err = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    bad = np.flatnonzero((err > ROTATION_TOL) | (det <= 0))
    if bad.size:
        k = int(bad[0])
        raise PosesError(path, f"line {k + 1}: the 3x3 part is not a rotation "
                               f"(max |R^T R - I| = {err[k]:.3g}, det = {det[k]:.3g})")


def write_kitti_poses(path: PathLike, T_world_cam: ArrayLike) -> None:
    """Write poses (N, 3, 4) or (N, 4, 4) as a KITTI pose file (12 numbers a line), atomically."""
    m = _as_pose_stack(path, T_world_cam, "T_world_cam")
    text = "".join(" ".join(_fmt(v) for v in row) + "\n" for row in m.reshape(-1, 12))
    atomic_write_text(path, text)


def read_times(path: PathLike) -> np.ndarray:
    """Read a KITTI ``times.txt``: (N,) float64 timestamps in seconds, one per line.

    Raises :class:`~egoga.errors.PosesError` for a missing or empty file, a line that is not exactly one
    finite number, or a timestamp that is not after the previous one.
    """
    lines = _read_lines(path, "timestamp file")
    t = np.array([_parse_numbers(path, i, line, 1)[0] for i, line in enumerate(lines, start=1)])
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = bad[0] + 1
        raise PosesError(
            path,
            f"line {i + 1}: timestamp {float(t[i])!r} is not after the previous one ({float(t[i - 1])!r})",
        )
    return t


# --------------------------------------------------------------------------------------------------
# TUM


def write_tum(path: PathLike, timestamps: ArrayLike, T_world_cam: ArrayLike) -> None:
    """Write a TUM trajectory ``timestamp tx ty tz qx qy qz qw`` (full precision), atomically.

    ``T_world_cam`` is (N, 3, 4) or (N, 4, 4); ``timestamps`` is (N,) seconds.
    """
    m = _as_pose_stack(path, T_world_cam, "T_world_cam")
    t = np.asarray(timestamps, dtype=float).reshape(-1)
    if t.shape != (len(m),):
        raise ConfigError(f"timestamps: expected {len(m)} values (one per pose), got {np.shape(timestamps)}")
    if not np.all(np.isfinite(t)):
        raise PosesError(path, "refusing to write non-finite timestamps")
    q = rotation_to_quaternion(m[:, :, :3])
    rows = np.concatenate([t[:, None], m[:, :, 3], q], axis=1)
    text = "".join(" ".join(_fmt(v) for v in row) + "\n" for row in rows)
    atomic_write_text(path, text)


def read_tum(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM trajectory: ``(timestamps (N,), T_world_cam (N, 3, 4))``.

    Lines starting with ``#`` are comments. Quaternions are normalised; a zero quaternion, a line of
    other than 8 numbers, a non-finite number or a timestamp that is not after the previous one raise
    :class:`~egoga.errors.PosesError`.
    """
    lines = _read_lines(path, "TUM trajectory")
    rows = []
    prev = None  # (line number, timestamp) of the previous pose
    for i, line in enumerate(lines, start=1):
        if line.lstrip().startswith("#"):
            continue
        v = _parse_numbers(path, i, line, 8)
        if np.linalg.norm(v[4:]) < 1e-12:
            raise PosesError(path, f"line {i}: zero quaternion")
        if prev is not None and not v[0] > prev[1]:  # a scorer pairing poses in file order would mispair them
            raise PosesError(path, f"line {i}: timestamp {v[0]!r} is not after the previous one ({prev[1]!r}, "
                                   f"line {prev[0]})")
        prev = (i, v[0])
        rows.append(v)
    if not rows:
        raise PosesError(path, "holds no poses (only comments)")
    a = np.asarray(rows)
    T = np.empty((len(a), 3, 4))
    T[:, :, :3] = quaternion_to_rotation(a[:, 4:])
    T[:, :, 3] = a[:, 1:4]
    return a[:, 0].copy(), T


# --------------------------------------------------------------------------------------------------
# Native CSV


def write_csv(path: PathLike, frames: ArrayLike, timestamps: ArrayLike, poses: ArrayLike) -> None:
    """Write the native CSV ``frame,timestamp,x,y,yaw`` (header row, vehicle frame), atomically.

    ``frames`` (N,) integers, ``timestamps`` (N,) seconds, ``poses`` (N, 3) ``(x, y, yaw)`` in metres
    and radians.
    """
    f = np.asarray(frames)
    p = np.asarray(poses, dtype=float)
    t = np.asarray(timestamps, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ConfigError(f"poses: expected shape (N, 3), got {p.shape}")
    if f.shape != (len(p),) or t.shape != (len(p),):
        raise ConfigError(
            f"frames {f.shape} and timestamps {t.shape} must each hold one value per pose ({len(p)})"
        )
    if f.size and not (np.issubdtype(f.dtype, np.integer) or np.all(np.mod(f, 1) == 0)):
        raise ConfigError("frames must be integers")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(t))):
        raise PosesError(path, "refusing to write non-finite poses or timestamps")
    lines = [CSV_HEADER]
    lines += [f"{int(fi)},{_fmt(ti)},{_fmt(x)},{_fmt(y)},{_fmt(yaw)}" for fi, ti, (x, y, yaw) in zip(f, t, p)]
    atomic_write_text(path, "\n".join(lines) + "\n")


def read_csv(path: PathLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read the native CSV: ``(frames (N,) int64, timestamps (N,), poses (N, 3))``."""
    lines = _read_lines(path, "CSV trajectory")
    header = lines[0].strip().replace(" ", "")
    if header != CSV_HEADER:
        raise PosesError(path, f"line 1: expected header {CSV_HEADER!r}, got {lines[0].strip()!r}")
    rows = [_parse_numbers(path, i, line, 5, sep=",") for i, line in enumerate(lines[1:], start=2)]
    if not rows:
        raise PosesError(path, "holds a header but no poses")
    a = np.asarray(rows)
    if np.any(np.mod(a[:, 0], 1) != 0):
        i = int(np.flatnonzero(np.mod(a[:, 0], 1) != 0)[0]) + 2
        raise PosesError(path, f"line {i}: frame number {a[i - 2, 0]!r} is not an integer")
    return a[:, 0].astype(np.int64), a[:, 1].copy(), a[:, 2:].copy()
