"""The pipeline: owns the frame loop, the timing and every output of a run.

The per-frame recipe lives once, in the C++ ``Odometry.register_frame``; this module only feeds
frames to it, times it, evaluates the trajectory against ground truth and writes the results.
"""

from __future__ import annotations

import functools
import json
import math
import os
import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from egoga import __version__, _core
from egoga import config as config_mod
from egoga.datasets.base import Dataset
from egoga.errors import ConfigError, EgogaError, FrameError

#: KITTI devkit segment lengths [m], and the short ones used for paths under 200 m
#: (:func:`egoga.evaluation.default_lengths` picks between them).
STANDARD_LENGTHS = (100, 200, 300, 400, 500, 600, 700, 800)
SHORT_LENGTHS = (10, 20, 30, 40, 50)

FLAG_NAMES = {
    _core.FLAG_FIRST_FRAME: "first",
    _core.FLAG_TEXTURELESS: "textureless",
    _core.FLAG_NO_OVERLAP: "no_overlap",
    _core.FLAG_FALLBACK: "fallback",
    _core.FLAG_LOW_CONFIDENCE: "low_confidence",
    _core.FLAG_ROTATION_PRIOR: "rotation_prior",
    _core.FLAG_IMPLAUSIBLE: "implausible",
    _core.FLAG_STATIONARY: "stationary",
    _core.FLAG_SPEED_SCAN: "speed_scan",
    _core.FLAG_ATTITUDE_FREE: "attitude_free",
    _core.FLAG_DISTANCE_FUSED: "distance_fused",
}


def flag_names(flags: int) -> list[str]:
    """Names of the bits set in a frame's flag mask."""
    return [name for bit, name in FLAG_NAMES.items() if flags & bit]


def _grey_matched(image: np.ndarray, src: tuple[float, float], ref: tuple[float, float] | None,
                  min_std: float) -> np.ndarray:
    """`image` (grey-level moments `src`) mapped onto the moments `ref` of its pair's first frame (as is
    when either has less texture than `min_std`, or there is no first frame)."""
    if ref is None or not (src[1] >= min_std and src[1] > 0 and ref[1] >= min_std):
        return image
    return _core.map_grey_levels(image, src, ref)


def frames_pitch(travel_pitches) -> float | None:
    """The camera's pitch [rad, down positive] as its frames' direction of travel shows it: the median of the
    pairs' ``RotationEstimate.travel_pitch`` less the method's own bias (``KITTI_IMAGE_PITCH_OFFSET``: -0.0068
    rad on KITTI, -0.005 on the synthetic road); None with fewer than ``egoga.rotation.TRAVEL_MIN_PAIRS``."""
    from egoga.datasets.kitti import KITTI_IMAGE_PITCH_OFFSET
    from egoga.rotation import TRAVEL_MIN_PAIRS

    if len(travel_pitches) < TRAVEL_MIN_PAIRS:
        return None
    return float(np.median(np.asarray(travel_pitches, float))) - KITTI_IMAGE_PITCH_OFFSET


#: Frame intervals [s] a camera on a vehicle takes: outside them the timestamps are likely not in seconds.
FRAME_INTERVAL_RANGE = (1e-4, 10.0)


def check_frame_interval(interval: float, where: str) -> None:
    """Warn where the frames' (median) interval [s] lies outside FRAME_INTERVAL_RANGE: timestamps in
    milliseconds or nanoseconds read as seconds give every speed, and the speed gate's and the LUT's
    scaling by the interval, in the wrong unit, with no error."""
    lo, hi = FRAME_INTERVAL_RANGE
    if math.isfinite(interval) and interval > 0 and not lo <= interval <= hi:
        unit = "milliseconds or nanoseconds" if interval > hi else "a unit larger than seconds"
        warnings.warn(f"{where}: frames {interval:.6g} s apart, outside the {lo:g}-{hi:g} s of a camera on a "
                      f"vehicle: are the timestamps in {unit}? egoga's are seconds", UserWarning, stacklevel=3)


def span_shares(pipeline: OdometryPipeline, rotation, before: np.ndarray, after: np.ndarray, times) -> list | None:
    """The front end's measurement from frame `before` to frame `after`, which lie len(times) - 1 pairs
    apart (`times`: the timestamps of `before`, the frames between and `after`), shared over those pairs
    by their parts of the span's time (a dropped frame makes a pair twice as long); None where the front
    end measures nothing over the span. `after` is handed over as rotation_pairs hands a pair's second
    frame: on `before`'s grey-level moments where the pipeline normalises."""
    t = np.asarray(times, float)
    pairs = len(t) - 1
    (pair,), _ = pipeline.rotation_pairs([after], (before, pipeline.scene_moments(before)))
    whole = rotation.precise_estimate(*pair, max_pairs=pairs) if pair[0] is not None else None
    if whole is None or not t[-1] > t[0]:
        return None
    return [whole.share((t[j] - t[j - 1]) / (t[-1] - t[0]), pairs) for j in range(1, pairs + 1)]


