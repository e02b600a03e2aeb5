"""What a dataset is: a length, frames by index, a camera, optional ground truth."""

from __future__ import annotations

import functools
import math
import os
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from egoga._values import plain
from egoga.errors import ConfigError

#: The largest |pitch| of a camera [rad]: a road camera's few degrees down to a floor camera's straight
#: down (pi / 2, to the 1e-5 that CameraConfig::check allows).
MAX_CAMERA_PITCH = 1.5708
#: The largest |roll| of a camera [rad] (CameraConfig::check).
MAX_CAMERA_ROLL = 0.8

#: Each CameraSpec field's rule: (kind, the values it takes, as its error states them). "int": an
#: integer; "number": a finite int or float, kept as a float; a trailing "?" allows None.
_CAMERA_RULES = {
    "width": ("int", lambda v: v >= 2, "an integer of at least 2 [px]"),
    "height_px": ("int", lambda v: v >= 2, "an integer of at least 2 [px]"),
    "fx": ("number", lambda v: v > 0, "a finite number > 0 [px]"),
    "fy": ("number", lambda v: v > 0, "a finite number > 0 [px]"),
    "cx": ("number", None, "a finite number [px]"),
    "cy": ("number", None, "a finite number [px]"),
    "height": ("number", lambda v: v > 0, "a finite number > 0 [m]"),
    "pitch": ("number", lambda v: abs(v) <= MAX_CAMERA_PITCH, "a finite number in [-pi/2, pi/2] [rad, positive down]"),
    "roll": ("number", lambda v: abs(v) <= MAX_CAMERA_ROLL, f"a finite number in [-{MAX_CAMERA_ROLL}, "
                                                             f"{MAX_CAMERA_ROLL}] [rad]"),
    "floor_res": ("number", lambda v: v >= 0, "a finite number >= 0 [m per pixel, 0: height / fx]"),
    "accel_scale": ("number?", None, "a finite number or None [s^2/m]"),
    "lever_arm": ("number?", None, "a finite number or None [m]"),
    "crab_angle": ("number", None, "a finite number [rad]"),
    "axes_pitch": ("number", None, "a finite number [rad]"),
    "max_sigma_deg": ("number?", lambda v: v > 0, "a finite number > 0 or None [deg]"),
    "vehicle_rows": ("int", lambda v: v >= 0, "an integer >= 0 [rows at the image's bottom that show the vehicle]"),
}
BEV_MODES = ("project", "image")


