"""The camera's effective height: the monocular scale, calibrated on runs that have ground truth.

One camera cannot observe scale. egoga takes it from the camera's height above the road: every
translation on the bird's-eye view is proportional to it. A height that is off by 1 % makes every
forward motion 1 % off, and so does anything else that biases the scale the same way on every
sequence (the road under the wheels against the road 5-25 m ahead, tyre load, the height's own
documentation). Calibrating the height on drives that have ground truth takes all of these out at
once; it is the monocular scale calibration a driving log with GNSS ground truth allows.

A *scale record* is one run's estimated path length, its ground-truth path length and the height
the run used. As each estimated translation scales with the height, the height that would have made
a set of runs' path lengths match their ground truth is

    h_eff = sum(gt_path) / sum(estimated_path / height)

(runs weigh by their length). For a KITTI sequence the height comes from the records of the *other*
sequences only, the same leave-one-out as the LUT and the pitch (:func:`kitti_height`); the records
shipped with the package (``egoga/data/kitti_scale.csv``) were measured on the first frames of
sequences 00, 01, 06 and 07 (docs/PERFORMANCE.md, "Effective camera height"). ``egoga calibrate
height RUN_DIR ...`` measures records from a user's own runs and writes such a table; several runs of
one sequence (GA seeds) merge into one record, their mean (:func:`merge_scale_records`).

The same runs calibrate the *axes* of the written poses. The image measures each pair's rotation in
its own camera axes; the mounting, and so the written poses, are in the axes of the ground truth it
was estimated from. On KITTI the two differ by a pitch of about -0.0075 rad: every turn of the
image's rotations about KITTI's vertical also rolls by 0.0075 times its yaw, and the images' own
direction of travel reads 0.0068 rad lower than the ground truth's (``KITTI_IMAGE_PITCH_OFFSET``).
An *axes record* is one run's sums over its measured pairs of ``dtheta²`` and of
``dtheta * (droll_gt - droll)``; the pitch ``a`` that makes ``droll + a * dtheta`` match the ground
truth is their ratio (:func:`axes_pitch`), and ``trajectory.lift_to_kitti(..., axes_pitch=a)`` writes
the poses in those axes. A KITTI run takes it from the other sequences' records
(:func:`kitti_axes_pitch`, ``egoga/data/kitti_axes.csv``); ``egoga calibrate axes RUN_DIR ...``
measures a user's own.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Union

from egoga.errors import ConfigError, DataError
from egoga.formats import atomic_write_text
from egoga.lut import _sequence_name

__all__ = [
    "AXES_COLUMNS",
    "KITTI_AXES",
    "KITTI_SCALE",
    "AxesRecord",
    "axes_pitch",
    "axes_record",
    "kitti_axes_pitch",
    "read_axes_table",
    "SCALE_COLUMNS",
    "ScaleRecord",
    "effective_height",
    "kitti_height",
    "merge_scale_records",
    "names_sequence",
    "read_scale_table",
    "scale_record",
    "write_axes_table",
    "write_scale_table",
]

PathLike = Union[str, "os.PathLike[str]"]

#: Scale records shipped with the package: egoga's default runs on the shared KITTI subsets.
KITTI_SCALE = Path(__file__).parent / "data" / "kitti_scale.csv"
#: Columns of a scale table (CSV; lines starting with ``#`` are comments).
SCALE_COLUMNS = ("sequence", "pairs", "estimated_path_m", "gt_path_m", "height_m")
#: Axes records shipped with the package: the same runs' measured rotations against the ground truth.
KITTI_AXES = Path(__file__).parent / "data" / "kitti_axes.csv"
#: Columns of an axes table: the sums over a run's measured pairs [rad²].
AXES_COLUMNS = ("sequence", "pairs", "yaw_sq", "yaw_roll")
#: Less turning than this (sum of dtheta² [rad²], about a right-angle turn over 25 pairs) pins the
#: axes' pitch to no better than its own size (a pair's roll error of 0.02 deg over sqrt(0.01) rad).
MIN_YAW_SQ = 0.01


def _check_sequence(what: str, sequence: str) -> None:
    if not sequence or "," in sequence:
        raise ConfigError(f"{what} needs a sequence name without commas, got {sequence!r}")


def _check_pairs(what: str, pairs) -> None:
    if isinstance(pairs, bool) or not isinstance(pairs, int) or pairs < 1:
        raise ConfigError(f"{what}: pairs must be a positive integer, got {pairs!r}")


def _is_number(v) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)


@dataclass(frozen=True)
class ScaleRecord:
    """One run's path lengths [m] and the camera height [m] it ran with."""

    sequence: str
    pairs: int
    estimated_path_m: float
    gt_path_m: float
    height_m: float

    def __post_init__(self) -> None:
        _check_sequence("a scale record", self.sequence)
        _check_pairs(f"scale record {self.sequence}", self.pairs)
        for name in ("estimated_path_m", "gt_path_m", "height_m"):
            v = getattr(self, name)
            if not _is_number(v) or v <= 0:
                raise ConfigError(f"scale record {self.sequence}: {name} must be a positive finite number, "
                                  f"got {v!r}")

    @property
    def ratio(self) -> float:
        """Estimated over ground-truth path length (1 is the right scale)."""
        return self.estimated_path_m / self.gt_path_m


