"""One camera stream, frame by frame: egoga inside a user's own loop (a ROS callback, a live camera).

:class:`Estimator` is what ``egoga run`` does to each frame, without a dataset, files or a progress
bar: the image rotation front end (:mod:`egoga.rotation`, with the pipeline's grey-level matching)
measures the pair's rotation, and the C++ estimator (``egoga._core.Odometry``) searches the rest on
the bird's-eye view. Fed the frames of a dataset, it gives the poses ``egoga run`` gives
(``tests/test_estimator.py``): ``push`` everywhere, ``step`` but over a stretch of frames without
texture (below).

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

Over a stretch of frames without texture (washed out, blank), ``egoga run`` measures the turn from
the frame before the stretch to the frame after it (``rotation.span_pairs``), which ``step`` cannot: a
pair is due before the frame after the stretch arrives, so ``step`` falls back on the constant velocity
there. ``push`` gives ``egoga run``'s poses on every frame, spans included, by holding back the frames
of such a stretch until the frame after it arrives (at most ``span_pairs - 1`` frames; longer stretches
are let through with the constant velocity, as ``egoga run`` does):

    for image, t in stream:
        for r in est.push(image, t):              # [] while a stretch is held, then all of it
            ...
    for r in est.flush():                         # the end of the stream: what is still held
        ...

One Estimator follows one stream from one thread at a time (``UsageError`` otherwise); separate
estimators are independent.
"""

from __future__ import annotations

import contextlib
import math
import threading
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from egoga import config as config_mod
from egoga.datasets.base import CameraSpec, Dataset
from egoga.datasets.kitti import FRAMES_PITCH_PAIRS
from egoga.errors import ConfigError, FrameError, UsageError