class _Spans:
    """Frames without texture (washed out, blank: their BEV's grey-level std under ``odometry.min_texture_std``,
    ``texture``'s, the core's textureless test; a frame washed out on the road but not in a corner of the sky
    is one) measure nothing, in the image front end or on the BEV, and fail both of their pairs. A
    stretch of such frames k..q-1 between two frames with texture is measured over its span instead, frame
    k-1 to frame q, and shared over its pairs k..q by their parts of the span's time (RotationEstimate.share:
    a dropped frame makes a pair twice as long). The core then falls back
    with the measured turn and pitch and roll changes (and the span's road distance) instead of the
    constant velocity's. Pairs the front end fails on for other reasons are left alone: the BEV search
    measures those.

    Chunks are decoded in order by one thread. A stretch that reaches the end of a chunk is followed into
    the frames after it (decoded again by the next chunk); its shares for the next chunk's pairs wait in
    ``carry``. A stretch of more than ``max_pairs`` pairs, one at the start of the sequence or running to
    its end, and a span the front end cannot measure either are left to the core."""

    def __init__(self, pipeline: OdometryPipeline, rotation, max_pairs: int, min_std: float, texture):
        self.pipeline = pipeline
        self.rotation = rotation
        self.max_pairs = max_pairs
        self.min_std = min_std
        self.texture = texture  # image -> its BEV's grey-level std (the core's Odometry.texture_std)
        self.carry: dict[int, Any] = {}
        self.decided = 0  # the pairs up to this one were decided by an earlier chunk
        self.ahead: dict[int, np.ndarray] = {}  # frames after a chunk decoded for a stretch reaching past it

    def _image(self, k: int, first: int, images: list, before) -> np.ndarray:
        if first <= k < first + len(images):
            return images[k - first]
        if k == first - 1 and before is not None:
            return before
        if k not in self.ahead:  # after the chunk: decoded here, and again with its own chunk
            self.ahead = {j: v for j, v in self.ahead.items() if j > k - 8}
            self.ahead[k] = self.pipeline.checked_frame(k).image
        return self.ahead[k]

    def _blank(self, image: np.ndarray) -> bool:
        return self.texture(image) < self.min_std

    def fill(self, first: int, images: list, before, rots: list) -> list:
        """`rots`, the front end's estimates of pairs first.. (pair k: frame k-1 to k, None where it
        measured nothing) of the chunk `images` (`before`: the frame before it, None at the start), with
        the pairs of each stretch without texture filled in by shares of its span."""
        out = list(rots)
        n = len(self.pipeline.dataset)
        end = first + len(out)
        image = lambda k: self._image(k, first, images, before)  # noqa: E731
        k = max(first, 1)
        while k < end:
            if k <= self.decided:
                share = self.carry.pop(k, None)
                if out[k - first] is None:
                    out[k - first] = share
                k += 1
                continue
            # A stretch starts at frame k: frame k without texture, frame k-1 with it.
            if out[k - first] is not None or not self._blank(image(k)) or self._blank(image(k - 1)):
                k += 1
                continue
            q = k + 1  # the first frame after it with texture
            while q < n and q - k < self.max_pairs and self._blank(image(q)):
                q += 1
            self.decided = q
            if q < n and q - k < self.max_pairs and not self._blank(image(q)):
                t = np.asarray(self.pipeline.dataset.timestamps, float)[k - 1:q + 1]
                shares = span_shares(self.pipeline, self.rotation, image(k - 1), image(q), t)
                for j, share in zip(range(k, q + 1), shares or ()):
                    if j < end:
                        out[j - first] = share if out[j - first] is None else out[j - first]
                    else:
                        self.carry[j] = share
            k = min(q, end - 1) + 1
        return out


def _sha256(path) -> str:
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@dataclass
class RunResult:
    """Everything a run produced (also what was written to disk, when an output folder was given)."""

    sequence: str
    device: str
    device_note: str
    frames: int
    seconds: float  # estimator time (register_frame calls), decode and the rotation front end excluded
    wall_seconds: float  # whole loop, decode included
    poses: np.ndarray  # (N, 3) estimated x, y, yaw in the first vehicle frame
    motions: np.ndarray  # (N-1, 3) estimated per-pair motions
    timestamps: np.ndarray  # (N,)
    T_cam0_cam: np.ndarray  # (N, 3, 4) estimated camera poses, KITTI convention
    per_frame: list[dict[str, Any]]
    summary: dict[str, Any]
    config: dict[str, Any]
    rotation_seconds: float = 0.0  # the image rotation front end (egoga.rotation), wall time in the decode thread
    #: each measured pair's direction of travel in camera axes (RotationEstimate.travel_pitch) [rad]
    travel_pitches: list[float] = field(default_factory=list)
    #: the CUDA device ordinal the search ran on (config ``device = "cuda:N"``, or the current one); -1 on the CPU
    cuda_device: int = -1
    gt_poses: np.ndarray | None = None
    out_dir: Path | None = None
    files: list[str] = field(default_factory=list)