@dataclass(frozen=True)
class CameraSpec:
    """Calibration of a dataset's camera, as read from its files (units: px, m, rad).

    ``height`` is the camera's height above the road and ``pitch`` the downward tilt of its optical
    axis; ``bev_mode`` is ``"project"`` for a forward camera (inverse perspective mapping) or
    ``"image"`` for a camera looking straight down at a floor (the image is the BEV).
    ``accel_scale`` is the forward scale per m/s² of longitudinal acceleration that the mounting
    needs (a sprung car body pitches as it accelerates and brakes: ``odometry.accel_scale``); None
    leaves it to egoga's default for the camera, 0 says the camera does not pitch with the vehicle's
    acceleration (the synthetic road). ``lever_arm`` and ``crab_angle`` are the vehicle's lateral
    kinematics (``odometry.lateral``): the point ``lever_arm`` metres behind the vehicle origin (a car's
    rear axle) moves along the car's axis, turned ``crab_angle`` from the vehicle frame's x axis, so
    each pair's lateral motion follows from its forward motion and turn. None: not known, the lateral
    motion is searched. ``axes_pitch`` is the pitch of the ground truth's camera axes (and so of the
    written poses', ``output.axes_pitch``) against the image's [rad, down positive]: 0 when the
    mounting and the image agree (egoga.calibration, "the axes of the written poses").
    ``max_sigma_deg`` is the image rotation's gate for this camera (``rotation.max_sigma_deg``: a pair
    whose measured yaw has a larger first-order standard deviation is searched instead); None leaves it
    to egoga's default for a real road (``config.MAX_SIGMA_DEG_ROAD``), where the BEV's own yaw is the
    weak part. The synthetic road sets 0.01: its BEV is an exact plane, whose searched yaw beats its
    tracks. ``vehicle_rows``: rows at the image's bottom that show the vehicle itself (a bonnet in view),
    which neither the BEV nor the image front end reads (0: none). ``scene_mask``: the vehicle anywhere in
    the image (a bonnet's curved edge, a mount, a logo burned in), of the frames' size, 0 (black) where a pixel
    shows the vehicle and non-zero where it shows the scene, as OpenCV's and COLMAP's masks are read; read as
    ``vehicle_rows`` are, by nothing (None: none). An image file's path (read here, :func:`read_scene_mask`, so
    a missing or mis-sized file is a ConfigError where the camera is made; held as its absolute path) or a
    2-D array (held as a read-only uint8 copy, 255 on the scene). It takes no part in comparing two cameras.
    """

    width: int
    height_px: int
    fx: float
    fy: float
    cx: float
    cy: float
    height: float = 1.65
    pitch: float = 0.0
    roll: float = 0.0
    bev_mode: str = "project"
    floor_res: float = 0.0
    accel_scale: float | None = None
    lever_arm: float | None = None
    crab_angle: float = 0.0
    axes_pitch: float = 0.0
    max_sigma_deg: float | None = None
    vehicle_rows: int = 0
    scene_mask: str | np.ndarray | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        """Check every field (here and in each ``dataclasses.replace``): a ConfigError names the field and
        its value. Numpy scalars become the Python numbers they hold, numbers the field's int or float."""
        for f in fields(self):
            if f.name == "scene_mask":  # an array is no field value to make plain
                object.__setattr__(self, f.name, self._scene_mask_value(self.scene_mask))
                continue
            value = plain(getattr(self, f.name))
            if f.name == "bev_mode":
                if not isinstance(value, str) or value not in BEV_MODES:
                    raise ConfigError(f"camera.bev_mode must be 'project' or 'image', got {value!r}")
            else:
                value = camera_field(f.name, value)
            object.__setattr__(self, f.name, value)
        if self.vehicle_rows > self.height_px - 2:  # the core's CameraConfig::check, said before a run
            top, rows = self.height_px - 2, self.vehicle_rows
            raise ConfigError(f"camera.vehicle_rows (the rows at the image's bottom that show the vehicle) must be in "
                              f"[0, {top}] for an image {self.height_px} px high, got {rows}")
        if isinstance(self.scene_mask, str):
            read_scene_mask(self.scene_mask, self.width, self.height_px)
        elif self.scene_mask is not None and self.scene_mask.shape != (self.height_px, self.width):
            h, w = self.scene_mask.shape
            raise ConfigError(f"camera.scene_mask is {w}x{h} pixels, the frames {self.width}x{self.height_px}")

    @staticmethod
    def _scene_mask_value(value):
        if value is None:
            return None
        if isinstance(value, (str, os.PathLike)):
            if not str(value).strip():
                raise ConfigError("camera.scene_mask must be an image file's path, a 2-D array or None, got ''")
            return str(Path(value).resolve())
        if isinstance(value, np.ndarray) and value.ndim == 2 and (value.dtype == bool or
                                                                   np.issubdtype(value.dtype, np.integer)):
            if value.flags.writeable or value.dtype != np.uint8 or not np.isin(value, (0, 255)).all():
                value = np.where(value != 0, 255, 0).astype(np.uint8)
                value.setflags(write=False)
            if not value.any():
                raise ConfigError("camera.scene_mask is 0 everywhere: it marks every pixel as the vehicle, and leaves "
                                  "nothing of the scene to read")
            return value
        what = f"{value.dtype} array of shape {value.shape}" if isinstance(value, np.ndarray) else type(value).__name__
        raise ConfigError(f"camera.scene_mask must be an image file's path, a 2-D integer or bool array (0 where a "
                          f"pixel shows the vehicle) or None, got {what}")

    def scene_pixels(self) -> np.ndarray | None:
        """uint8 (height_px, width): 255 where a pixel shows the scene, 0 where ``vehicle_rows`` or ``scene_mask``
        marks the vehicle (the core's ``scene_pixels``); None where neither marks a pixel. Read-only."""
        from egoga import _core

        c = _core.CameraConfig()
        c.width, c.height_px, c.vehicle_rows = self.width, self.height_px, self.vehicle_rows
        c.scene_mask = self.scene_mask_pixels()
        scene = _core.scene_pixels(c)  # the core's own join, which its BEV map reads
        if scene is not None:
            scene.setflags(write=False)
        return scene

    def scene_mask_pixels(self) -> np.ndarray | None:
        """``scene_mask`` as the core takes it (uint8, 255 on the scene, 0 on the vehicle; read-only), its file
        read where it names one; None without one."""
        if isinstance(self.scene_mask, str):
            return read_scene_mask(self.scene_mask, self.width, self.height_px)
        return self.scene_mask

    def scene_mask_record(self) -> str | None:
        """``scene_mask`` as a config and summary.json name it: the file's path, ``"array sha256:<hex>"`` of one
        given as an array, None without one."""
        if self.scene_mask is None or isinstance(self.scene_mask, str):
            return self.scene_mask
        import hashlib

        return "array sha256:" + hashlib.sha256(np.ascontiguousarray(self.scene_mask).tobytes()).hexdigest()


