"""KITTI odometry layout: ROOT/sequences/NN/{image_0/*.png, calib.txt, times.txt}, ROOT/poses/NN.txt."""

from __future__ import annotations

import functools
from dataclasses import replace
from pathlib import Path

import numpy as np

from egoga.datasets import _io
from egoga.datasets.base import CameraSpec, Dataset, Frame, LutSource, sequence_id
from egoga.errors import CalibrationError, ConfigError, DataError, PosesError

#: KITTI's camera height above the road [m] (the recording platform's documentation). A run uses the
#: effective height calibrated on egoga's runs of the other sequences instead
#: (:func:`egoga.calibration.kitti_height`), this one only when there are none.
KITTI_CAMERA_HEIGHT = 1.65
#: Frame interval when times.txt is absent [s] (KITTI records at 10 Hz).
KITTI_DT = 0.1
#: KITTI's mounting pitch [rad, down positive] when ROOT/poses holds no other sequence to estimate it
#: from (:func:`estimate_pitch`): the median direction of travel in the camera frame over the
#: ground truth of sequences 00-10 (0.01871; leave-one-out medians 0.0183-0.0190). A level camera
#: (pitch 0) instead costs 01 and 06 of the shared subsets 8.7 and 4.0 % t_err against 3.1 and 1.3.
KITTI_MOUNTING_PITCH = 0.0187
#: How much lower the images' own direction of travel (:func:`egoga.rotation.direction_of_travel_pitch`,
#: first 60 pairs) reads than the pitch from the other sequences' poses: the mean of -0.0090, -0.0090,
#: -0.0004, -0.0088 rad on the shared subsets 00, 01, 06, 07 [rad]. (Against each subset's own ground
#: truth over the same pairs: -0.0108, -0.0053, -0.0032, -0.0010.)
KITTI_IMAGE_PITCH_OFFSET = -0.0068
#: The images overrule the other sequences' pitch when the two disagree by more than this, once
#: KITTI_IMAGE_PITCH_OFFSET is taken off [rad]: 1.8 times the largest disagreement on the shared
#: subsets (0.0064), and half of sequence 03's mounting (its own direction of travel, -0.0069, is
#: 0.026 rad from the other sequences' median), whose run would otherwise start 1.5 deg off.
KITTI_PITCH_CHECK_TOL = 0.012
#: KITTI's car when ROOT/poses holds no other sequence to fit it from (:func:`estimate_lateral`): the
#: lever arm [m] and crab angle [rad] of the lateral kinematics, fitted on the ground truth of 00-10
#: together (leave-one-out fits: 0.85-0.87 m, 0.0006-0.0016 rad).
KITTI_LEVER_ARM = 0.855
KITTI_CRAB_ANGLE = 0.0007


def full_times(root: Path, poses_file: Path) -> Path | None:
    """The timestamps of a whole pose file: ROOT/times/NN.txt, else ROOT/sequences/NN/times.txt when it
    covers every pose (a sequence folder holding only the first frames has a shorter one)."""
    from egoga.formats import read_times

    # Count the poses without parsing them: motions_from_kitti reads (and checks) the file next.
    with open(poses_file, encoding="utf-8", errors="replace") as fh:
        n_poses = sum(1 for line in fh if line.strip())
    for cand in (root / "times" / poses_file.name, root / "sequences" / poses_file.stem / "times.txt"):
        if cand.is_file() and len(read_times(cand)) == n_poses:
            return cand
    return None


def estimate_pitch(poses_dir: Path, sequence: str | None, min_step: float = 0.5) -> float | None:
    """Mounting pitch of the camera relative to the road, from the *other* sequences' ground truth.

    KITTI's calib.txt holds no mounting. The vehicle drives along the road, so the direction of
    travel in the camera frame, atan2(-t_y, t_z) of each relative camera motion longer than
    ``min_step`` metres, is the camera's downward pitch plus the road's local slope change; its median
    over every other pose file (the same leave-one-out as the LUT) is the pitch (about 0.019 rad,
    1.1 deg, on KITTI). Returns None when no other pose file exists (or none holds such a step).
    """
    poses = _other_poses(Path(poses_dir), sequence)
    return None if poses is None else travel_pitch(list(poses), min_step)