def _timestamp(value) -> float:
    """A frame's timestamp as a float: a real number (a Python or numpy int or float), finite; FrameError
    otherwise (a string, a bool, None, an array)."""
    import numbers

    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise FrameError("<stream>", f"timestamp must be a number of seconds, got {type(value).__name__} {value!r}")
    t = float(value)
    if not math.isfinite(t):
        raise FrameError("<stream>", f"timestamp is not finite ({t})")
    return t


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
        defaults: config sections layered under ``config``, as a dataset's ``config_defaults`` are
            under ``egoga run``'s (the indoor floor camera's search spreads); :meth:`for_dataset`
            takes a dataset's camera and these together.
    """

    def __init__(self, camera: CameraSpec, config: str | Path | dict[str, Any] | None = None,
                 lut: str | Path | None = None, defaults: dict[str, Any] | None = None):
        from egoga.pipeline import OdometryPipeline

        if not isinstance(camera, CameraSpec):
            raise ConfigError(f"camera must be an egoga.datasets.CameraSpec, got {type(camera).__name__}")
        if defaults is not None and not isinstance(defaults, dict):
            raise ConfigError(f"defaults must be a dict of config sections or None, got {type(defaults).__name__}")
        if isinstance(config, dict):
            cfg = config_mod.load_config(None, config, base=defaults)
        elif config is None or isinstance(config, (str, Path)):
            cfg = config_mod.load_config(config, base=defaults)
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
        self._last = (None, None)  # the previous frame, its moments (and texture), as the pipeline keeps them
        self._busy = threading.Lock()
        # push(): the frames of a stretch without texture held back until the frame after it (_Held)
        self._span_pairs = int(cfg["rotation"]["span_pairs"]) if self.rotation is not None else 0
        self._min_std = float(cfg["odometry"]["min_texture_std"])
        self._held: list[tuple[np.ndarray, float]] = []
        # the frame before the held stretch (image, time) and the first held frame's _own measurement
        self._anchor: tuple[np.ndarray, float, Any] | None = None
        self._previous: tuple[np.ndarray, float, bool | None] | None = None  # the last frame taken, if blank
        # A released stretch: the frames still to register, with their shares, and the results not yet
        # returned. Both outlive an interruption (Ctrl-C between two frames), and the next call goes on.
        self._pending: list[tuple[np.ndarray, float, Any, Any]] = []  # (image, time, share, measured)
        self._ready: list = []
        self._first_time = 0.0  # the stream's first timestamp (its first interval is checked)
        self._travel: list[float] = []  # the first PITCH_PAIRS pairs' directions of travel (travel_pitch)

    @classmethod
    def for_dataset(cls, dataset: Dataset, config: str | Path | dict[str, Any] | None = None,
                    lut: str | Path | None = None) -> Estimator:
        """An estimator for frames like `dataset`'s: its camera, and its ``config_defaults`` under
        `config`, as ``egoga run`` on it takes them (so that fed its frames, it gives that run's poses)."""
        if not isinstance(dataset, Dataset):
            raise ConfigError(f"dataset must be an egoga dataset, got {type(dataset).__name__}")
        return cls(dataset.camera, config, lut, defaults=dataset.config_defaults)

    @property
    def lut(self):
        """The LUT the search seeds from (egoga.lut.Lut), or None."""
        return self._pipe.lut

    #: The camera's pitch is checked against its frames' direction of travel over this many first measured pairs.
    PITCH_PAIRS = FRAMES_PITCH_PAIRS

    @property
    def frames_pitch(self) -> float | None:
        """The camera's pitch [rad, down positive] as the stream's first frames show it (their direction of
        travel over up to PITCH_PAIRS measured pairs, ``pipeline.frames_pitch``), None before 10 pairs."""
        from egoga.pipeline import frames_pitch

        return frames_pitch(self._travel)

    def _check_pitch(self) -> None:
        """Warn where the camera's pitch lies more than the KITTI check's tolerance off its frames' own (a pitch
        in degrees, of the wrong sign, the default 0 of a camera that looks down at the road)."""
        from egoga.datasets.kitti import KITTI_PITCH_CHECK_TOL

        seen, pitch = self.frames_pitch, self.camera.pitch
        if self.camera.bev_mode == "project" and seen is not None and abs(seen - pitch) > KITTI_PITCH_CHECK_TOL:
            warnings.warn(f"<stream>: the camera's pitch is {self.camera.pitch:g} rad, but its frames' own direction "
                          f"of travel over {len(self._travel)} pairs puts it at {seen:.4f} rad "
                          f"({seen - self.camera.pitch:+.4f}): check CameraSpec.pitch (radians, positive down)",
                          UserWarning, stacklevel=4)

    @property
    def last_result(self):
        """The FrameResult of the last frame the core registered (None before the first): after a Ctrl-C
        that interrupted ``step`` as the core returned, the interrupted frame's result."""
        return self.odometry.last_result

    @property
    def pose(self) -> tuple[float, float, float]:
        """(x, y, yaw) of the latest frame in the first frame's vehicle frame [m, m, rad]."""
        return tuple(self.odometry.pose)

    def step(self, image: np.ndarray, timestamp: float) -> Any:
        """Register the next frame: its FrameResult (``index``, ``pose``, ``motion``, ``confidence``,
        ``flags``, ...; the first frame's motion is zero). The image must be uint8 grey of the
        camera's size, the timestamp finite and later than the previous one (FrameError otherwise,
        and nothing is registered)."""
        with self._entered("step"):
            waiting = len(self._held) + len(self._pending) + len(self._ready)
            if waiting:
                raise UsageError(f"Estimator.step while push holds {waiting} frames of a stretch without "
                                 "texture: go on with push, or take them with flush() first")
            return self._step(self._checked(image), _timestamp(timestamp))

    def push(self, image: np.ndarray, timestamp: float) -> list:
        """Register the next frame as ``egoga run`` would: the FrameResults of the frames now due, in
        order. That is this frame's alone, except over a stretch of frames without texture (their BEV's
        grey-level std under ``odometry.min_texture_std``) after a frame with texture: its frames are held back
        (``[]``) until the frame after it arrives, which measures the stretch's turn over its span
        (``rotation.span_pairs``: at most that many pairs, so one frame fewer held), and then come all
        together with it. A longer stretch is let through as it comes, with the constant velocity. ``flush()`` gives
        what is held at the end of a stream. The frame is checked as by ``step`` (FrameError, and
        nothing is registered or held); a held frame is copied."""
        with self._entered("push"):
            img = self._checked(image)
            t = _timestamp(timestamp)
            previous = self._previous
            if previous is not None and not t > previous[1]:  # here, since a held frame reaches the core later
                raise FrameError("<stream>", f"timestamp {t} s is not later than the previous frame's "
                                             f"({previous[1]} s)")
            self._drain()  # what an interrupted call left
            if self._span_pairs <= 1:
                self._take(img, t, None)
                return self._delivered()
            blank = self._blank(img)
            if self._held:
                if blank and len(self._held) < self._span_pairs - 1:
                    self._held.append((img, t))
                    self._previous = (img, t, blank)
                elif blank:  # longer than span_pairs: let through, as egoga run leaves it to the core
                    self._release(None)
                    self._take(img, t, blank)
                else:
                    self._release((img, t))
                return self._delivered()
            measured = None
            if blank and previous is not None and not (self._blank(previous[0]) if previous[2] is None
                                                       else previous[2]):
                measured = self._own(img)
                if measured[0] is None:
                    self._anchor = previous[:2] + (measured,)  # the first held frame's own (failed) measurement
                    self._held.append((img, t))
                    self._previous = (img, t, blank)
                    return self._delivered()
            self._take(img, t, blank, measured)
            return self._delivered()

    def flush(self) -> list:
        """The FrameResults of the frames ``push`` still holds (a stretch without texture at the end of
        the stream, which nothing measures over: the constant velocity, as ``egoga run`` does)."""
        with self._entered("flush"):
            self._drain()
            self._release(None)
            return self._delivered()

    def _take(self, img: np.ndarray, t: float, blank: bool | None, measured=None) -> None:
        """Register one frame now (its own measurement; `measured`: ``_own``'s, where push took it
        already), as the last frame taken."""
        taken, ready = self.odometry.frames, len(self._ready)
        try:
            self._ready.append(self._step(img, t, blank=blank, measured=measured))
        finally:
            self._recover(taken, ready)

    def _recover(self, taken: int, ready: int) -> None:
        """After a registration that began at the core's frame count `taken` with `ready` results waiting:
        where the core took the frame but its result never reached the list (a Ctrl-C as the core's call
        returned), the core's ``last_result`` is that result, and the next call returns it."""
        if self.odometry.frames != taken and len(self._ready) == ready:
            self._ready.append(self.odometry.last_result)

    def _release(self, after: tuple[np.ndarray, float] | None) -> None:
        """Register the held stretch, then `after` (the frame with texture after it): the stretch's pairs
        and `after`'s take their shares of the span's measurement where the front end measured nothing
        of their own (pipeline.span_shares); with `after` None, the held frames alone, without shares.
        The span is measured before anything changes, so an interruption there leaves the stretch held."""
        from egoga.pipeline import span_shares

        frames = self._held + ([after] if after is not None else [])
        if not frames:
            return
        shares = None
        if after is not None:
            times = [self._anchor[1]] + [t for _, t in frames]
            shares = span_shares(self._pipe, self.rotation, self._anchor[0], after[0], times)
        self._pending = [(img, t, shares[j] if shares else None, self._anchor[2] if j == 0 else None)
                         for j, (img, t) in enumerate(frames)]
        self._held, self._anchor = [], None
        if after is not None:
            self._previous = (after[0], after[1], False)  # taken: pending, as the stretch is
        self._drain()

    def _drain(self) -> None:
        """Register the pending frames in order; each leaves the list only once the core took it."""
        while self._pending:
            img, t, share, measured = self._pending[0]
            taken, ready = self.odometry.frames, len(self._ready)
            try:
                self._ready.append(self._step(img, t, share, previous=False, measured=measured))
            finally:
                if self.odometry.frames != taken:  # the core took it, an interrupt after its return or not
                    self._recover(taken, ready)
                    self._pending.pop(0)

    def _delivered(self) -> list:
        out, self._ready = self._ready, []
        return out

    @contextlib.contextmanager
    def _entered(self, what: str):
        if not self._busy.acquire(blocking=False):  # the front end's state is the stream's, as the core's is
            raise UsageError(f"Estimator.{what} entered while another thread is inside it: one estimator follows "
                             "one stream from one thread at a time")
        try:
            yield
        finally:
            self._busy.release()

    def _own(self, img: np.ndarray):
        """The front end's measurement of the pair (the previous frame, `img`), or None, with the front
        end's `last` after `img`: (estimate, last), which ``_step`` takes instead of measuring again."""
        (pair,), last = self._pipe.rotation_pairs([img], self._last)
        return (self.rotation.precise_estimate(*pair) if pair[0] is not None else None), last

    def _blank(self, img: np.ndarray) -> bool:
        """No texture on the road: the frame's BEV under ``odometry.min_texture_std``, as egoga run's spans
        take it (pipeline._Spans)."""
        return bool(self.odometry.texture_std(img) < self._min_std)

    def _checked(self, image) -> np.ndarray:
        """The frame, refused unless uint8 grey of the camera's size; a copy of its own, since the
        front end keeps the previous frame (and push a stretch's) while a camera's driver may reuse
        its buffer for the next."""
        from egoga.datasets import _io

        img = _io.checked_grey(image, self.camera, "<stream>")  # as the pipeline checks a dataset's frame
        return np.array(img, order="C", copy=True)

    def _step(self, img, timestamp, share=None, blank=None, previous=True, measured=None):
        """Register one frame with the core (`share`: the pair's share of a span, where the front end
        measures nothing of its own). The stream's bookkeeping (the front end's previous frame, and with
        `previous` the last frame taken) follows the core's frame count, not this call's return: a Ctrl-C
        raised as the core's call returns, after it took the frame, leaves the stream in step with the
        core. push returns that frame's result with the next call's (``_recover``); after ``step``,
        ``last_result`` holds it. `measured`: ``_own``'s (estimate, last) of this frame against the same
        previous frame, taken as it is (the front end measures each pair once)."""
        last, prior, travel = self._last, None, math.nan
        if self.rotation is not None:
            est, last = measured if measured is not None else self._own(img)
            if est is not None:
                travel = est.travel_pitch
            est = share if est is None else est
            if est is not None:
                prior = est.as_prior(*self._prior_options)
        taken = self.odometry.frames
        try:
            return self.odometry.register_frame(img, float(timestamp), prior)
        finally:
            if self.odometry.frames != taken:  # only once the core took the frame: a refused one changes nothing
                self._last = last
                if math.isfinite(travel) and len(self._travel) < self.PITCH_PAIRS:
                    self._travel.append(travel)
                    if len(self._travel) == self.PITCH_PAIRS:
                        self._check_pitch()
                if previous:
                    self._previous = (img, float(timestamp), blank)
                if taken == 0:
                    self._first_time = float(timestamp)
                elif taken == 1:  # the stream's first interval: seconds, as the pipeline checks a dataset's
                    from egoga.pipeline import check_frame_interval

                    check_frame_interval(float(timestamp) - self._first_time, "<stream>")

    def reset(self) -> None:
        """Forget the stream: the next frame starts a new trajectory at the origin."""
        with self._busy:
            self.odometry.reset()
            self._last = (None, None)
            self._held, self._anchor, self._previous = [], None, None
            self._pending, self._ready = [], []
            self._travel = []