def _other_records(records: Iterable, exclude: str | int | None) -> list:
    """The records of every sequence but ``exclude``, by sequence: a table's sums (a height, an axes
    pitch) then do not depend on its row order, not even in the last bit. Names compare as the
    leave-one-out LUT's do (``lut._sequence_name``): ``6`` and ``"6"`` leave out 06's record too."""
    ex = None if exclude is None else _sequence_name(exclude)
    return sorted((r for r in records if _sequence_name(r.sequence) != ex), key=lambda r: r.sequence)


def names_sequence(records: Iterable, sequence: str | int) -> bool:
    """True when one of ``records`` is of ``sequence`` (compared as :func:`_other_records` does): an
    ``--exclude`` that names none leaves nothing out, which is worth a warning."""
    return any(_sequence_name(r.sequence) == _sequence_name(sequence) for r in records)


def effective_height(records: Iterable[ScaleRecord], exclude: str | None = None) -> float | None:
    """``sum(gt_path) / sum(estimated_path / height)`` over ``records``, leaving out the records of
    sequence ``exclude``; None when no record is left."""
    kept = _other_records(records, exclude)
    if not kept:
        return None
    return sum(r.gt_path_m for r in kept) / sum(r.estimated_path_m / r.height_m for r in kept)


def merge_scale_records(records: Iterable[ScaleRecord]) -> list[ScaleRecord]:
    """One record per sequence: several runs of one sequence (GA seeds, say) become their mean.

    A GA run's path length moves with its seed by a few tenths of a percent, so a table measured on
    one run per sequence carries that noise into every height it gives. The merged record keeps the
    first run's height and the mean of the runs' ``estimated_path / height`` times it (each path is
    proportional to its run's height), so runs at different heights merge too. Runs of one sequence
    must cover the same frames: the same pairs and ground-truth path, else a ConfigError. Sequences
    keep the order of their first run.
    """
    groups: dict[str, list[ScaleRecord]] = {}
    for r in records:
        groups.setdefault(r.sequence, []).append(r)
    merged = []
    for seq, runs in groups.items():
        first = runs[0]
        for r in runs[1:]:
            if r.pairs != first.pairs or not math.isclose(r.gt_path_m, first.gt_path_m, rel_tol=1e-6):
                raise ConfigError(f"runs of sequence {seq} cover different frames ({first.pairs} pairs, "
                                  f"{first.gt_path_m:.4f} m against {r.pairs} pairs, {r.gt_path_m:.4f} m): "
                                  "merge runs of the same frames only")
        per_height = math.fsum(r.estimated_path_m / r.height_m for r in runs) / len(runs)
        merged.append(ScaleRecord(sequence=seq, pairs=first.pairs, estimated_path_m=per_height * first.height_m,
                                  gt_path_m=first.gt_path_m, height_m=first.height_m))
    return merged