def _other_poses(poses_dir: Path, sequence: str | None) -> tuple | None:
    """The camera poses (each (N, 4, 4)) of every pose file under ``poses_dir`` but ``sequence``'s, for
    the pitch and the lateral kinematics; None when there is none. Each file is read once per process
    while it stays unchanged (size and modification time)."""
    from egoga import lut

    try:
        files = lut.leave_one_out_sources(poses_dir, sequence)
    except PosesError:
        return None
    return tuple(_read_poses(str(f), f.stat().st_mtime_ns, f.stat().st_size) for f in files)


@functools.lru_cache(maxsize=32)
def _read_poses(path: str, mtime_ns: int, size: int) -> np.ndarray:
    from egoga.formats import read_kitti_poses
    from egoga.trajectory import to_homogeneous

    T = to_homogeneous(read_kitti_poses(path))
    T.setflags(write=False)  # shared by every caller of the cache
    return T


def travel_pitch(poses: list, min_step: float = 0.5) -> float | None:
    """The median direction of travel in the camera frame, atan2(-t_y, t_z), over the relative motions
    longer than ``min_step`` metres of KITTI camera pose arrays (each (N, 4, 4)); None when none is."""
    from egoga.trajectory import invert_se3

    angles = []
    for T in poses:
        t = (invert_se3(T[:-1]) @ T[1:])[:, :3, 3]
        keep = t[:, 2] > min_step
        angles.append(np.arctan2(-t[keep, 1], t[keep, 2]))
    angles = np.concatenate(angles) if angles else np.zeros(0)
    return float(np.median(angles)) if len(angles) else None


#: Least turning (sum of dtheta² over the moving pairs [rad²]) that pins the lever arm: it enters each
#: pair's lateral motion as L sin t, so its standard error is a pair's lateral noise over the root of this
#: sum; at 0.01 (a right-angle turn over 25 pairs) and KITTI's 2-3 mm a pair, 0.03 m. A nearly straight
#: drive (0.0001) fitted 6.3 m. As egoga.calibration.MIN_YAW_SQ pins the axes' pitch.
MIN_LATERAL_YAW_SQ = 0.01


def moving_pairs(motions: np.ndarray, min_step: float = 0.05) -> np.ndarray:
    """The planar motions (N, 3) of more than ``min_step`` metres forward: those :func:`fit_lateral` fits
    (a stop's lateral motion is the ground truth's noise)."""
    m = np.asarray(motions, dtype=float).reshape(-1, 3)
    return m[m[:, 0] > min_step]


def fit_lateral(motions: np.ndarray, min_step: float = 0.05,
                min_yaw_sq: float = MIN_LATERAL_YAW_SQ) -> tuple[float, float] | None:
    """Least-squares lever arm [m] and crab angle [rad] of planar vehicle motions (N, 3).

    The model is the core's ``kinematic_dy``: ``dy = (dx + L (1 - cos t)) tan(t / 2) + L sin t + c dx``
    for a turn ``t``, linear in the lever arm ``L`` and the crab angle ``c``. Pairs of under
    ``min_step`` metres forward (stops) are left out (:func:`moving_pairs`). None when fewer than 10
    pairs remain or they turn too little to pin the lever arm (sum of t² under ``min_yaw_sq``).
    """
    dx, dy, t = moving_pairs(motions, min_step).T
    if len(dx) < 10 or float(np.sum(t * t)) < min_yaw_sq:
        return None
    A = np.column_stack([(1.0 - np.cos(t)) * np.tan(t / 2) + np.sin(t), dx])
    b = dy - dx * np.tan(t / 2)
    if np.linalg.matrix_rank(A) < 2:
        return None
    (lever, crab), *_ = np.linalg.lstsq(A, b, rcond=None)
    return float(lever), float(crab)


def estimate_lateral(poses_dir: Path, sequence: str | None, T_vehicle_camera: np.ndarray) -> tuple[float, float, str]:
    """Lever arm [m], crab angle [rad] and their source for a run of ``sequence``.

    A car does not slide sideways: the lateral motion of the point below KITTI's camera follows from
    its forward motion and turn (:func:`fit_lateral`; residual 2-3 mm a pair on the ground truth of the
    shared subsets 01, 06 and 07, against 6-16 mm for the searched lateral motion). Fitted on the
    *other* sequences' poses through the mounting ``T_vehicle_camera`` (the same leave-one-out as
    the LUT and the pitch), else :data:`KITTI_LEVER_ARM` and :data:`KITTI_CRAB_ANGLE`.
    """
    from egoga.trajectory import kitti_to_vehicle_motions

    poses = _other_poses(Path(poses_dir), sequence)
    fit = None
    if poses:
        fit = fit_lateral(np.concatenate([kitti_to_vehicle_motions(T, T_vehicle_camera) for T in poses]))
    if fit is None:
        return KITTI_LEVER_ARM, KITTI_CRAB_ANGLE, "KITTI fit of 00-10"
    return fit[0], fit[1], "other sequences' poses"