class OdometryPipeline:
    """Run the estimator over a dataset and evaluate and write the results.

    Args:
        dataset: any :class:`egoga.datasets.Dataset`.
        config: a configuration dict (see :mod:`egoga.config`): resolved, or the overrides of the defaults
            (``{"device": "cpu"}``), or a config file (str or Path, TOML or JSON), or None for the defaults;
            each is resolved over the dataset's ``config_defaults`` as ``egoga run`` does
            (:func:`egoga.config.load_config`).
        out_dir: folder for the result files (None: write nothing).
        segment_lengths: KITTI segment lengths [m]; None picks the devkit's 100-800 m when the
            ground-truth path is at least 200 m long, else 10-50 m (:func:`egoga.evaluation.default_lengths`,
            as ``egoga eval``).
        progress: show a rich progress bar.
        plot: write a trajectory plot with the results.
        chunk: frames decoded ahead and handed to the estimator per call.
    """

    def __init__(self, dataset: Dataset, config: dict[str, Any] | str | Path | None = None,
                 out_dir: str | Path | None = None,
                 segment_lengths=None, progress: bool = False, plot: bool = False, chunk: int = 32):
        from egoga import disturb, formats, metrics

        # a resolved config resolves to itself (a run's own config.json included); a partial one gains the
        # sections it leaves out
        if isinstance(config, (str, Path)):
            config = config_mod.load_config(config, base=dataset.config_defaults)
        elif config is None or isinstance(config, dict):
            config = config_mod.load_config(None, config, base=dataset.config_defaults)
        else:
            raise ConfigError(f"config must be a dict of sections, a config file (str or Path) or None, "
                              f"got {type(config).__name__}")
        # Bad segment lengths and an output folder the results cannot land in fail now, not after every
        # frame; so does a folder in the dataset (formats.check_out_path).
        self.segment_lengths = tuple(metrics.check_segment_lengths(segment_lengths)) if segment_lengths else None
        self.out_dir = Path(out_dir) if out_dir is not None else None
        if self.out_dir is not None:
            formats.check_out_path(self.out_dir, roots=[getattr(dataset, "root", None)])
            formats.check_results_folder(self.out_dir)
        if disturb.is_active(config.get("disturb")):  # robustness runs: the config's disturbances
            dataset = disturb.DisturbedDataset(dataset, config["disturb"])
        self.dataset = dataset
        self.config = config
        self.progress = progress
        self.plot = plot
        if chunk < 1:
            raise ConfigError("chunk must be at least 1")
        self.chunk = int(chunk)
        #: The dataset's camera as this run takes it: its own, or with its pitch read again from the frames past
        #: the vehicle pixels the config names (``config.dataset_camera``); ``pitch_source`` says which.
        self.dataset_camera, self.pitch_source = config_mod.dataset_camera(config, dataset)
        self.camera = config_mod.resolve_camera(config, self.dataset_camera)
        self.T_vehicle_camera = config_mod.T_vehicle_camera(self.camera)
        self.lut = None

    # -- setup -------------------------------------------------------------------------------
    def build_lut(self):
        """The LUT of this run: the config's file, else built from the dataset's LUT source (other
        sequences' ground truth), else, for a road camera, from the built-in road motions (warned);
        None for a floor camera without a source."""
        from egoga import lut as lut_mod

        path = self.config["lut"]["path"]
        if path:
            return lut_mod.load_lut(path)
        source = self.dataset.lut_source(self.T_vehicle_camera)
        k = config_mod.lut_size(self.config)
        weights = None
        if source is not None:
            motions, dt, sources = source.motions, source.dt, source.sources
        elif self.camera.bev_mode == "project":
            # A road camera without ground truth of other sequences: the built-in road motions (the
            # search cannot reach a car already moving from a zero prior).
            exclude = self.dataset.sequence if self.dataset.name == "kitti" else None
            road = lut_mod.road_motions(exclude=exclude)
            motions, dt, sources, weights = road.motions, road.dt, road.sources, road.weight
            k = min(k, len(motions))  # a LUT larger than the built-in clusters: all of them
            warnings.warn(f"the LUT is built from egoga's {sources[0]}; pass --lut FILE for motions of "
                          "your own vehicle", UserWarning, stacklevel=2)
        else:
            return None
        return lut_mod.build_lut(motions, dt, k, seed=int(self.config["lut"]["seed"]), sources=sources,
                                 weights=weights)

    def make_odometry(self) -> _core.Odometry:
        """The C++ estimator for this dataset's camera and this run's LUT."""
        core_cfg = config_mod.core_config(self.config, self.dataset_camera)
        if self.lut is None:
            self.lut = self.build_lut()
        if self.lut is None:
            lut = np.zeros((0, 3), np.float32)
        else:  # per frame of the LUT's interval; the core scales them to each pair's own (a dropped frame,
            # a camera at another rate than the LUT's)
            lut = np.ascontiguousarray(self.lut.motions, np.float32)
            core_cfg.lut_dt = float(np.median(self.lut.dt))
        odo = _core.Odometry(core_cfg, lut)  # refuses above MAX_BEV_CELLS_PER_PIXEL
        per_px = odo.cells_per_pixel
        if per_px > _core.WARN_BEV_CELLS_PER_PIXEL:
            res = _core.bev_res_for_image(core_cfg.bev.res, per_px)
            warnings.warn(f"the image is coarse for the BEV grid: {per_px:.1f} cells a pixel (over "
                          f"{_core.WARN_BEV_CELLS_PER_PIXEL:g}), the search fits interpolation as much as the "
                          f"road; bev.res = {res:.2f} m or more would read it at its own resolution",
                          RuntimeWarning, stacklevel=2)
        if odo.device_note and self.config["device"] == "auto":
            warnings.warn(f"device='auto' runs on the CPU: {odo.device_note}", RuntimeWarning, stacklevel=2)
        return odo

    def make_rotation(self):
        """The image rotation front end (egoga.rotation.ImageRotation), or None when the GA searches it."""
        if config_mod.rotation_source(self.config, self.dataset_camera) != "image":
            return None
        from egoga.rotation import ImageRotation

        r = self.config["rotation"]
        return ImageRotation.for_camera(self.camera, self.T_vehicle_camera, features=r["features"],
                                        min_inliers=r["min_inliers"], ransac_px=r["ransac_px"],
                                        window_px=r["window_px"], levels=r["levels"],
                                        road_distance=config_mod.road_distance(self.config, self.camera),
                                        max_sigma=math.radians(config_mod.max_sigma_deg(self.config, self.camera)))

    def prior_options(self, rotation) -> tuple[tuple[str, ...], bool, bool]:
        """(genes kept, standstill, distance): how RotationEstimate.as_prior hands this run's front end
        `rotation` (make_rotation) to the core."""
        r = self.config["rotation"]
        return tuple(r["lock"]), bool(r["standstill"]), rotation is not None and rotation.road_height is not None

    @functools.cached_property
    def scene_pixels(self) -> np.ndarray | None:
        """The pixels of a frame that show the scene: 255, 0 on the camera's ``vehicle_rows`` and where its
        ``scene_mask`` marks the vehicle (a bonnet in view), which are no texture or exposure of it; None where
        neither marks a pixel (``CameraSpec.scene_pixels``)."""
        return self.camera.scene_pixels()

    def scene_moments(self, image: np.ndarray) -> tuple[float, float]:
        """(mean, std) of the grey levels of a frame's scene (``scene_pixels``), as the core normalises it."""
        return _core.grey_moments(image, self.scene_pixels)

    def rotation_pairs(self, images: list, last=(None, None)) -> tuple[list, tuple]:
        """The (previous, current) image pairs of consecutive frames as the rotation front end takes them:
        with normalize_intensity each pair's second frame mapped onto its first's grey-level moments
        (tracking assumes constant brightness too). A pair either of whose frames has no texture at the
        front end's scale (`rotation.coarse_texture_std` under ``odometry.min_texture_std``: blank, washed
        out, sensor noise alone) is handed over without its first frame, as the first pair is: the front end
        measures nothing there. `last`: (image, moments) of the frame before `images[0]` ((None, None) at the
        start), or the (image, moments, textured) this returns as the new `last` (a frame's texture is then
        measured once, also when the frames come one a call, as the Estimator hands them)."""
        from egoga.rotation import coarse_texture_std

        normalize = config_mod.normalize_intensity(self.config, self.dataset_camera)
        min_std = float(self.config["odometry"]["min_texture_std"])
        if not images:
            return [], last
        scene = self.scene_pixels
        before = last[2] if len(last) > 2 else last[0] is not None and coarse_texture_std(last[0], scene) >= min_std
        textured = [bool(before)] + [coarse_texture_std(im, scene) >= min_std for im in images]
        pairs = [(a if ta and tb else None, b) for a, b, ta, tb in
                 zip([last[0]] + images[:-1], images, textured[:-1], textured[1:])]
        if not normalize:
            return pairs, (images[-1], None, textured[-1])
        moments = [self.scene_moments(im) for im in images]  # once per frame
        firsts = [last[1]] + moments[:-1]
        pairs = [(a, _grey_matched(b, mb, ma, min_std) if a is not None else b)
                 for (a, b), mb, ma in zip(pairs, moments, firsts)]
        return pairs, (images[-1], moments[-1], textured[-1])

    def checked_frame(self, index: int):
        """Frame `index` of the dataset, refused (FrameError, naming the file) unless it is 8-bit grey at
        the camera's size; decode errors name the file too. Its image is a C-ordered copy of the
        dataset's: the run keeps a chunk's frames (and the previous chunk's last) while it decodes the
        next, and a dataset may hand every frame over in one buffer it refills."""
        from egoga.datasets import _io
        from egoga.datasets.base import Frame

        f = self.dataset[index]
        img = _io.checked_grey(f.image, self.dataset_camera, f.path)
        return Frame(image=np.array(img, order="C", copy=True), timestamp=f.timestamp, path=f.path)

    # -- run ---------------------------------------------------------------------------------
    def run(self) -> RunResult:
        """Process every frame, evaluate, and write the outputs (all of them or none)."""
        odo = self.make_odometry()
        n = len(self.dataset)
        if n < 1:
            raise FrameError(getattr(self.dataset, "root", "<dataset>"), "the dataset holds no frames")
        if n > 1:
            check_frame_interval(float(np.median(np.diff(np.asarray(self.dataset.timestamps, float)))),
                                 f"{self.dataset.name} {self.dataset.sequence}")
        per_frame: list[dict[str, Any]] = []
        travel: list[float] = []
        poses = np.zeros((n, 3))
        times = np.zeros(n)
        est_seconds = 0.0
        t_wall = time.perf_counter()
        chunk = self.chunk
        rotation = self.make_rotation()
        lock, standstill, distance = self.prior_options(rotation)
        rot_seconds = [0.0]
        prev_frame = [(None, None)]  # the previous chunk's last frame and its grey-level moments

        span_pairs = int(self.config["rotation"]["span_pairs"])
        min_std = float(self.config["odometry"]["min_texture_std"])
        spans = (_Spans(self, rotation, span_pairs, min_std, odo.texture_std)
                 if rotation is not None and span_pairs > 1 else None)

        def decode(a: int, b: int):
            frames = [self.checked_frame(i) for i in range(a, b)]
            # The rotation of each pair from the image, here so that it overlaps the previous search.
            if rotation is None:
                return frames, [None] * len(frames)
            t0 = time.perf_counter()
            before = prev_frame[0][0]
            pairs, prev_frame[0] = self.rotation_pairs([f.image for f in frames], prev_frame[0])
            rots = rotation.estimate_pairs(pairs, rot_pool)
            if spans is not None:
                rots = spans.fill(a, [f.image for f in frames], before, rots)
            rot_seconds[0] += time.perf_counter() - t0
            return frames, rots

        from egoga.progress import ProgressBar
        from egoga.rotation import pair_threads

        workers = int(self.config["rotation"]["workers"]) or (os.cpu_count() or 1)
        with ThreadPoolExecutor(max_workers=1) as pool, pair_threads(workers if rotation else 1) as rot_pool, \
                ProgressBar(self.progress, n, self.dataset.sequence) as bar:
            future = pool.submit(decode, 0, min(chunk, n))
            for first in range(0, n, chunk):
                frames, rots = future.result()
                last = first + len(frames)
                if last < n:
                    future = pool.submit(decode, last, min(last + chunk, n))  # decode ahead
                t0 = time.perf_counter()
                # One call per chunk: the backend overlaps each frame's upload with the previous search.
                priors = [e.as_prior(lock, standstill, distance) if e is not None else None for e in rots]
                results = odo.register_frames([f.image for f in frames], [f.timestamp for f in frames], priors)
                est_seconds += time.perf_counter() - t0
                for f, r, e in zip(frames, results, rots):
                    if e is not None and r.index > 0 and math.isfinite(e.travel_pitch):
                        travel.append(e.travel_pitch)
                    poses[r.index] = r.pose
                    times[r.index] = f.timestamp
                    rec = _frame_record(r)
                    rec["rotation"] = "" if e is None or r.index == 0 else e.model
                    rec["rotation_span"] = 0 if e is None or r.index == 0 else e.span
                    rec["road_distance"] = e.distance if e is not None and r.index > 0 else math.nan
                    if e is not None and r.index > 0 and not r.flags & _core.FLAG_ATTITUDE_FREE:
                        # the output's: the measured ones the search kept (rotation.lock), unless the core
                        # refused them: then its search's
                        rec["dpitch"] = e.dpitch if "dpitch" in lock else rec["dpitch"]
                        rec["droll"] = e.droll if "droll" in lock else rec["droll"]
                    per_frame.append(rec)
                el = time.perf_counter() - t_wall
                bar.update(completed=last, note=f"{last / el:.1f} fr/s" if el > 0 else "")
        wall = time.perf_counter() - t_wall
        motions = poses_to_motions(per_frame)
        from egoga import trajectory

        # The camera poses climb and bank with the attitude changes the search measured (3-D lift).
        T_cam0_cam = trajectory.lift_to_kitti(motions, [f["dpitch"] for f in per_frame[1:]],
                                              [f["droll"] for f in per_frame[1:]], self.T_vehicle_camera,
                                              roll_leak_per_m=float(self.config["output"]["roll_leak_per_m"]),
                                              axes_pitch=self.axes_per_pair(per_frame))
        result = RunResult(
            sequence=self.dataset.sequence, device=odo.device, device_note=odo.device_note, frames=n,
            cuda_device=odo.cuda_device,
            seconds=est_seconds, wall_seconds=wall, rotation_seconds=rot_seconds[0], poses=poses, motions=motions,
            timestamps=times, travel_pitches=travel,
            T_cam0_cam=T_cam0_cam, per_frame=per_frame, summary={}, config=self.resolved_config(),
        )
        result.gt_poses = self.gt_vehicle_poses()
        result.summary = self.summarize(result)
        if self.out_dir is not None:
            self.write(result)
        return result

    def gt_vehicle_poses(self) -> np.ndarray | None:
        """Ground-truth planar poses in the first vehicle frame (through the mounting for KITTI)."""
        if self.dataset.gt_vehicle_poses is not None:
            return np.asarray(self.dataset.gt_vehicle_poses, float)
        if self.dataset.gt_T_world_cam is not None:
            from egoga import trajectory

            return trajectory.kitti_to_vehicle_poses(self.dataset.gt_T_world_cam, self.T_vehicle_camera)
        return None

    def gt_kitti_poses(self) -> np.ndarray | None:
        """Ground-truth camera poses in KITTI form ((N, 3, 4) or (N, 4, 4)): the dataset's own, else its
        planar poses through the mounting. Segment errors compare relative poses, so either world frame
        will do."""
        if self.dataset.gt_T_world_cam is not None:
            return np.asarray(self.dataset.gt_T_world_cam)
        gt = self.gt_vehicle_poses()
        if gt is None:
            return None
        from egoga import trajectory

        return trajectory.vehicle_to_kitti(gt, self.T_vehicle_camera)

    def resolved_config(self) -> dict[str, Any]:
        """The config as run, with the dataset's resolved calibration for reference."""
        cfg = json.loads(json.dumps(self.config))
        cam = self.camera
        # scene_mask: the config's own (a dataset's mask is the dataset's again when the config is fed back)
        cfg["camera"] = {"height": cam.height, "pitch": cam.pitch, "roll": cam.roll, "vehicle_rows": cam.vehicle_rows,
                         "scene_mask": self.config["camera"]["scene_mask"]}
        cfg["bev"]["mode"] = cam.bev_mode
        cfg["resolved_camera"] = {k: getattr(cam, k) for k in cam.__dataclass_fields__}
        cfg["resolved_camera"]["scene_mask"] = cam.scene_mask_record()
        cfg["egoga_version"] = __version__
        return cfg

    def lateral_summary(self) -> dict[str, Any]:
        """summary.json's ``lateral``: "kinematic" (the lateral motion derived from the forward motion and
        turn, OdometryConfig::nonholonomic) with its lever arm, crab angle and where they came from
        ("config", or the dataset's ``lateral_source``), or "search"."""
        on, lever, crab = config_mod.lateral_model(self.config, self.dataset_camera)
        if not on:
            return {"model": "search"}
        od = self.config["odometry"]
        given = od["lever_arm"] is not None or od["crab_angle"] is not None
        return {"model": "kinematic", "lever_arm_m": lever, "crab_angle_rad": crab,
                "from": "config" if given else self.dataset.lateral_source}

    def axes_per_pair(self, per_frame: list[dict[str, Any]]) -> np.ndarray:
        """Each pair's axes pitch for the lift (``output.axes_pitch``): the image's rotations are
        re-expressed in the written poses' axes; a rotation the search found on the BEV is in the
        mounting's axes already (0)."""
        a = config_mod.axes_pitch(self.config, self.dataset_camera)
        return np.array([a if f["rotation"] else 0.0 for f in per_frame[1:]], dtype=float)

    def axes_summary(self, per_frame: list[dict[str, Any]]) -> dict[str, Any]:
        """summary.json's ``axes``: the pitch the written poses' axes have against the image's
        (``output.axes_pitch``), where it came from ("config", or the dataset's ``axes_source``) and
        the pairs it re-expressed (``pairs``: those whose rotation the image measured).
        With 3-D ground truth (camera poses) it adds ``calibration``, the run's axes record as ``egoga
        calibrate axes`` reads it (egoga.calibration.axes_record): over the pairs whose rotation the
        image measured, in the mounting's vehicle axes, sum dtheta² and sum dtheta * (droll_gt - droll)."""
        from egoga import calibration, trajectory

        out: dict[str, Any] = {"pitch_rad": config_mod.axes_pitch(self.config, self.dataset_camera),
                               "from": "config" if self.config["output"]["axes_pitch"] is not None
                               else self.dataset.axes_source,
                               "pairs": sum(1 for f in per_frame[1:] if f["rotation"])}
        G = self.dataset.gt_T_world_cam
        # a textureless pair at rest is no fallback, but its rotation is a share of a span's (_Spans)
        measured = [k for k, f in enumerate(per_frame) if k > 0 and f["rotation"]
                    and not {"fallback", "textureless"} & set(f["flags"])]
        if G is None or not measured:
            return out
        gt_roll = trajectory.kitti_to_vehicle_rotations(G, self.T_vehicle_camera)[np.array(measured) - 1, 2]
        yy, yr = calibration.axes_sums([per_frame[k]["dtheta"] for k in measured],
                                       [per_frame[k]["droll"] for k in measured], gt_roll)
        out["calibration"] = {"pairs": len(measured), "yaw_sq": yy, "yaw_roll": yr,
                              "pitch_rad": yr / yy if yy > 0 else None}
        return out

    # -- evaluation --------------------------------------------------------------------------
    def summarize(self, r: RunResult) -> dict[str, Any]:
        """summary.json: timing, device, flags and, with ground truth, the error statistics."""
        from egoga import formats, metrics, trajectory
        from egoga.evaluation import default_lengths

        pairs = max(r.frames - 1, 0)
        flagged = {name: sum(1 for f in r.per_frame[1:] if name in f["flags"]) for name in
                   ("textureless", "no_overlap", "low_confidence", "implausible", "fallback")}
        s: dict[str, Any] = {
            "egoga_version": __version__,
            "dataset": self.dataset.name,
            "sequence": r.sequence,
            # the camera's position in the reference camera whose poses are written (None: it is the reference)
            "camera_in_reference_m": None if self.dataset.T_reference_camera is None
            else [float(v) for v in np.asarray(self.dataset.T_reference_camera)[:3, 3]],
            # the lens distortion the frames were resampled from onto the pinhole camera run (None: a pinhole)
            "lens": self.dataset.lens,
            "frames": r.frames,
            "pairs": pairs,
            "seconds": r.seconds,
            "wall_seconds": r.wall_seconds,
            "pairs_per_s": pairs / r.seconds if r.seconds > 0 else None,
            "rotation_source": config_mod.rotation_source(self.config, self.dataset_camera),
            "rotation_max_sigma_deg": config_mod.max_sigma_deg(self.config, self.dataset_camera),
            "road_distance": config_mod.road_distance(self.config, self.dataset_camera),
            "normalize_intensity": config_mod.normalize_intensity(self.config, self.dataset_camera),
            "accel_scale": config_mod.accel_scale(self.config, self.dataset_camera),
            "max_accel": config_mod.max_accel(self.config, self.dataset_camera),
            "speed_slack": config_mod.speed_slack(self.config),
            "lateral": self.lateral_summary(),
            "axes": self.axes_summary(r.per_frame),
            "rotation_seconds": r.rotation_seconds,
            "rotation_prior_pairs": sum(1 for f in r.per_frame[1:] if "rotation_prior" in f["flags"]),
            "rotation_spanned_pairs": sum(1 for f in r.per_frame[1:] if f.get("rotation_span", 0) > 1),
            "stationary_pairs": sum(1 for f in r.per_frame[1:] if "stationary" in f["flags"]),
            "speed_scan_pairs": sum(1 for f in r.per_frame[1:] if "speed_scan" in f["flags"]),
            "attitude_free_pairs": sum(1 for f in r.per_frame[1:] if "attitude_free" in f["flags"]),
            "device": r.device,
            "cuda_device": r.cuda_device if r.cuda_device >= 0 else None,
            "device_note": r.device_note or None,
            "lut_size": 0 if self.lut is None else int(len(self.lut.motions)),
            "lut_sources": [] if self.lut is None else list(self.lut.sources),
            # the LUT file's content, when the run read one: a changed file under the same config.json shows
            "lut_file_sha256": _sha256(self.config["lut"]["path"]) if self.config["lut"]["path"] else None,
            # the scene mask's, likewise (camera.scene_mask: the pixels that show the vehicle)
            "scene_mask": self.camera.scene_mask_record(),
            "scene_mask_sha256": (_sha256(self.camera.scene_mask) if isinstance(self.camera.scene_mask, str)
                                  else None),
            "flagged_pairs": flagged,
            "evaluations_per_pair": float(np.mean([f["evaluations"] for f in r.per_frame[1:]])) if pairs else 0.0,
            "generations_per_pair": float(np.mean([f["generations"] for f in r.per_frame[1:]])) if pairs else 0.0,
            "attitude": self.attitude_summary(r.per_frame, r.travel_pitches),
        }
        gt = r.gt_poses
        if gt is not None and pairs > 0:
            gt_m = trajectory.relative_motions(gt)
            s["per_frame_error"] = metrics.motion_errors(r.motions, gt_m)
            s["path_length_m"] = float(metrics.path_length(gt))
            # The run's scale, as `egoga calibrate height` reads it (egoga.calibration.scale_record).
            est_path = float(metrics.path_length(r.poses))
            s["scale"] = {"estimated_path_m": est_path, "gt_path_m": s["path_length_m"],
                          "ratio": est_path / s["path_length_m"] if s["path_length_m"] > 0 else None}
            # in the written poses' frame, so that the devkit on the KITTI file gives these figures
            T_gt = self.in_reference_camera(self.gt_kitti_poses())
            # egoga eval's rule, on the same 3-D path, so that it picks the same lengths for the written files
            lengths = self.segment_lengths or default_lengths([float(metrics.trajectory_distances(T_gt)[-1])])
            s["kitti"] = metrics.kitti_segment_errors(T_gt, self.in_reference_camera(r.T_cam0_cam), lengths=lengths)
            s["ate"] = metrics.ate_se2(r.poses, gt)
            for k, rec in enumerate(r.per_frame[1:]):
                rec["gt_dx"], rec["gt_dy"], rec["gt_dtheta"] = (float(v) for v in gt_m[k])
        return formats.to_jsonable(s)

    def attitude_summary(self, per_frame: list[dict[str, Any]], travel_pitches=()) -> dict[str, Any]:
        """The camera's attitude on the road as the search found it: the nominal mounting the BEVs were
        resampled with, and the absolute pitch and roll (nominal + each searched pair's attitude
        genes; fallback and textureless pairs left out) as median and 5th / 95th percentiles [rad]. ``height_from``
        says where the height came from ("config", or the dataset's ``height_source``). ``pitch_from``
        says where the nominal pitch came from: "config" (``camera.pitch``), or the dataset's
        ``pitch_source`` (KITTI: "other sequences' poses" or "KITTI mounting default"), else "dataset", or the
        frames' read again past the config's vehicle pixels (``config.dataset_camera``).
        ``frames_pitch_rad`` is the camera's pitch as its frames' direction of travel shows it (the median of
        the front end's measured pairs, ``RotationEstimate.travel_pitch``, less the method's bias
        ``KITTI_IMAGE_PITCH_OFFSET``; None under ``egoga.rotation.TRAVEL_MIN_PAIRS`` pairs), over
        ``frames_pitch_pairs``: a check of the nominal pitch, as the KITTI and folder datasets make on their first
        frames.
        One pair pins the absolute pitch weakly (it trades off against the forward motion), so each
        pair's pitch leans towards the seeds' running mean, which starts at the nominal
        (docs/PERFORMANCE.md measures how far). A floor camera (image mode) has no
        attitude genes and reports the nominal."""
        cam = self.camera
        searched = [f for f in per_frame[1:] if not {"fallback", "textureless"} & set(f["flags"])]

        def stats(key: str, nominal: float) -> dict[str, float] | None:
            if not searched:
                return None
            v = nominal + np.array([f[key] for f in searched], dtype=float)
            p5, p50, p95 = np.percentile(v, [5, 50, 95])
            return {"median": float(p50), "p05": float(p5), "p95": float(p95)}

        return {"height_m": cam.height,
                "height_from": "config" if self.config["camera"]["height"] is not None
                else self.dataset.height_source,
                "nominal_pitch_rad": cam.pitch, "nominal_roll_rad": cam.roll,
                "pitch_from": "config" if self.config["camera"]["pitch"] is not None else self.pitch_source,
                "pairs": len(searched), "pitch_rad": stats("pitch", cam.pitch), "roll_rad": stats("roll", cam.roll),
                "frames_pitch_rad": frames_pitch(travel_pitches), "frames_pitch_pairs": len(travel_pitches)}

    # -- output ------------------------------------------------------------------------------
    def in_reference_camera(self, T: np.ndarray) -> np.ndarray:
        """Camera poses T ((N, 3, 4) or (N, 4, 4), KITTI convention) of the camera the run used as the
        poses of the rig's reference camera (``Dataset.T_reference_camera``: KITTI's camera 0), C T C^-1,
        (N, 3, 4); the poses themselves when the camera is the reference."""
        from egoga.trajectory import to_homogeneous

        C = self.dataset.T_reference_camera
        if C is None:
            return np.asarray(T, float)
        return (C @ to_homogeneous(T) @ np.linalg.inv(C))[:, :3, :]

    def write(self, r: RunResult) -> None:
        """Write every result file into ``out_dir``: all of them, or none on failure."""
        from egoga import formats

        seq = r.sequence
        with formats.staged_folder(self.out_dir) as tmp:
            written = self.in_reference_camera(r.T_cam0_cam)
            formats.write_kitti_poses(tmp / f"{seq}_poses_kitti.txt", written)
            formats.write_tum(tmp / f"{seq}_poses_tum.txt", r.timestamps, written)
            formats.write_csv(tmp / f"{seq}_poses.csv", np.arange(r.frames), r.timestamps, r.poses)
            formats.atomic_write_text(tmp / f"{seq}_frames.csv", _frames_csv(r.per_frame))
            formats.atomic_write_text(tmp / "config.json", json.dumps(r.config, indent=2) + "\n")
            if self.plot:
                from egoga import plots

                plots.plot_trajectory(tmp / f"{seq}_trajectory.png", r.poses, r.gt_poses, title=seq)
            # listed in the summary: a later run into this folder replaces exactly these (formats.staged_folder)
            names = formats.write_summary(tmp, r.summary)
        r.out_dir = self.out_dir
        r.files = names