def read_scene_mask(path, width: int, height: int) -> np.ndarray:
    """The scene mask image at `path` as the core takes it: uint8 (height, width), 255 where a pixel shows the
    scene, 0 where it shows the vehicle (a colour or 16-bit file is read as grey; any non-zero level is the
    scene). A ConfigError where the file cannot be read as an image, is not `width` x `height`, or marks every
    pixel as the vehicle. Read once per file version (read-only array)."""
    p = Path(path)
    try:
        st = p.stat()
    except OSError as e:
        raise ConfigError(f"camera.scene_mask: cannot read {p}: {e.strerror or e}") from None
    return _read_scene_mask(str(p.resolve()), st.st_mtime_ns, st.st_size, int(width), int(height))


@functools.lru_cache(maxsize=8)
def _read_scene_mask(path: str, mtime_ns: int, size: int, width: int, height: int) -> np.ndarray:
    import cv2

    img = cv2.imread(path, cv2.IMREAD_ANYDEPTH | cv2.IMREAD_GRAYSCALE) if Path(path).is_file() else None
    if img is None or img.ndim != 2:
        raise ConfigError(f"camera.scene_mask: {path} is not an image file OpenCV can read (a PNG of the frames' "
                          f"size, black where the vehicle is)")
    if img.shape != (height, width):
        raise ConfigError(f"camera.scene_mask: {path} is {img.shape[1]}x{img.shape[0]} pixels, the frames "
                          f"{width}x{height}")
    mask = np.where(img != 0, 255, 0).astype(np.uint8)
    if not mask.any():
        raise ConfigError(f"camera.scene_mask: {path} is black everywhere: it marks every pixel as the vehicle, "
                          f"and leaves nothing of the scene to read")
    mask.setflags(write=False)
    return mask


def camera_field(name: str, value, alternative: str = ""):
    """`value` checked against CameraSpec's rule for field `name` (a ConfigError naming the field, its rule,
    `alternative` after it, and the value), as the int or float it is held as."""
    kind, ok, rule = _CAMERA_RULES[name]
    if value is None and kind.endswith("?"):
        return None
    if kind.startswith("int"):
        good = isinstance(value, int) and not isinstance(value, bool)
    else:
        good = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if not good or (ok is not None and not ok(value)):
        raise ConfigError(f"camera.{name} must be {rule}{alternative}, got {value!r}")
    return int(value) if kind.startswith("int") else float(value)


@dataclass
class Frame:
    """One decoded frame: an 8-bit grayscale image (H, W), its timestamp [s] and its source."""

    image: np.ndarray
    timestamp: float
    path: str = "<memory>"


@dataclass
class LutSource:
    """Motions from which a dataset's default LUT is built (never from the sequence itself)."""

    motions: np.ndarray  # (M, 3) dx, dy, dtheta per frame, vehicle frame
    dt: np.ndarray  # (M,) frame intervals [s]
    sources: list[str] = field(default_factory=list)