def mounting_pitch(poses_dir: Path, sequence: str | None) -> tuple[float, str]:
    """The camera pitch a run of ``sequence`` uses and where it came from: :func:`estimate_pitch` over
    the other pose files ("other sequences' poses"), else :data:`KITTI_MOUNTING_PITCH` with a warning
    ("KITTI mounting default")."""
    pitch = estimate_pitch(poses_dir, sequence)
    if pitch is not None:
        return pitch, "other sequences' poses"
    import warnings

    warnings.warn(f"{poses_dir} holds no other sequence's poses to estimate the camera pitch from: using "
                  f"KITTI's mounting pitch {KITTI_MOUNTING_PITCH} rad (set camera.pitch to override)", stacklevel=3)
    return KITTI_MOUNTING_PITCH, "KITTI mounting default"


#: A road camera's pitch is read from its frames' first this many pairs (a KITTI sequence's check, a folder's
#: pitch, the Estimator's check).
FRAMES_PITCH_PAIRS = 60


def frames_pitch_seen(images, K, max_pairs: int = FRAMES_PITCH_PAIRS,
                      scene: np.ndarray | None = None) -> tuple[float, int] | None:
    """``(pitch, pairs)``: the camera's mounting pitch as the frames ``images`` (an iterable of 8-bit frames)
    show it, :func:`egoga.rotation.direction_of_travel_pitch` over at most ``max_pairs`` pairs less the
    method's own bias :data:`KITTI_IMAGE_PITCH_OFFSET`, and the pairs it used; `scene`: the camera's scene
    pixels (``CameraSpec.scene_pixels``: no track on the vehicle's own). None where too few pairs move,
    or a frame does not decode (the run reports that frame when it reaches it)."""
    from egoga.rotation import direction_of_travel_pitch

    try:
        est = direction_of_travel_pitch(images, np.asarray(K, float).reshape(3, 3), max_pairs=max_pairs, scene=scene)
    except DataError:
        return None
    return None if est is None else (est[0] - KITTI_IMAGE_PITCH_OFFSET, est[1])


def camera_pitch_seen(images, camera: CameraSpec, max_pairs: int = FRAMES_PITCH_PAIRS) -> tuple[float, int] | None:
    """:func:`frames_pitch_seen` of ``camera`` (its intrinsics, no track on its vehicle pixels), the frames' own
    warnings (16-bit clipping) left to the run, which reads them again."""
    import warnings

    K = [[camera.fx, 0.0, camera.cx], [0.0, camera.fy, camera.cy], [0.0, 0.0, 1.0]]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return frames_pitch_seen(images, K, max_pairs=max_pairs, scene=camera.scene_pixels())


@functools.lru_cache(maxsize=32)
def _image_pitch(files: tuple[str, ...], K: tuple[float, ...], bits: int, clip: bool) -> tuple[float, int] | None:
    def frames():
        size = _io.image_size(files[0])
        for f in files:
            yield _io.load_gray(f, size, bits, clip)

    return frames_pitch_seen(frames(), K, max_pairs=len(files) - 1)


def checked_pitch(pitch: float, source: str, files: list, fx: float, fy: float, cx: float, cy: float,
                  max_pairs: int = FRAMES_PITCH_PAIRS, bits: int = 8, clip: bool = True) -> tuple[float, str]:
    """``(pitch, source)``, unless the sequence's own frames say the camera is mounted otherwise.

    The frames' direction of travel (:func:`egoga.rotation.direction_of_travel_pitch` over the first
    ``max_pairs`` pairs), less :data:`KITTI_IMAGE_PITCH_OFFSET`, replaces ``pitch`` with a warning when
    the two differ by more than :data:`KITTI_PITCH_CHECK_TOL`: a camera on another rig (sequence 03) or
    a mounting changed. Within the tolerance, and when too few pairs move, ``pitch`` stands. ``bits``:
    the frames' bit depth (:func:`egoga.datasets._io.frame_bits`), ``clip`` whether brighter frames clip
    (:func:`egoga.datasets._io.load_gray`)."""
    K = (fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0)
    return pitch_checked_by(_image_pitch(tuple(str(f) for f in files[: max_pairs + 1]), K, bits, clip), pitch, source)