def poses_to_motions(per_frame: list[dict[str, Any]]) -> np.ndarray:
    """(N-1, 3) motions of the frame records (frame 0 has none)."""
    return np.array([[f["dx"], f["dy"], f["dtheta"]] for f in per_frame[1:]], dtype=float).reshape(-1, 3)


def _frame_record(r) -> dict[str, Any]:
    dx, dy, dth = r.motion
    x, y, yaw = r.pose
    cost = r.cost if r.cost < _core.INVALID_COST else math.nan
    return {"frame": r.index, "timestamp": r.timestamp, "dx": dx, "dy": dy, "dtheta": dth, "x": x, "y": y,
            "yaw": yaw, "cost": cost, "overlap": r.overlap, "generations": r.generations,
            "evaluations": r.evaluations, "texture_std": r.texture_std, "confidence": r.confidence,
            "pitch": r.pitch, "roll": r.roll, "dpitch": r.dpitch, "droll": r.droll, "accel": r.accel,
            "corridor_kappa": r.corridor_kappa,
            "flags": flag_names(r.flags)}


FRAME_COLUMNS = ("frame", "timestamp", "dx", "dy", "dtheta", "x", "y", "yaw", "cost", "overlap", "generations",
                 "evaluations", "texture_std", "confidence", "pitch", "roll", "dpitch", "droll", "accel",
                 "corridor_kappa", "rotation", "rotation_span", "road_distance", "flags",
                 "gt_dx", "gt_dy", "gt_dtheta")


def _frames_csv(per_frame: list[dict[str, Any]]) -> str:
    lines = [",".join(FRAME_COLUMNS)]
    for f in per_frame:
        row = []
        for c in FRAME_COLUMNS:
            v = f.get(c, "")
            if c == "flags":
                v = "|".join(v)
            elif isinstance(v, float):
                v = repr(v)
            row.append(str(v))
        lines.append(",".join(row))
    return "\n".join(lines) + "\n"


__all__ = ["OdometryPipeline", "RunResult", "EgogaError", "flag_names"]