def scale_record(run_dir: PathLike) -> ScaleRecord:
    """The scale record of one ``egoga run`` output folder (its ``summary.json``), which must have
    been run with ground truth."""
    path = Path(run_dir) / "summary.json"
    try:
        s = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DataError(path, "not found: give the output folder of an `egoga run`") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DataError(path, f"unreadable: {e}") from None
    scale = s.get("scale") if isinstance(s, dict) else None
    if not isinstance(scale, dict):
        raise DataError(path, "holds no scale block: the run had no ground truth (or an egoga older than "
                              "the calibration); run it on a dataset with poses")
    try:
        return ScaleRecord(sequence=str(s["sequence"]), pairs=int(s["pairs"]),
                           estimated_path_m=float(scale["estimated_path_m"]), gt_path_m=float(scale["gt_path_m"]),
                           height_m=float(s["attitude"]["height_m"]))
    except (KeyError, TypeError, ValueError) as e:
        raise DataError(path, f"malformed summary ({type(e).__name__}: {e})") from None
    except ConfigError as e:
        raise DataError(path, str(e)) from None


def _read_table(path: PathLike, what: str, columns: tuple, make) -> list:
    """Records of a CSV table (``#`` lines are comments) whose header is ``columns``: ``make(fields)``
    for each row, one per sequence; a malformed table is a DataError."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DataError(path, f"{what} not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise DataError(path, f"unreadable {what}: {e}") from None
    lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines or tuple(c.strip() for c in lines[0].split(",")) != columns:
        raise DataError(path, f"a {what} starts with the header {','.join(columns)}")
    records = []
    for i, ln in enumerate(lines[1:], start=2):
        f = [c.strip() for c in ln.split(",")]
        if len(f) != len(columns):
            raise DataError(path, f"row {i}: {len(f)} fields, expected {len(columns)}")
        try:
            records.append(make(f))
        except ValueError as e:  # ConfigError is a ValueError too
            raise DataError(path, f"row {i}: {e}") from None
    if len({r.sequence for r in records}) != len(records):
        raise DataError(path, "a sequence appears twice")
    return records


def _write_table(records: Sequence, path: PathLike, what: str, columns: tuple, row, comment: str) -> None:
    """Write ``records`` (``row(record)`` gives a line's fields) under ``comment`` lines, all or nothing."""
    records = list(records)
    if not records:
        raise ConfigError(f"a {what} needs at least one record")
    if len({r.sequence for r in records}) != len(records):
        raise ConfigError(f"a {what} holds one record per sequence")
    head = "".join(f"# {ln}\n" for ln in comment.splitlines())
    rows = "".join(",".join(row(r)) + "\n" for r in records)
    atomic_write_text(Path(path), head + ",".join(columns) + "\n" + rows)


def read_scale_table(path: PathLike = KITTI_SCALE) -> list[ScaleRecord]:
    """Records of a scale table written by :func:`write_scale_table`; a malformed one is a DataError."""
    return _read_table(path, "scale table", SCALE_COLUMNS, lambda f: ScaleRecord(
        sequence=f[0], pairs=int(f[1]), estimated_path_m=float(f[2]), gt_path_m=float(f[3]), height_m=float(f[4])))


def write_scale_table(records: Sequence[ScaleRecord], path: PathLike, comment: str = "") -> None:
    """Write ``records`` as a scale table (all or nothing); ``comment`` lines go first, after ``#``."""
    _write_table(records, path, "scale table", SCALE_COLUMNS, lambda r: (
        r.sequence, str(r.pairs), f"{r.estimated_path_m:.4f}", f"{r.gt_path_m:.4f}", f"{r.height_m:.4f}"), comment)


def kitti_height(sequence: str | None, table: PathLike = KITTI_SCALE) -> tuple[float, str]:
    """The camera height a KITTI run of ``sequence`` uses and where it came from.

    :func:`effective_height` of the table's records of the other sequences ("egoga's runs on other
    sequences (00, 07)"), else KITTI's documented 1.65 m ("KITTI documentation") when the table holds
    no other sequence.
    """
    from egoga.datasets.kitti import KITTI_CAMERA_HEIGHT

    records = read_scale_table(table)
    h = effective_height(records, exclude=sequence)
    if h is None:
        return KITTI_CAMERA_HEIGHT, "KITTI documentation"
    others = [r.sequence for r in _other_records(records, sequence)]
    return h, f"egoga's runs on other sequences ({', '.join(others)})"


# -- the axes of the written poses ---------------------------------------------------------------


@dataclass(frozen=True)
class AxesRecord:
    """One run's sums over its measured pairs: ``yaw_sq`` = sum dtheta², ``yaw_roll`` = sum dtheta *
    (droll_gt - droll), the changes in the mounting's vehicle axes [rad²]."""

    sequence: str
    pairs: int
    yaw_sq: float
    yaw_roll: float

    def __post_init__(self) -> None:
        _check_sequence("an axes record", self.sequence)
        _check_pairs(f"axes record {self.sequence}", self.pairs)
        if not _is_number(self.yaw_sq) or self.yaw_sq < 0 or not _is_number(self.yaw_roll):
            raise ConfigError(f"axes record {self.sequence}: yaw_sq must be a finite number >= 0 and yaw_roll "
                              f"finite, got {self.yaw_sq!r} and {self.yaw_roll!r}")


def axes_sums(dtheta, droll, droll_gt) -> tuple[float, float]:
    """(sum dtheta², sum dtheta * (droll_gt - droll)) over pairs [rad]; non-finite pairs are skipped."""
    import numpy as np

    th, r, g = (np.asarray(v, dtype=float).reshape(-1) for v in (dtheta, droll, droll_gt))
    ok = np.isfinite(th) & np.isfinite(r) & np.isfinite(g)
    return float(np.sum(th[ok] ** 2)), float(np.sum(th[ok] * (g[ok] - r[ok])))


def axes_pitch(records: Iterable[AxesRecord], exclude: str | None = None,
               min_yaw_sq: float = MIN_YAW_SQ) -> float | None:
    """``sum(yaw_roll) / sum(yaw_sq)`` over ``records`` but those of ``exclude`` [rad]: the least-squares
    pitch of the ground truth's axes against the image's. None when the records left hold less turning
    than ``min_yaw_sq``."""
    kept = _other_records(records, exclude)
    yy = sum(r.yaw_sq for r in kept)
    if not kept or yy < min_yaw_sq:
        return None
    return sum(r.yaw_roll for r in kept) / yy


def axes_record(run_dir: PathLike) -> AxesRecord:
    """The axes record of one ``egoga run`` output folder (``summary.json``'s ``axes`` block), which
    must have been run with 3-D ground truth (KITTI camera poses) and the image rotation."""
    path = Path(run_dir) / "summary.json"
    try:
        s = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DataError(path, "not found: give the output folder of an `egoga run`") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DataError(path, f"unreadable: {e}") from None
    axes = s.get("axes") if isinstance(s, dict) else None
    if not isinstance(axes, dict) or not isinstance(axes.get("calibration"), dict):
        raise DataError(path, "holds no axes calibration: the run had no 3-D ground truth, no measured "
                              "rotation (rotation.source), or came from an egoga older than the calibration")
    c = axes["calibration"]
    try:
        return AxesRecord(sequence=str(s["sequence"]), pairs=int(c["pairs"]), yaw_sq=float(c["yaw_sq"]),
                          yaw_roll=float(c["yaw_roll"]))
    except (KeyError, TypeError, ValueError) as e:
        raise DataError(path, f"malformed summary ({type(e).__name__}: {e})") from None


def read_axes_table(path: PathLike = KITTI_AXES) -> list[AxesRecord]:
    """Records of an axes table written by :func:`write_axes_table`; a malformed one is a DataError."""
    return _read_table(path, "axes table", AXES_COLUMNS, lambda f: AxesRecord(
        sequence=f[0], pairs=int(f[1]), yaw_sq=float(f[2]), yaw_roll=float(f[3])))


def write_axes_table(records: Sequence[AxesRecord], path: PathLike, comment: str = "") -> None:
    """Write ``records`` as an axes table (all or nothing); ``comment`` lines go first, after ``#``."""
    _write_table(records, path, "axes table", AXES_COLUMNS, lambda r: (
        r.sequence, str(r.pairs), f"{r.yaw_sq:.8g}", f"{r.yaw_roll:.8g}"), comment)


def kitti_axes_pitch(sequence: str | None, table: PathLike = KITTI_AXES) -> tuple[float, str]:
    """The axes pitch a KITTI run of ``sequence`` writes its poses with, and where it came from:
    :func:`axes_pitch` of the table's records of the other sequences ("egoga's runs on other sequences
    (...)"), else 0 ("none: no other sequence turns enough") when they hold too little turning."""
    records = read_axes_table(table)
    a = axes_pitch(records, exclude=sequence)
    if a is None:
        return 0.0, "none: no other sequence in the axes table turns enough"
    others = [r.sequence for r in _other_records(records, sequence)]
    return a, f"egoga's runs on other sequences ({', '.join(others)})"