def pitch_checked_by(est: tuple[float, int] | None, pitch: float, source: str) -> tuple[float, str]:
    """``(pitch, source)`` as :func:`checked_pitch` decides it, given the frames' own ``est`` (``(pitch, pairs)``
    of :func:`frames_pitch_seen`, or None): the frames' where they lie more than :data:`KITTI_PITCH_CHECK_TOL`
    away (warned), else ``pitch``."""
    if est is None:
        return pitch, source
    seen = est[0]
    if abs(seen - pitch) <= KITTI_PITCH_CHECK_TOL:
        return pitch, source
    import warnings

    warnings.warn(f"the frames' own direction of travel puts the camera pitch at {seen:.4f} rad, {seen - pitch:+.4f} "
                  f"from the {source} ({pitch:.4f}): using the frames' (set camera.pitch to override)",
                  stacklevel=4)
    return seen, f"the frames' direction of travel ({est[1]} pairs; the {source} gave {pitch:.4f})"


class KittiDataset(Dataset):
    """One KITTI odometry sequence (left grayscale camera ``image_0`` by default).

    ``camera`` names another of the sequence's image folders (``image_2``: the left colour camera,
    read as grey). The pose files hold camera 0's poses; for another camera its projection's
    translation (P1-P3) gives its pose in camera 0 (``T_reference_camera``), the ground truth is
    turned into this camera's, and the pipeline writes camera 0's poses again, as the devkit reads
    them.

    Ground truth is read from ``ROOT/poses/NN.txt`` when present: it must hold at least one pose
    per frame. Only the first N poses are used when the image folder holds the first N frames.
    The camera's height is the effective height calibrated on egoga's runs of the *other*
    sequences (:func:`egoga.calibration.kitti_height`, about 1.665 m against the documented 1.65 m)
    unless given (``height=`` or the config's ``camera.height``); ``height_source`` says which. Its
    pitch is estimated from the other sequences' poses (:func:`estimate_pitch`) unless given
    (``pitch=`` or the config's ``camera.pitch``), and is :data:`KITTI_MOUNTING_PITCH` (with a warning)
    when ROOT/poses holds no other sequence. Either is checked against the sequence's own frames
    (:func:`checked_pitch`), which overrule it when they put the camera more than 0.012 rad away (a
    camera on another rig: sequence 03); ``check_pitch=False`` skips that. ``pitch_source`` says which.
    """

    name = "kitti"

    def __init__(self, root=None, sequence: str | None = None, camera: str = "image_0", max_frames=None,
                 pitch: float | str = "auto", height: float | str = "auto", check_pitch: bool = True):
        if root is None:
            raise ConfigError("the kitti dataset needs --root (the folder holding sequences/ and poses/)")
        if sequence is None:
            raise ConfigError("the kitti dataset needs --sequence (e.g. 00)")
        self.root = Path(root)
        self.sequence = sequence_id(sequence)
        seq_dir = self.root / "sequences" / self.sequence
        if not seq_dir.is_dir():
            raise DataError(seq_dir, "sequence folder not found")
        all_files = _io.list_images(seq_dir / camera)
        self.files = _io.first_frames(all_files, max_frames)
        calib_path = seq_dir / "calib.txt"
        calib = _io.parse_calib(calib_path)
        key = "P" + camera.split("_")[-1]
        if key != "P0" and key not in calib:  # K alone would read it as camera 0, where the poses are
            raise CalibrationError(calib_path, f"no {key} (3x4 projection) for {camera}: its pose in camera 0, "
                                               f"whose frame the pose files are in, is not known")
        fx, fy, cx, cy = _io.intrinsics_from_calib(calib_path, calib, key)
        offset = _io.camera_offset(calib_path, calib, key) - _io.camera_offset(calib_path, calib, "P0")
        if np.any(offset != 0.0):  # camera 1-3: 0.06 m (colour) or 0.54 m (right) off camera 0
            self.T_reference_camera = np.eye(4)
            self.T_reference_camera[:3, 3] = -offset
        width, height_px = _io.image_size(self.files[0])
        self.bits = _io.frame_bits(all_files, calib_path, calib)
        self.clip_bits = "bit_depth" in calib  # a depth the calibration sets clips; a sampled one raises
        self.frame_numbers = _io.frame_numbers(self.files)
        self.pitch_source = "given"
        self._unchecked_pitch = None  # (pitch, source) before the frames' check: pitch_past checks it again
        if pitch == "auto":
            pitch, self.pitch_source = mounting_pitch(self.root / "poses", self.sequence)
            if check_pitch:
                self._unchecked_pitch = (pitch, self.pitch_source)
                pitch, self.pitch_source = checked_pitch(pitch, self.pitch_source, self.files, fx, fy, cx, cy,
                                                         bits=self.bits, clip=self.clip_bits)
        self.height_source = "given"
        if height == "auto":
            from egoga.calibration import kitti_height

            height, self.height_source = kitti_height(self.sequence)
        self.camera = CameraSpec(width=width, height_px=height_px, fx=fx, fy=fy, cx=cx, cy=cy,
                                 height=float(height), pitch=float(pitch))
        from egoga.config import T_vehicle_camera

        lever, crab, self.lateral_source = estimate_lateral(self.root / "poses", self.sequence,
                                                            self.vehicle_from_reference(T_vehicle_camera(self.camera)))
        from egoga.calibration import kitti_axes_pitch

        axes, self.axes_source = kitti_axes_pitch(self.sequence)
        self.camera = replace(self.camera, lever_arm=lever, crab_angle=crab, axes_pitch=axes)
        n = len(self.files)
        times_path = seq_dir / "times.txt"
        if times_path.is_file():
            self.timestamps = _io.first_timestamps(times_path, n, "sequence", self.frame_numbers)
        else:
            self.timestamps = self.frame_numbers.astype(float) * KITTI_DT
        poses_path = self.root / "poses" / f"{self.sequence}.txt"
        self.poses_path = poses_path if poses_path.is_file() else None
        if self.poses_path is not None:
            gt = _io.first_poses(poses_path, n, "sequence", self.frame_numbers)
            if self.T_reference_camera is not None:  # camera 0's poses as this camera's: C^-1 G C
                from egoga.trajectory import to_homogeneous

                C = self.T_reference_camera
                gt = (np.linalg.inv(C) @ to_homogeneous(gt) @ C)[:, :3, :]
            self.gt_T_world_cam = gt

    def vehicle_from_reference(self, T_vehicle_camera: np.ndarray) -> np.ndarray:
        """The mounting of the reference camera (camera 0, whose frame the pose files are in) in this
        run's vehicle frame, from this camera's ``T_vehicle_camera``."""
        if self.T_reference_camera is None:
            return np.asarray(T_vehicle_camera)
        return np.asarray(T_vehicle_camera) @ np.linalg.inv(self.T_reference_camera)

    def __getitem__(self, index: int) -> Frame:
        path = self.files[index]
        img = _io.load_gray(path, (self.camera.width, self.camera.height_px), self.bits, self.clip_bits)
        return Frame(image=img, timestamp=float(self.timestamps[index]), path=str(path))

    def pitch_past(self, images, camera: CameraSpec) -> tuple[float, str] | None:
        """``(pitch, source)``: the other sequences' pitch checked again against the frames ``images`` as they show
        it past ``camera``'s vehicle pixels (a config's, ``config.dataset_camera``; :func:`pitch_checked_by`); None
        where the pitch was given or not checked."""
        if self._unchecked_pitch is None:
            return None
        return pitch_checked_by(camera_pitch_seen(images, camera), *self._unchecked_pitch)

    def lut_source(self, T_vehicle_camera: np.ndarray) -> LutSource | None:
        """Leave-one-sequence-out: motions of every other pose file under ROOT/poses
        (:func:`leave_one_out_lut_source`)."""
        return leave_one_out_lut_source(self.root, self.sequence, self.vehicle_from_reference(T_vehicle_camera))


def leave_one_out_lut_source(root: Path, sequence: str, T_vehicle_camera: np.ndarray) -> LutSource | None:
    """The motions of every pose file under ROOT/poses but ``sequence``'s, through the mounting
    ``T_vehicle_camera``, each with its own frame intervals.

    None when ROOT/poses holds no other sequence's poses, as for a tree of one sequence (the
    pipeline then takes the built-in road motions, with a warning: ``lut.road_motions``); a
    malformed pose file is still an error.
    """
    from egoga import lut

    root = Path(root)
    try:
        files = lut.leave_one_out_sources(root / "poses", sequence)
    except PosesError:
        return None
    motions, dts, names = [], [], []
    for f in files:
        m, dt = lut.motions_from_kitti(f, full_times(root, f), T_vehicle_camera)
        motions.append(m)
        dts.append(dt)
        names.append(str(f))
    return LutSource(motions=np.concatenate(motions), dt=np.concatenate(dts), sources=names)
