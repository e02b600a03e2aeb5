"""What the baselines share: the frame loop, timing, fallback, result assembly, BEV access and the
exact map between a rigid warp of BEV pixels and a vehicle motion.

A baseline subclasses :class:`Baseline` and implements two methods:

* ``prepare(image)``: per-frame work (BEV, keypoints, spectra), run once per frame;
* ``estimate(prev, cur, prior, dt)``: the motion of the pair, or ``None`` with a reason when the
  method fails on it.

Both are timed (``time.perf_counter``); decoding is not. A failed pair keeps the previous accepted
motion (constant velocity; zero before the first one) and is flagged ``"fallback"`` next to its
reason, as the core does.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from egoga import _core
from egoga import config as config_mod
from egoga.datasets.base import Dataset
from egoga.errors import FrameError
from egoga.trajectory import compose_motions

#: A motion is implausible beyond these rates (a road vehicle): translation [m/s], yaw [rad/s].
MAX_SPEED = 60.0
MAX_YAW_RATE = 2.0


@dataclass
class BaselineResult:
    """The output of one baseline run over a dataset (vehicle frame, ``shared/CONVENTIONS.md``)."""

    name: str
    description: str
    motions: np.ndarray  # (N-1, 3) dx forward, dy left, dtheta ccw
    poses: np.ndarray  # (N, 3) composed from motions, first (0, 0, 0)
    seconds: float  # estimator time (prepare + estimate), decode excluded
    flags: list[list[str]]  # per pair: [] or e.g. ["textureless", "fallback"]

    @property
    def pairs_per_s(self) -> float:
        """Pairs per second of estimator time (NaN when nothing was timed)."""
        return len(self.motions) / self.seconds if self.seconds > 0 else float("nan")


@dataclass(frozen=True)
class BevGrid:
    """The BEV grid of ``docs/ARCHITECTURE.md``: cell (row r, col c) centre is
    ``x = x_max - (r + 1/2) res``, ``y = y_max - (c + 1/2) res``."""

    res: float
    x_max: float
    y_max: float
    rows: int
    cols: int

    def scaled(self, factor: int) -> BevGrid:
        """The grid of an image shrunk by an integer ``factor`` (area averaging of whole blocks)."""
        return BevGrid(self.res * factor, self.x_max, self.y_max, self.rows // factor, self.cols // factor)

    def affine(self) -> tuple[np.ndarray, np.ndarray]:
        """``(A, b)`` with ``(x, y) = A (u, v) + b`` for OpenCV pixel coordinates ``u = c``, ``v = r``."""
        A = np.array([[0.0, -self.res], [-self.res, 0.0]])
        b = np.array([self.x_max - 0.5 * self.res, self.y_max - 0.5 * self.res])
        return A, b


def motion_from_pixel_warp(W: np.ndarray, grid: BevGrid) -> np.ndarray:
    """Vehicle motion ``(dx, dy, dtheta)`` of a 2x3 pixel warp ``W`` that maps a cell of frame k's BEV
    to where the same road point lies in frame k+1's BEV (OpenCV's ECC / ``WARP_INVERSE_MAP`` sense).

    Eq. 9: frame k's point p is seen at ``q = R^T (p - t)`` in frame k+1, a rotation about the vehicle
    origin (off the grid, below the camera). In metres ``q = G p + h`` with ``G = A Rp A^-1``,
    ``h = A tp + b - G b``; so ``R = G^-1`` and ``t = -G^-1 h``. Any centre of rotation the pixel
    warp was estimated about is absorbed exactly by this change of coordinates.
    """
    A, b = grid.affine()
    Wd = np.asarray(W, dtype=float)
    G = A @ Wd[:, :2] @ np.linalg.inv(A)
    h = A @ Wd[:, 2] + b - G @ b
    Gi = np.linalg.inv(G)
    t = -Gi @ h
    return np.array([t[0], t[1], np.arctan2(Gi[1, 0], Gi[0, 0])])


def pixel_warp_from_motion(motion, grid: BevGrid) -> np.ndarray:
    """The 2x3 pixel warp of a vehicle motion, the inverse of :func:`motion_from_pixel_warp`."""
    dx, dy, dth = (float(v) for v in motion)
    A, b = grid.affine()
    c, s = np.cos(dth), np.sin(dth)
    G = np.array([[c, s], [-s, c]])  # R^T
    h = -G @ np.array([dx, dy])
    Ai = np.linalg.inv(A)
    return np.hstack([Ai @ G @ A, (Ai @ (G @ b + h - b))[:, None]])


class Baseline:
    """Base class of the baselines: owns the frame loop, the BEV and the result.

    Args:
        dataset: any :class:`egoga.datasets.Dataset`.
        config: a resolved configuration dict (:func:`egoga.config.load_config`); the baselines read
            its camera overrides, the BEV grid, ``odometry.min_texture_std`` and, as the pipeline, its
            ``disturb`` section (then ``self.dataset`` is the disturbed dataset: one pose per kept frame).
    """

    name = "baseline"
    description = ""

    def __init__(self, dataset: Dataset, config: dict):
        from egoga import disturb

        if disturb.is_active(config.get("disturb")):  # the same disturbed frames as the pipeline sees
            dataset = disturb.DisturbedDataset(dataset, config["disturb"])
        self.dataset = dataset
        self.config = config
        self.dataset_camera, self.pitch_source = config_mod.dataset_camera(config, dataset)
        self.camera = config_mod.resolve_camera(config, self.dataset_camera)
        self.T_vehicle_camera = config_mod.T_vehicle_camera(self.camera)
        self.min_texture_std = float(config["odometry"]["min_texture_std"])
        # The baselines are CPU methods (the BEV is the same on any device); a card that config's device names
        # (cuda:N) is egoga's, not theirs.
        core_cfg = config_mod.core_config(config_mod.merge(config, {"device": "cpu"}), self.dataset_camera)
        self._core_cfg = core_cfg
        bev_map = _core.build_bev_map(core_cfg.camera, core_cfg.bev)
        self.grid = BevGrid(float(bev_map["res"]), float(bev_map["x_max"]), float(bev_map["y_max"]),
                            int(bev_map["rows"]), int(bev_map["cols"]))
        self.valid = np.asarray(bev_map["valid"]).astype(bool)
        self._odometry = None

    # -- per-frame helpers ---------------------------------------------------------------------
    def bev(self, image: np.ndarray) -> np.ndarray:
        """Frame's BEV as egoga resamples it (float32 rows x cols; invalid cells hold 0)."""
        if self._odometry is None:
            self._odometry = _core.Odometry(self._core_cfg, np.zeros((0, 3), np.float32))
        self._odometry.load_frame(image, 0)
        return np.asarray(self._odometry.bev(0), dtype=np.float32).reshape(self.grid.rows, self.grid.cols)

    def filled(self, bev: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
        """The BEV minus its valid mean, invalid cells set to 0 (= the mean): no edge at the trapezoid."""
        valid = self.valid if valid is None else valid
        out = np.zeros_like(bev, dtype=np.float32)
        if valid.any():
            out[valid] = bev[valid] - bev[valid].mean()
        return out

    def textureless(self, bev: np.ndarray) -> bool:
        """The core's rule: the std of the valid cells below ``odometry.min_texture_std``."""
        v = bev[self.valid]
        return v.size < 2 or float(v.std()) < self.min_texture_std

    # -- to implement --------------------------------------------------------------------------
    def prepare(self, image: np.ndarray):
        """Per-frame work on an 8-bit image (timed)."""
        raise NotImplementedError

    def estimate(self, prev, cur, prior: np.ndarray, dt: float) -> tuple[np.ndarray | None, list[str]]:
        """Motion of frame ``cur`` in frame ``prev``, or ``(None, [reason])`` (timed)."""
        raise NotImplementedError

    # -- the loop -----------------------------------------------------------------------------
    def run(self, progress: bool = False) -> BaselineResult:
        """Estimate every consecutive pair of the dataset."""
        ds, cam = self.dataset, self.dataset_camera
        n = len(ds)
        if n < 1:
            raise FrameError(getattr(ds, "root", "<dataset>"), "the dataset holds no frames")
        dts = _frame_intervals(np.asarray(ds.timestamps, dtype=float)[:n])
        motions = np.zeros((n - 1, 3))
        flags: list[list[str]] = []
        prior = np.zeros(3)
        seconds = 0.0
        prev = None
        for i in _progress(range(n), progress, f"{self.name} {ds.sequence}"):
            f = ds[i]  # decode: not timed; errors name the file
            if f.image.shape != (cam.height_px, cam.width) or f.image.dtype != np.uint8:
                raise FrameError(f.path, f"frame is {f.image.shape[1] if f.image.ndim > 1 else '?'}x"
                                 f"{f.image.shape[0]} {f.image.dtype}, the camera expects "
                                 f"{cam.width}x{cam.height_px} uint8")
            t0 = time.perf_counter()
            cur = self.prepare(np.ascontiguousarray(f.image))
            if i > 0:
                m, why = self.estimate(prev, cur, prior, dts[i - 1])
                if m is not None and not _plausible(m, dts[i - 1]):
                    m, why = None, why + ["implausible"]
                if m is None:
                    m, why = prior.copy(), why + ["fallback"]
                motions[i - 1] = m
                prior = motions[i - 1]
                flags.append(why)
            seconds += time.perf_counter() - t0
            prev = cur
        return BaselineResult(name=self.name, description=self.description, motions=motions,
                              poses=compose_motions(motions), seconds=seconds, flags=flags)


def _plausible(m: np.ndarray, dt: float) -> bool:
    m = np.asarray(m, dtype=float)
    return bool(np.all(np.isfinite(m)) and np.hypot(m[0], m[1]) <= MAX_SPEED * dt
                and abs(m[2]) <= MAX_YAW_RATE * dt)


def _frame_intervals(ts: np.ndarray) -> np.ndarray:
    """Frame intervals [s]; non-increasing timestamps take the median good interval (else 0.1 s)."""
    d = np.diff(ts)
    good = np.isfinite(d) & (d > 0)
    fill = float(np.median(d[good])) if good.any() else 0.1
    return np.where(good, d, fill)


def _progress(it, enabled: bool, label: str):
    if not enabled:
        return it
    from rich.progress import track

    return track(it, description=label, transient=True)