class Dataset:
    """Base class: subclasses set the attributes below and implement ``__getitem__``.

    Attributes:
        name: registry name ("kitti", "folder", "synthetic").
        sequence: the sequence's identifier (used in output file names).
        camera: the calibration.
        timestamps: (N,) seconds.
        gt_T_world_cam: (N, 3, 4) ground-truth camera poses (KITTI convention) or None.
        gt_vehicle_poses: (N, 3) ground-truth planar poses (x, y, yaw) in the first vehicle frame, or
            None; when only camera poses exist the pipeline derives these through the mounting.
        pitch_source: where ``camera.pitch`` came from, as ``summary.json`` reports it (KITTI: "other
            sequences' poses", "KITTI mounting default" or "given"); "dataset" when the data fixes it.
        height_source: where ``camera.height`` came from, the same way (KITTI: "egoga's runs on other
            sequences (...)", "KITTI documentation" or "given").
        lateral_source: where ``camera.lever_arm`` and ``crab_angle`` came from, the same way (KITTI:
            "other sequences' poses" or "KITTI fit of 00-10").
        axes_source: where ``camera.axes_pitch`` came from, the same way (KITTI: "egoga's runs on other
            sequences (...)").
        T_reference_camera: (4, 4) pose of this camera in the rig's reference camera, whose frame the
            written KITTI and TUM poses are in (KITTI: camera 0, for a run on image_1-image_3), or None
            when the camera is the reference. ``gt_T_world_cam`` is this camera's, as the estimate is.
        config_defaults: config sections this kind of data needs instead of the defaults (e.g. the
            indoor camera's millimetre search spreads), or None; ``egoga run`` layers them under the
            config file and the command line (``config.load_config(..., base=...)``).
        lens: the lens distortion the frames were resampled from onto the pinhole ``camera``
            (egoga.datasets.lens.Undistortion), as ``summary.json`` reports it: the coefficients ``D``
            and the lens's own intrinsics; None for a pinhole (rectified) camera.
    """

    name: str = "dataset"
    sequence: str = "seq"
    camera: CameraSpec
    timestamps: np.ndarray
    gt_T_world_cam: np.ndarray | None = None
    gt_vehicle_poses: np.ndarray | None = None
    pitch_source: str = "dataset"
    height_source: str = "dataset"
    lateral_source: str = "dataset"
    axes_source: str = "none: the image's axes"
    T_reference_camera: np.ndarray | None = None
    config_defaults: dict | None = None
    lens: dict | None = None

    def __len__(self) -> int:
        return int(len(self.timestamps))

    def __getitem__(self, index: int) -> Frame:  # pragma: no cover - abstract
        raise NotImplementedError

    def lut_source(self, T_vehicle_camera: np.ndarray) -> LutSource | None:
        """Motions for building this sequence's default LUT, or None when the dataset has none."""
        return None

    def pitch_past(self, images, camera: CameraSpec) -> tuple[float, str] | None:
        """``(pitch, pitch_source)`` as this dataset takes its camera's pitch from the frames ``images`` (its first
        ones, as the run reads them) past the vehicle pixels of ``camera`` (a config's ``vehicle_rows`` or
        ``scene_mask``, which came after the dataset opened: ``config.dataset_camera``); None where its pitch does
        not come from its frames (the default). A folder without ``pitch:`` reads it; KITTI checks its other
        sequences' pitch."""
        return None


def sequence_id(sequence, what: str = "sequence") -> str:
    """A sequence id as the output files and the leave-one-out use it: ``"06/"`` (a shell's completion of
    the folder) reads as ``"06"``. Empty, ``.``, ``..`` or holding a path separator is a ConfigError: the
    id names files (``06_poses_kitti.txt``) and picks the pose file that the LUT, the pitch and the
    height leave out, which ``"06/"`` would not have left out."""
    from egoga.errors import ConfigError

    s = str(sequence).rstrip("/\\")
    if s in ("", ".", "..") or any(c in s for c in "/\\") or s != s.strip():
        raise ConfigError(f"{what} id must be a name such as 06, without a path separator, got {str(sequence)!r}")
    return s


def to_frame_image(img: np.ndarray, noise: float, rng_key) -> np.ndarray:
    """A rendered float image as an 8-bit frame: plus Gaussian sensor noise of std ``noise`` drawn from
    ``np.random.default_rng(rng_key)`` (none when ``noise <= 0`` or the key is None), rounded, clipped.
    The renderers' shared last step."""
    if noise > 0 and rng_key is not None:
        img = img + np.random.default_rng(rng_key).normal(0.0, noise, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)
