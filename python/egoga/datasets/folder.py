"""A plain folder of images plus a calibration file (for users' own logs)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from egoga.datasets import _io
from egoga.datasets.base import CameraSpec, Dataset, Frame, read_scene_mask, sequence_id
from egoga.datasets.kitti import FRAMES_PITCH_PAIRS, camera_pitch_seen
from egoga.datasets.lens import COEFFICIENT_COUNTS, Undistortion
from egoga.errors import CalibrationError, ConfigError, PosesError

#: The calibration keys the folder dataset reads, ...
CALIB_KEYS = ("P0", "K", "D", "camera_height", "pitch", "roll", "bev_mode", "floor_res", "lever_arm", "crab_angle",
              "bit_depth", "vehicle_rows", "scene_mask")
#: ... and those of a KITTI odometry calib.txt it passes over (the other cameras, the laser scanner).
KITTI_CALIB_KEYS = ("P1", "P2", "P3", "Tr", "Tr_velo_to_cam", "Tr_imu_to_velo", "R0_rect")


def _check_keys(path: Path, calib: dict) -> None:
    """A key near one it reads is a misspelling (``camera_heigth: 1.2`` left the height at 1.65 m with no
    word): a CalibrationError naming it. Any other key it does not read is named in a warning."""
    import difflib
    import warnings

    unread = [k for k in calib if k not in CALIB_KEYS + KITTI_CALIB_KEYS]
    for key in unread:
        near = difflib.get_close_matches(key, CALIB_KEYS, n=1, cutoff=0.75)
        if near:
            raise CalibrationError(path, f"unknown key {key!r}: did you mean {near[0]!r}? (the keys read: "
                                         f"{', '.join(CALIB_KEYS)})")
    if unread:
        warnings.warn(f"{path}: keys not read, ignored: {', '.join(unread)} (the keys read: {', '.join(CALIB_KEYS)})",
                      UserWarning, stacklevel=3)


class FolderDataset(Dataset):
    """Images of one folder in name order, with ``calib.txt`` beside them (or ``calib=PATH``).

    The calibration file holds ``key: numbers`` lines: ``P0:`` (3x4 projection, KITTI style) or
    ``K:`` (3x3 intrinsics, row-major), and optionally ``camera_height:`` [m], ``pitch:`` [rad,
    positive down], ``roll:`` [rad], ``D:`` (the lens's distortion coefficients, OpenCV's k1 k2 p1 p2 [k3 ...]:
    each frame is resampled onto a pinhole camera first, :class:`egoga.datasets.lens.Undistortion`),
    ``bev_mode: project|image``, ``floor_res:`` [m/px, image mode], the vehicle itself in view (a bonnet):
    ``vehicle_rows:`` (the rows at the image's bottom that show it) and ``scene_mask:`` (an image file beside
    the calibration, of the frames' size, black where a pixel shows the vehicle; on the raw frames where ``D:``
    resamples them), which nothing reads, the frames' own pitch included, and
    the vehicle's ``lever_arm:`` [m, the rear axle's distance behind the point below the camera] and
    ``crab_angle:`` [rad], with which each pair's lateral motion follows from its forward motion and
    turn (``odometry.lateral``; without them it is searched), and ``bit_depth:`` for 16-bit images (else
    sampled from the frames, :func:`egoga.datasets._io.frame_bits`). Names sort with their numbers as
    numbers (names that are all decimal numbers, timestamps, by their value).
    Timestamps come from ``times.txt`` (one line per image, seconds) when present, else ``index / fps``.
    Ground truth: an optional KITTI pose file ``poses.txt`` beside the images (``poses=PATH``), one
    line per image. Either file must hold one line per image of the folder, ``max_frames`` or not (a
    missing image would shift every later frame onto another's line); ``max_frames`` reads the first.
    The sequence is named ``sequence``, else after the folder.
    """

    name = "folder"

    def __init__(self, root=None, sequence: str | None = None, calib=None, fps: float = 10.0,
                 poses=None, max_frames=None):
        if root is None:
            raise ConfigError("the folder dataset needs --root (a folder of images)")
        self.root = Path(root)
        # resolved: "-r ." names the run after the folder it is in, not ""
        self.sequence = sequence_id(sequence or self.root.resolve().name)
        all_files = _io.list_images(self.root)
        self.files = _io.first_frames(all_files, max_frames)
        calib_path = Path(calib) if calib is not None else self.root / "calib.txt"
        c = _io.parse_calib(calib_path)
        _check_keys(calib_path, c)
        fx, fy, cx, cy = _io.intrinsics_from_calib(calib_path, c)
        mode = c.get("bev_mode", ["project"])
        if len(mode) != 1 or mode[0] not in ("project", "image"):
            raise CalibrationError(calib_path, "bev_mode must be 'project' or 'image'")
        width, height = _io.image_size(self.files[0])
        self.undistortion = None
        if "D" in c:  # a lens that is no pinhole: its frames resampled onto one, whose intrinsics egoga uses
            D = c["D"]
            if len(D) not in COEFFICIENT_COUNTS:
                raise CalibrationError(calib_path, f"D must hold {', '.join(map(str, COEFFICIENT_COUNTS))} numbers "
                                                   f"(OpenCV's distortion coefficients k1 k2 p1 p2 [k3 ...]), got "
                                                   f"{len(D)}")
            if any(v != 0.0 for v in D):
                try:
                    self.undistortion = Undistortion(fx, fy, cx, cy, D, (width, height))
                except ConfigError as e:
                    raise CalibrationError(calib_path, str(e)) from None
                self.lens = {"D": [float(v) for v in D], "fx": fx, "fy": fy, "cx": cx, "cy": cy}
                u = self.undistortion
                fx, fy, cx, cy = u.fx, u.fy, u.cx, u.cy
        self.bits = _io.frame_bits(all_files, calib_path, c)
        self.clip_bits = "bit_depth" in c  # a depth the calibration sets clips; a sampled one raises
        rows = _io.scalar(calib_path, c, "vehicle_rows", 0.0)  # a bonnet in view (its range: CameraSpec's)
        if not rows.is_integer():
            raise CalibrationError(calib_path, f"vehicle_rows must be a whole number of rows, got {rows:g}")
        mask = None
        if "scene_mask" in c:  # the vehicle anywhere in view: a file beside the calibration, on the raw frames
            name = c["scene_mask"][0]
            if not name:
                raise CalibrationError(calib_path, "scene_mask: names no file (an image of the frames' size, black "
                                                   "where the vehicle is)")
            try:
                mask = read_scene_mask(calib_path.parent / name, width, height)
            except ConfigError as e:
                raise CalibrationError(calib_path, str(e)) from None
            if self.undistortion is not None:  # onto the pinhole the frames are resampled onto
                mask = self.undistortion.scene_mask(mask)
            else:
                mask = str(calib_path.parent / name)
        try:  # a value the camera cannot take (camera_height: -1) is the calibration file's
            self.camera = CameraSpec(
                width=width, height_px=height, fx=fx, fy=fy, cx=cx, cy=cy,
                height=_io.scalar(calib_path, c, "camera_height", 1.65),
                pitch=_io.scalar(calib_path, c, "pitch", 0.0),  # checked against the frames below
                roll=_io.scalar(calib_path, c, "roll", 0.0),
                bev_mode=mode[0],
                floor_res=_io.scalar(calib_path, c, "floor_res", 0.0),
                vehicle_rows=int(rows),
                scene_mask=mask,
            )
        except ConfigError as e:
            raise CalibrationError(calib_path, str(e)) from None
        if "crab_angle" in c and "lever_arm" not in c:
            raise CalibrationError(calib_path, "crab_angle needs lever_arm (the vehicle's lateral kinematics)")
        if "lever_arm" in c:
            lever = _io.scalar(calib_path, c, "lever_arm", 0.0)
            crab = _io.scalar(calib_path, c, "crab_angle", 0.0)
            if not (abs(lever) <= 10.0 and abs(crab) <= 0.1):
                raise CalibrationError(calib_path, "lever_arm must be within +-10 m and crab_angle within +-0.1 rad")
            self.camera = replace(self.camera, lever_arm=lever, crab_angle=crab)
            self.lateral_source = str(calib_path)
        if "camera_height" not in c:  # the scale of every motion, which one camera cannot see
            import warnings

            warnings.warn(f"{calib_path} has no camera_height: line: {self.camera.height} m is assumed, and every "
                          "motion scales with it; set camera_height: [m]", UserWarning, stacklevel=2)
            self.height_source = "default (no camera_height: given)"
        else:
            self.height_source = str(calib_path)
        self._pitch_from_frames = mode[0] == "project" and "pitch" not in c  # pitch_past reads it again
        if mode[0] == "project":  # a road camera: its pitch as its own frames show it
            pitch, self.pitch_source = self._frames_pitch(calib_path, "pitch" in c)
            self.camera = replace(self.camera, pitch=pitch)
        n = len(self.files)
        times_path = self.root / "times.txt"
        if times_path.is_file():
            self.timestamps = _io.first_timestamps(times_path, len(all_files), "folder", exact=True)[:n]
        else:
            if not fps > 0:
                raise ConfigError("fps must be positive")
            import warnings

            warnings.warn(f"{self.root} has no times.txt: its frames are taken {1.0 / fps:g} s apart (fps {fps:g}); "
                          "the speeds, the speed gate and the LUT's scaling follow the interval: add times.txt "
                          "(seconds, one line per image) for a camera at another rate", UserWarning, stacklevel=2)
            self.timestamps = np.arange(n, dtype=float) / float(fps)
        poses_path = Path(poses) if poses is not None else self.root / "poses.txt"
        if poses_path.is_file():
            self.gt_T_world_cam = _io.first_poses(poses_path, len(all_files), "folder", exact=True)[:n]
        elif poses is not None:
            raise PosesError(poses_path, "pose file not found")

    #: The frames' pitch is measured over this many first pairs (``datasets.kitti.frames_pitch_seen``).
    PITCH_PAIRS = FRAMES_PITCH_PAIRS

    def _frames_pitch(self, calib_path: Path, given: bool) -> tuple[float, str]:
        """(pitch, its source) of a road camera: the calibration's ``pitch:``, with a warning where the frames'
        own direction of travel puts the camera more than ``KITTI_PITCH_CHECK_TOL`` away (a pitch in degrees, of
        the wrong sign, or of another mounting: the synthetic road read at 0.35 rad for its 0.02 gave 104 %
        t_err). Without one, the frames' (less the method's own bias, ``KITTI_IMAGE_PITCH_OFFSET``: -0.005 rad
        on the synthetic road too), else a level camera, each with a warning. A level camera had been taken
        without a word."""
        import warnings

        from egoga.datasets.kitti import KITTI_PITCH_CHECK_TOL

        frames = (self._image(i) for i in range(min(len(self.files), self.PITCH_PAIRS + 1)))
        est = camera_pitch_seen(frames, self.camera, self.PITCH_PAIRS)
        seen = None if est is None else est[0]
        if given:
            pitch = self.camera.pitch
            if seen is not None and abs(seen - pitch) > KITTI_PITCH_CHECK_TOL:
                warnings.warn(f"{calib_path}: pitch {pitch:g} rad, but the frames' own direction of travel puts the "
                              f"camera at {seen:.4f} rad ({seen - pitch:+.4f}, {est[1]} pairs): check it (radians, "
                              "positive down); without pitch: the frames' is used", UserWarning, stacklevel=3)
            return pitch, str(calib_path)
        if seen is None:
            warnings.warn(f"{calib_path} has no pitch: line, and too few of the first frames move to measure it "
                          "from: a level camera (pitch 0) is assumed; set pitch: [rad, positive down] or camera.pitch",
                          UserWarning, stacklevel=3)
        else:
            warnings.warn(f"{calib_path} has no pitch: line: the frames' own direction of travel puts the camera at "
                          f"{seen:.4f} rad ({est[1]} pairs); pitch: [rad, positive down] or camera.pitch overrides it",
                          UserWarning, stacklevel=3)
        return self._read_pitch(est)

    @staticmethod
    def _read_pitch(est: tuple[float, int] | None) -> tuple[float, str]:
        """(pitch, source) of a folder without ``pitch:`` from its frames' ``est`` (``camera_pitch_seen``): theirs,
        else a level camera."""
        if est is None:
            return 0.0, "level camera (no pitch: given, too little motion to measure it)"
        return est[0], f"the frames' direction of travel ({est[1]} pairs)"

    def pitch_past(self, images, camera: CameraSpec) -> tuple[float, str] | None:
        """``(pitch, source)`` of a folder without ``pitch:`` as the frames ``images`` show it past ``camera``'s
        vehicle pixels (a config's, ``config.dataset_camera``), a level camera where too few move; None where the
        calibration gives the pitch (or the camera looks down at a floor)."""
        if not self._pitch_from_frames:
            return None
        return self._read_pitch(camera_pitch_seen(images, camera, self.PITCH_PAIRS))

    def _image(self, index: int) -> np.ndarray:
        img = _io.load_gray(self.files[index], (self.camera.width, self.camera.height_px), self.bits, self.clip_bits)
        return self.undistortion(img) if self.undistortion is not None else img

    def __getitem__(self, index: int) -> Frame:
        return Frame(image=self._image(index), timestamp=float(self.timestamps[index]), path=str(self.files[index]))
