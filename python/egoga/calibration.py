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
height RUN_DIR ...`` measures records from a user's own runs and writes such a table.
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

__all__ = [
    "KITTI_SCALE",
    "SCALE_COLUMNS",
    "ScaleRecord",
    "effective_height",
    "kitti_height",
    "read_scale_table",
    "scale_record",
    "write_scale_table",
]

PathLike = Union[str, "os.PathLike[str]"]

#: Scale records shipped with the package: egoga's default runs on the shared KITTI subsets.
KITTI_SCALE = Path(__file__).parent / "data" / "kitti_scale.csv"
#: Columns of a scale table (CSV; lines starting with ``#`` are comments).
SCALE_COLUMNS = ("sequence", "pairs", "estimated_path_m", "gt_path_m", "height_m")


@dataclass(frozen=True)
class ScaleRecord:
    """One run's path lengths [m] and the camera height [m] it ran with."""

    sequence: str
    pairs: int
    estimated_path_m: float
    gt_path_m: float
    height_m: float

    def __post_init__(self) -> None:
        if not self.sequence or "," in self.sequence:
            raise ConfigError(f"a scale record needs a sequence name without commas, got {self.sequence!r}")
        if isinstance(self.pairs, bool) or not isinstance(self.pairs, int) or self.pairs < 1:
            raise ConfigError(f"scale record {self.sequence}: pairs must be a positive integer, got {self.pairs!r}")
        for name in ("estimated_path_m", "gt_path_m", "height_m"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ConfigError(f"scale record {self.sequence}: {name} must be a positive finite number, "
                                  f"got {v!r}")

    @property
    def ratio(self) -> float:
        """Estimated over ground-truth path length (1 is the right scale)."""
        return self.estimated_path_m / self.gt_path_m


def effective_height(records: Iterable[ScaleRecord], exclude: str | None = None) -> float | None:
    """``sum(gt_path) / sum(estimated_path / height)`` over ``records``, leaving out the records of
    sequence ``exclude``; None when no record is left."""
    kept = [r for r in records if exclude is None or r.sequence != str(exclude)]
    if not kept:
        return None
    return sum(r.gt_path_m for r in kept) / sum(r.estimated_path_m / r.height_m for r in kept)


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


def read_scale_table(path: PathLike = KITTI_SCALE) -> list[ScaleRecord]:
    """Records of a scale table written by :func:`write_scale_table`; a malformed one is a DataError."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DataError(path, "scale table not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise DataError(path, f"unreadable scale table: {e}") from None
    lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines or tuple(c.strip() for c in lines[0].split(",")) != SCALE_COLUMNS:
        raise DataError(path, f"a scale table starts with the header {','.join(SCALE_COLUMNS)}")
    records = []
    for i, ln in enumerate(lines[1:], start=2):
        f = [c.strip() for c in ln.split(",")]
        if len(f) != len(SCALE_COLUMNS):
            raise DataError(path, f"row {i}: {len(f)} fields, expected {len(SCALE_COLUMNS)}")
        try:
            records.append(ScaleRecord(sequence=f[0], pairs=int(f[1]), estimated_path_m=float(f[2]),
                                       gt_path_m=float(f[3]), height_m=float(f[4])))
        except ValueError as e:  # ConfigError is a ValueError too
            raise DataError(path, f"row {i}: {e}") from None
    if len({r.sequence for r in records}) != len(records):
        raise DataError(path, "a sequence appears twice")
    return records


def write_scale_table(records: Sequence[ScaleRecord], path: PathLike, comment: str = "") -> None:
    """Write ``records`` as a scale table (all or nothing); ``comment`` lines go first, after ``#``."""
    records = list(records)
    if not records:
        raise ConfigError("a scale table needs at least one record")
    if len({r.sequence for r in records}) != len(records):
        raise ConfigError("a scale table holds one record per sequence")
    head = "".join(f"# {ln}\n" for ln in comment.splitlines())
    rows = "".join(f"{r.sequence},{r.pairs},{r.estimated_path_m:.4f},{r.gt_path_m:.4f},{r.height_m:.4f}\n"
                   for r in records)
    atomic_write_text(Path(path), head + ",".join(SCALE_COLUMNS) + "\n" + rows)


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
    others = sorted(r.sequence for r in records if r.sequence != str(sequence))
    return h, f"egoga's runs on other sequences ({', '.join(others)})"
