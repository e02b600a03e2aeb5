"""The motion lookup table (LUT) that seeds the genetic search (paper section 3.3, Algorithm 1).

Ground-truth vehicle motions ``(dx, dy, dtheta)`` per frame are described by their direction
``theta = atan2(dy, dx)`` (eq. 3) and speed ``v = sqrt(dx^2 + dy^2) / dt`` (eq. 4-5), clustered into K
groups with k-means, and one real motion per cluster is kept as its representative (eq. 6: the LUT
holds the representatives' motions).

Feature choice (documented here because k-means depends on it):

* Both features are standardised (zero mean, unit variance over the input) so that neither unit
  (radians vs m/s) dominates the distances.
* Direction is used as the angle itself in (-pi, pi]. Driving data moves forward almost always, so its
  directions lie in a narrow band around 0 where the angle is continuous; the seam at +-pi is crossed
  only when reversing, which is rare, and a (cos, sin) embedding would spend most of its resolution
  where there is no data.
* The direction of a (nearly) stationary motion is the direction of ground-truth noise: on KITTI the
  ~150 motions below 0.1 m/s point anywhere in [-180, 180] degrees. Left in, these outliers pull about a
  quarter of the clusters onto zero-speed motions (15 of 64 on KITTI). Motions slower than
  ``stationary_speed`` (default 0.5 m/s) therefore get direction feature 0 for clustering, which
  gathers them into about one cluster. The LUT still reports each representative's true eq. 3
  direction.
* The representative of a cluster is the member closest to the cluster centre in the standardised
  feature space, so it is a real ground-truth motion and it lies in its own cluster.

Entries are ordered by cluster size (largest first), ties by speed.
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Union

import numpy as np
from numpy.typing import ArrayLike

from egoga.errors import ConfigError, DataError, PosesError
from egoga.formats import atomic_write_text, read_kitti_poses, read_times
from egoga.trajectory import kitti_to_vehicle_motions

__all__ = [
    "KITTI_DT",
    "LUT_COLUMNS",
    "LUT_MAGIC",
    "POSE_FILE",
    "Lut",
    "MotionClusters",
    "build_lut",
    "build_lut_from_kitti",
    "cluster_motions",
    "leave_one_out_sources",
    "load_lut",
    "motion_features",
    "motions_from_kitti",
    "ROAD_MOTIONS",
    "RoadMotions",
    "road_motions",
    "write_road_motions",
]

#: The built-in road motions (package data): per KITTI odometry sequence 00-10, the mean vehicle
#: motions of 64 k-means clusters of its ground truth and their sizes (:func:`write_road_motions`).
#: A road camera's LUT is built from them when its dataset brings no ground truth of other sequences
#: (:func:`road_motions`).
ROAD_MOTIONS = Path(__file__).parent / "data" / "road_motions.npz"

PathLike = Union[str, "os.PathLike[str]"]

#: Frame interval (s) assumed when no timestamps are given: KITTI records at 10 Hz.
KITTI_DT = 0.1
#: First line of a LUT file.
LUT_MAGIC = "# egoga lut v1"
#: Column header of a LUT file.
LUT_COLUMNS = ("dx", "dy", "dtheta", "direction", "speed", "dt", "count")
#: Number of k-means restarts (fixed so that a seed fully determines the LUT).
KMEANS_N_INIT = 4


@dataclass(eq=False)
class Lut:
    """A motion lookup table of K representative motions.

    Attributes:
        motions: (K, 3) float32 ``(dx, dy, dtheta)`` per frame, metres and radians, vehicle frame.
        direction: (K,) eq. 3 direction ``atan2(dy, dx)`` of each representative (rad).
        speed: (K,) eq. 5 speed of each representative (m/s).
        count: (K,) number of ground-truth motions in each cluster; built with weights, the motions it
            stands for (its members' summed weights, rounded, and at least 1: its representative). Metadata
            (the file's count column): the search is seeded from the motions alone, and the entries are
            ordered by the clusters' unrounded sizes.
        dt: (K,) frame interval (s) of each representative.
        source: the pose files the LUT was built from.
    """

    motions: np.ndarray
    direction: np.ndarray
    speed: np.ndarray
    count: np.ndarray
    dt: np.ndarray
    source: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.motions = np.ascontiguousarray(self.motions, dtype=np.float32).reshape(-1, 3)
        k = len(self.motions)
        self.direction = np.asarray(self.direction, dtype=float).reshape(k)
        self.speed = np.asarray(self.speed, dtype=float).reshape(k)
        self.count = np.asarray(self.count, dtype=np.int64).reshape(k)
        self.dt = np.asarray(self.dt, dtype=float).reshape(k)
        self.source = [str(s) for s in self.source]

    @property
    def sources(self) -> list[str]:
        """Alias of :attr:`source`."""
        return self.source

    @property
    def k(self) -> int:
        """Number of entries."""
        return len(self.motions)

    @property
    def alpha(self) -> int | None:
        """``alpha`` with ``k == 2**alpha`` when k is a power of two (as the paper recommends), else None."""
        k = self.k
        return k.bit_length() - 1 if k >= 1 and k & (k - 1) == 0 else None

    def __len__(self) -> int:
        return self.k

    def save(self, path: PathLike) -> None:
        """Write the LUT as CSV text (``# egoga lut v1`` header comments, then the columns), atomically."""
        lines = [LUT_MAGIC, f"# k: {self.k}"]
        lines += [f"# source: {json.dumps(s)}" for s in self.source]
        lines.append(",".join(LUT_COLUMNS))
        for i in range(self.k):
            dx, dy, dth = (str(np.float32(v)) for v in self.motions[i])
            rest = (repr(float(self.direction[i])), repr(float(self.speed[i])), repr(float(self.dt[i])))
            lines.append(",".join((dx, dy, dth, *rest, str(int(self.count[i])))))
        atomic_write_text(path, "\n".join(lines) + "\n")


def load_lut(path: PathLike) -> Lut:
    """Read a LUT written by :meth:`Lut.save`; raises :class:`~egoga.errors.DataError` if malformed."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError as e:
        raise DataError(p, "LUT file not found") from e
    except (OSError, UnicodeDecodeError) as e:
        raise DataError(p, f"cannot read LUT file: {e}") from e
    lines = text.splitlines()
    if not lines or lines[0].strip() != LUT_MAGIC:
        raise DataError(p, f"line 1: not an egoga LUT file (expected {LUT_MAGIC!r})")
    sources: list[str] = []
    k = None  # the entries the header announces: a file cut short is refused, not read as a smaller LUT
    i = 1
    while i < len(lines) and lines[i].lstrip().startswith("#"):
        m = re.match(r"#\s*source:\s*(.*)$", lines[i].strip())
        mk = re.match(r"#\s*k:\s*(.*)$", lines[i].strip())
        if mk:
            if not mk.group(1).strip().isdigit():
                raise DataError(p, f"line {i + 1}: malformed entry count {mk.group(1).strip()!r}")
            k = int(mk.group(1))
        elif m:
            try:
                s = json.loads(m.group(1))
            except json.JSONDecodeError:
                s = None
            if not isinstance(s, str):
                raise DataError(p, f"line {i + 1}: malformed source entry")
            sources.append(s)
        i += 1
    if i >= len(lines) or tuple(c.strip() for c in lines[i].split(",")) != LUT_COLUMNS:
        raise DataError(p, f"line {i + 1}: expected the column header {','.join(LUT_COLUMNS)!r}")
    rows = []
    for n, line in enumerate(lines[i + 1 :], start=i + 2):
        if not line.strip():
            continue
        tokens = line.split(",")
        if len(tokens) != len(LUT_COLUMNS):
            raise DataError(p, f"line {n}: expected {len(LUT_COLUMNS)} values, got {len(tokens)}")
        try:
            values = [float(t) for t in tokens]
        except ValueError:
            raise DataError(p, f"line {n}: not a number in {line.strip()!r}") from None
        if not all(math.isfinite(v) for v in values):
            raise DataError(p, f"line {n}: non-finite value")
        if values[5] <= 0 or not (1 <= values[6] < 2**63) or not values[6].is_integer():  # count: an int64
            raise DataError(p, f"line {n}: dt must be > 0 and count a positive integer below 2^63")
        rows.append(values)
    if not rows:
        raise DataError(p, "LUT file holds no entries")
    if k is not None and len(rows) != k:
        raise DataError(p, f"holds {len(rows)} entries but its header says k: {k} (a file cut short or edited)")
    a = np.asarray(rows)
    return Lut(motions=a[:, :3], direction=a[:, 3], speed=a[:, 4], dt=a[:, 5], count=a[:, 6], source=sources)


# --------------------------------------------------------------------------------------------------
# Building


def motion_features(motions: ArrayLike, dt: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Direction (eq. 3, ``atan2(dy, dx)``, rad) and speed (eq. 4-5, m/s) of motions (M, 3) over dt (M,)."""
    m, d = _check_motions(motions, dt)
    return np.arctan2(m[:, 1], m[:, 0]), np.hypot(m[:, 0], m[:, 1]) / d


def _check_motions(motions: ArrayLike, dt: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    m = np.asarray(motions, dtype=float)
    if m.ndim != 2 or m.shape[1] != 3:
        raise ConfigError(f"motions: expected shape (M, 3) (dx, dy, dtheta), got {m.shape}")
    d = np.broadcast_to(np.asarray(dt, dtype=float), (len(m),)) if np.ndim(dt) == 0 else np.asarray(dt, float)
    if d.shape != (len(m),):
        raise ConfigError(f"dt: expected {len(m)} intervals (one per motion), got shape {d.shape}")
    if not (np.all(np.isfinite(m)) and np.all(np.isfinite(d))):
        raise ConfigError("motions and dt must be finite")
    if np.any(d <= 0):
        raise ConfigError("dt must be positive")
    return m, d


def _check_weights(weights: ArrayLike, n: int) -> np.ndarray:
    try:
        w = np.asarray(weights, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"weights: expected {n} numbers (one per motion), got {weights!r}") from None
    if w.shape != (n,):
        raise ConfigError(f"weights: expected {n} numbers (one per motion), got shape {w.shape}")
    bad = np.flatnonzero(~(np.isfinite(w) & (w > 0)))
    if bad.size:
        i = int(bad[0])
        more = f" (and {bad.size - 1} more)" if bad.size > 1 else ""
        raise ConfigError(f"weights[{i}] is {float(w[i])!r}: each weight must be positive and finite "
                          f"(a motion counts as that many){more}")
    return w


@dataclass(eq=False)
class MotionClusters:
    """The k-means clustering behind a LUT (kept for inspection and tests; not saved).

    Attributes:
        features: (M, 2) standardised clustering features (direction feature, speed) of every motion.
        labels: (M,) cluster of every motion, 0..K-1 in LUT order.
        centres: (K, 2) cluster centres in the standardised feature space.
        representatives: (K,) index into the input motions of each cluster's representative.
        feature_mean, feature_scale: (2,) the standardisation, ``features = (raw - mean) / scale``.
    """

    features: np.ndarray
    labels: np.ndarray
    centres: np.ndarray
    representatives: np.ndarray
    feature_mean: np.ndarray
    feature_scale: np.ndarray


def cluster_motions(
    motions: ArrayLike, dt: ArrayLike, k: int, seed: int = 0, stationary_speed: float = 0.5,
    weights: ArrayLike | None = None,
) -> MotionClusters:
    """Algorithm 1: cluster (direction, speed) of the motions into k groups and pick representatives.

    See the module docstring for the feature choice. ``weights`` (M,), positive: each motion counts
    as that many (k-means sample weights; the built-in road motions are cluster means weighted by
    their members). Raises :class:`~egoga.errors.ConfigError` when ``k < 1`` or ``k`` exceeds the
    number of distinct motions (distinct clustering features).
    """
    from sklearn.cluster import KMeans  # heavy import, only needed here
    from threadpoolctl import threadpool_limits  # a dependency of scikit-learn

    m, d = _check_motions(motions, dt)
    if isinstance(k, bool) or int(k) != k or k < 1:
        raise ConfigError(f"LUT size k must be an integer >= 1, got {k!r}")
    k = int(k)
    if not (math.isfinite(stationary_speed) and stationary_speed >= 0):
        raise ConfigError(f"stationary_speed must be >= 0 (m/s), got {stationary_speed}")
    w = None
    if weights is not None:
        w = _check_weights(weights, len(m))
    direction, speed = motion_features(m, d)
    # stationary motions: their direction is noise, cluster them as straight ahead
    raw = np.stack([np.where(speed < stationary_speed, 0.0, direction), speed], axis=1)
    # standardised as the copies a weight stands for would be (np.average: the plain mean without weights)
    mean = np.average(raw, axis=0, weights=w)
    scale = np.sqrt(np.average((raw - mean) ** 2, axis=0, weights=w))
    scale[scale <= 0] = 1.0
    feats = (raw - mean) / scale
    n_distinct = len(np.unique(feats, axis=0))
    if k > n_distinct:
        raise ConfigError(
            f"LUT size k={k} exceeds the {n_distinct} distinct motions (direction, speed) available"
        )
    # One thread: the LUT then does not depend on the core count (threaded reductions may sum in another
    # order), and for these small 2-D problems it is faster than OpenMP (8x on KITTI on 2 busy cores).
    with threadpool_limits(limits=1):
        km = KMeans(n_clusters=k, n_init=KMEANS_N_INIT, random_state=seed).fit(feats, sample_weight=w)
    labels = km.labels_.astype(np.int64)
    centres = km.cluster_centers_.astype(float)
    counts = np.bincount(labels, minlength=k) if w is None else np.bincount(labels, weights=w, minlength=k)
    if np.any(counts == 0):  # sklearn relocates empty clusters; guard anyway
        raise ConfigError(f"k-means left {int(np.sum(counts == 0))} of {k} clusters empty; use a smaller k")
    # representative: member nearest its centre (eq. 6 keeps that real motion)
    dist = np.sum((feats - centres[labels]) ** 2, axis=1)
    reps = np.empty(k, dtype=np.int64)
    for c in range(k):
        members = np.flatnonzero(labels == c)
        reps[c] = members[np.argmin(dist[members])]
    # LUT order: largest cluster first, then slower first
    order = np.lexsort((speed[reps], -counts))
    relabel = np.empty(k, dtype=np.int64)
    relabel[order] = np.arange(k)
    return MotionClusters(
        features=feats,
        labels=relabel[labels],
        centres=centres[order],
        representatives=reps[order],
        feature_mean=mean,
        feature_scale=scale,
    )


def build_lut(
    motions: ArrayLike,
    dt: ArrayLike,
    k: int,
    seed: int = 0,
    sources: Sequence[str] = (),
    stationary_speed: float = 0.5,
    weights: ArrayLike | None = None,
) -> Lut:
    """Build a K-entry LUT from ground-truth motions (M, 3) and their frame intervals dt (M,) (s).

    ``k`` should be a power of two (``2**alpha``, paper section 3.1) but any ``1 <= k <= distinct
    motions`` is accepted. Deterministic for a given ``seed``. See :func:`cluster_motions`; with
    ``weights`` an entry's count is its cluster's summed weight rounded, at least 1 (:class:`Lut`).
    """
    m, d = _check_motions(motions, dt)
    if isinstance(sources, (str, os.PathLike)):
        sources = [sources]
    cl = cluster_motions(m, d, k, seed=seed, stationary_speed=stationary_speed, weights=weights)
    direction, speed = motion_features(m, d)
    r = cl.representatives
    return Lut(
        motions=m[r],
        direction=direction[r],
        speed=speed[r],
        count=np.bincount(cl.labels, minlength=len(r)) if weights is None
        # the summed weights, rounded: at least the representative itself (weights below 1 summed to 0)
        else np.maximum(1, np.rint(np.bincount(cl.labels, weights=np.asarray(weights, float),
                                               minlength=len(r)))).astype(np.int64),
        dt=d[r],
        source=[str(x) for x in sources],
    )


# --------------------------------------------------------------------------------------------------
# KITTI


def motions_from_kitti(
    poses_path: PathLike, times_path: PathLike | None, T_vehicle_camera: ArrayLike
) -> tuple[np.ndarray, np.ndarray]:
    """Vehicle-frame motions (M, 3) between consecutive frames of a KITTI pose file, and dt (M,) (s).

    dt comes from ``times_path`` (KITTI ``times.txt``) when given, else :data:`KITTI_DT` (10 Hz).
    Raises :class:`~egoga.errors.PosesError` when the files are malformed, the pose file has fewer
    than two poses, or the number of timestamps differs from the number of poses.
    """
    T_world_cam = read_kitti_poses(poses_path)
    if len(T_world_cam) < 2:
        raise PosesError(poses_path, "needs at least two poses to give a motion")
    motions = kitti_to_vehicle_motions(T_world_cam, T_vehicle_camera)
    if times_path is None:
        return motions, np.full(len(motions), KITTI_DT)
    t = read_times(times_path)
    if len(t) != len(T_world_cam):
        raise PosesError(
            times_path, f"has {len(t)} timestamps but {os.fspath(poses_path)} has {len(T_world_cam)} poses"
        )
    return motions, np.diff(t)


def _sequence_name(sequence: str | int) -> str:
    """A sequence as the leave-one-out compares it: datasets.base.sequence_id's id (``"06/"`` is 06), digits
    padded to two (``6`` and ``"6"`` are 06)."""
    from egoga.datasets.base import sequence_id

    if isinstance(sequence, int):
        return f"{sequence:02d}"
    s = sequence_id(sequence)
    return s.zfill(2) if s.isdigit() else s


#: A KITTI pose file's name: the sequence's number (``06.txt``). Other text files in ``poses/`` (notes, a
#: LUT, a result written there) are no sequence's ground truth.
POSE_FILE = re.compile(r"\d+\.txt")


def leave_one_out_sources(poses_dir: PathLike, sequence: str | int | None) -> list[Path]:
    """Every KITTI pose file (:data:`POSE_FILE`, ``NN.txt``) in ``poses_dir`` except that of ``sequence``
    (sorted).

    The paper's cross-validation: the LUT used on a sequence is built from all the other sequences.
    ``sequence`` is a name such as ``"06"`` (or ``6``); None excludes nothing. Raises
    :class:`~egoga.errors.PosesError` when the folder is missing or no pose file remains.
    """
    d = Path(poses_dir)
    if not d.is_dir():
        raise PosesError(d, "pose folder not found")
    exclude = None if sequence is None else _sequence_name(sequence)
    files = sorted(f for f in d.glob("*.txt")
                   if POSE_FILE.fullmatch(f.name) and f.is_file() and _sequence_name(f.stem) != exclude)
    if not files:
        raise PosesError(d, f"no pose files (NN.txt) left after excluding sequence {exclude}")
    return files


def build_lut_from_kitti(
    root: PathLike,
    exclude_sequence: str | int | None,
    k: int,
    T_vehicle_camera: ArrayLike,
    seed: int = 0,
    stationary_speed: float = 0.5,
) -> Lut:
    """Build a LUT from all KITTI ground truth under ``root/poses`` except ``exclude_sequence``.

    Timestamps come from ``root/times/NN.txt`` or else ``root/sequences/NN/times.txt``, where one covers
    every pose (a sequence folder of the first frames alone has a shorter one), otherwise dt = 0.1 s.
    ``T_vehicle_camera`` (4x4) converts the camera poses to vehicle motions. The LUT's ``source`` lists
    the pose files used.
    """
    from egoga.datasets.kitti import full_times  # the datasets import this module

    r = Path(root)
    files = leave_one_out_sources(r / "poses", exclude_sequence)
    motions, dts = [], []
    for f in files:
        m, d = motions_from_kitti(f, full_times(r, f), T_vehicle_camera)
        motions.append(m)
        dts.append(d)
    return build_lut(
        np.concatenate(motions),
        np.concatenate(dts),
        k,
        seed=seed,
        sources=[str(f) for f in files],
        stationary_speed=stationary_speed,
    )


# --------------------------------------------------------------------------------------------------
# The built-in road motions


def write_road_motions(root: PathLike, T_vehicle_camera: ArrayLike, path: PathLike = ROAD_MOTIONS,
                       clusters: int = 64, seed: int = 0) -> int:
    """Summarise every KITTI pose file under ``root/poses`` into ``clusters`` motion clusters each
    (Algorithm 1's k-means on that sequence's vehicle motions, through ``T_vehicle_camera``) and write
    each cluster's mean motion, mean frame interval, member count and sequence name to ``path``
    (compressed npz, written whole or not at all); returns the number of clusters written. Cluster
    means, not the poses: the file is a model of how road vehicles move, from which a LUT is built
    again by weighted k-means (:func:`road_motions`). This is how the package's :data:`ROAD_MOTIONS`
    was made, from KITTI's ground truth with its mounting::

        from egoga import config, lut
        from egoga.datasets.base import CameraSpec
        from egoga.datasets.kitti import KITTI_CAMERA_HEIGHT, KITTI_MOUNTING_PITCH
        spec = CameraSpec(2, 2, 1, 1, 0, 0, height=KITTI_CAMERA_HEIGHT, pitch=KITTI_MOUNTING_PITCH)
        lut.write_road_motions("../shared/data/kitti", config.T_vehicle_camera(spec))
    """
    from egoga.datasets.kitti import full_times  # the datasets import this module

    r = Path(root)
    files = leave_one_out_sources(r / "poses", None)
    motions, dts, counts, names = [], [], [], []
    for f in files:
        m, d = motions_from_kitti(f, full_times(r, f), T_vehicle_camera)
        cl = cluster_motions(m, d, min(int(clusters), len(m)), seed=seed)
        for c in range(len(cl.representatives)):
            members = cl.labels == c
            motions.append(m[members].mean(axis=0))
            dts.append(d[members].mean())
            counts.append(int(members.sum()))
            names.append(f.stem)
    tmp = Path(path).with_name(Path(path).name + ".tmp.npz")
    np.savez_compressed(tmp, motions=np.array(motions, np.float32), dt=np.array(dts, np.float32),
                        count=np.array(counts, np.int64), sequence=np.array(names))
    os.replace(tmp, path)
    return len(motions)


@dataclass
class RoadMotions:
    """The built-in road motions as :func:`road_motions` returns them: cluster means (M, 3) at frame
    intervals dt (M,), each standing for ``weight`` ground-truth motions, and a description."""

    motions: np.ndarray
    dt: np.ndarray
    weight: np.ndarray
    sources: list[str]


def road_motions(exclude: str | None = None) -> RoadMotions:
    """The built-in road motions (:data:`ROAD_MOTIONS`): per KITTI sequence 00-10, the mean motions of
    64 k-means clusters of its ground truth, with their member counts as weights.

    ``exclude``: a KITTI sequence name (``"06"``) whose own clusters are left out, as the
    leave-one-out LUT does. The motions are per frame of KITTI's 10 Hz; the core scales the LUT to
    each pair's own frame interval (``OdometryConfig::lut_dt``). Raises
    :class:`~egoga.errors.DataError` if the package file is missing or malformed.
    """
    try:
        with np.load(ROAD_MOTIONS, allow_pickle=False) as z:
            m = np.asarray(z["motions"], float)
            d = np.asarray(z["dt"], float)
            w = np.asarray(z["count"], float)
            seq = np.asarray(z["sequence"]).astype(str)
    except (OSError, KeyError, ValueError) as e:
        raise DataError(ROAD_MOTIONS, f"cannot read the built-in road motions: {e}") from None
    n = len(m)
    if m.ndim != 2 or m.shape[1] != 3 or d.shape != (n,) or w.shape != (n,) or seq.shape != (n,) or np.any(w <= 0):
        raise DataError(ROAD_MOTIONS, "malformed built-in road motions")
    keep = np.ones(n, bool) if exclude is None else seq != _sequence_name(exclude)
    m, d, w = m[keep], d[keep], w[keep]
    used = sorted(set(seq[keep]))
    text = (f"built-in road motions ({ROAD_MOTIONS.name}): cluster means of KITTI {' '.join(used)} "
            f"({int(w.sum())} motions)")
    return RoadMotions(motions=m, dt=d, weight=w, sources=[text])
