"""One camera stream, frame by frame: egoga inside a user's own loop (a ROS callback, a live camera).

:class:`Estimator` is what ``egoga run`` does to each frame, without a dataset, files or a progress
bar: the image rotation front end (:mod:`egoga.rotation`, with the pipeline's grey-level matching)
measures the pair's rotation, and the C++ estimator (``egoga._core.Odometry``) searches the rest on
the bird's-eye view. Fed the frames of a dataset, it gives the poses ``egoga run`` gives
(``tests/test_estimator.py``), but over a stretch of frames without texture (below).

    from egoga.estimator import Estimator
    from egoga.datasets import CameraSpec

    cam = CameraSpec(width=1241, height_px=376, fx=718.856, fy=718.856, cx=607.19, cy=185.22,
                     height=1.65, pitch=0.0187)
    est = Estimator(cam, lut="lut.csv")          # or lut=None: the built-in road motions (warned)
    for image, t in stream:                       # uint8 grey (H, W), seconds
        r = est.step(image, t)
        x, y, yaw = r.pose                        # planar pose in the first frame's vehicle frame
        dx, dy, dtheta = r.motion                 # from the previous frame [m, m, rad]
        if r.flags:                               # egoga.pipeline.flag_names(r.flags): why a pair is flagged
            ...

A stretch of frames without texture (washed out, blank) falls back on the constant velocity here:
``egoga run`` measures its turn from the frame before it to the frame after it (``rotation.span_pairs``),
which a stream cannot, since its pairs are due before the frame after them arrives.

One Estimator follows one stream from one thread at a time (``UsageError`` otherwise); separate
estimators are independent.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np

from egoga import config as config_mod
from egoga.datasets.base import CameraSpec, Dataset
from egoga.errors import ConfigError, FrameError, UsageError


class _Stream(Dataset):
    """A dataset of no frames: the camera, and no ground truth or LUT source of its own."""

    name = "stream"
    sequence = "stream"

    def __init__(self, camera: CameraSpec):
        self.camera = camera
        self.timestamps = np.zeros(0)


class Estimator:
    """The ego-motion of one camera stream, one frame at a time.

    Args:
        camera: the calibration (:class:`egoga.datasets.CameraSpec`: intrinsics, height above the
            road, mounting pitch and roll; ``bev_mode="image"`` for a camera looking down at a floor).
        config: a config file (TOML or JSON), a dict of overrides of the defaults (the sections of
            :mod:`egoga.config`, e.g. ``{"device": "cuda"}``), or None for the defaults.
        lut: a LUT file (``egoga lut build``); None takes the config's ``lut.path``, else, for a
            road camera, egoga's built-in road motions (warned), else none.
    """

    def __init__(self, camera: CameraSpec, config: str | Path | dict[str, Any] | None = None,
                 lut: str | Path | None = None):
        from egoga.pipeline import OdometryPipeline

        if not isinstance(camera, CameraSpec):
            raise ConfigError(f"camera must be an egoga.datasets.CameraSpec, got {type(camera).__name__}")
        if isinstance(config, dict):
            cfg = config_mod.load_config(None, config)
        elif config is None or isinstance(config, (str, Path)):
            cfg = config_mod.load_config(config)
        else:
            raise ConfigError(f"config must be a file, a dict or None, got {type(config).__name__}")
        if lut is not None:
            cfg = config_mod.merge(cfg, {"lut": {"path": str(Path(lut).resolve())}})
        self._pipe = OdometryPipeline(_Stream(camera), cfg)
        self.config = cfg
        self.camera = self._pipe.camera  # resolved: the config's camera section over the given one
        self.odometry = self._pipe.make_odometry()
        self.rotation = self._pipe.make_rotation()
        self._prior_options = self._pipe.prior_options(self.rotation)
        self._last = (None, None)  # the previous frame and its grey-level moments, as the pipeline keeps them
        self._busy = threading.Lock()

    @property
    def lut(self):
        """The LUT the search seeds from (egoga.lut.Lut), or None."""
        return self._pipe.lut

    @property
    def pose(self) -> tuple[float, float, float]:
        """(x, y, yaw) of the latest frame in the first frame's vehicle frame [m, m, rad]."""
        return tuple(self.odometry.pose)

    def step(self, image: np.ndarray, timestamp: float) -> Any:
        """Register the next frame: its FrameResult (``index``, ``pose``, ``motion``, ``confidence``,
        ``flags``, ...; the first frame's motion is zero). The image must be uint8 grey of the
        camera's size, the timestamp finite and later than the previous one (FrameError otherwise,
        and nothing is registered)."""
        if not self._busy.acquire(blocking=False):  # the front end's state is the stream's, as the core's is
            raise UsageError("Estimator.step entered while another thread is inside it: one estimator follows "
                             "one stream from one thread at a time")
        try:
            return self._step(image, timestamp)
        finally:
            self._busy.release()

    def _step(self, image, timestamp):
        img = np.asarray(image)
        cam = self.camera
        if img.dtype != np.uint8 or img.shape != (cam.height_px, cam.width):
            raise FrameError("<stream>", f"frame is {img.dtype} of shape {img.shape}, the camera expects uint8 grey of "
                                         f"shape ({cam.height_px}, {cam.width})")
        last, prior = self._last, None
        if self.rotation is not None:
            (pair,), last = self._pipe.rotation_pairs([img], last)
            est = self.rotation.precise_estimate(*pair) if pair[0] is not None else None
            if est is not None:
                prior = est.as_prior(*self._prior_options)
        result = self.odometry.register_frame(np.ascontiguousarray(img), float(timestamp), prior)
        self._last = last  # only once the core took the frame: a refused one leaves the stream as it was
        return result

    def reset(self) -> None:
        """Forget the stream: the next frame starts a new trajectory at the origin."""
        with self._busy:
            self.odometry.reset()
            self._last = (None, None)
