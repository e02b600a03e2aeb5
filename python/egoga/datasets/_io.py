"""Frame decoding and calibration parsing shared by the file-based datasets."""

from __future__ import annotations

import contextlib
import math
import operator
import re
import warnings
from decimal import Decimal
from pathlib import Path

import numpy as np

from egoga.errors import CalibrationError, ConfigError, FrameError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".pgm", ".bmp", ".tif", ".tiff")


def _natural_key(p: Path) -> tuple:
    """Sort key of a file name with its digit runs compared as numbers (frame_2 before frame_10)."""
    parts = re.split(r"(\d+)", p.name)
    return tuple((0, int(w), w) if w.isdigit() else (1, 0, w) for w in parts if w), p.name


#: A file stem that is a decimal number: a frame number (``000123``) or a timestamp (``1317384505.067``).
_DECIMAL = re.compile(r"\d+(\.\d+)?")


def list_images(folder: Path) -> list[Path]:
    """Image files of a folder, in frame order: sorted by name with the numbers in the names compared as
    numbers, so that unpadded names (``frame_2``, ``frame_10``) keep their order, as zero-padded ones do.
    Names that are all decimal numbers (timestamps: ``1317384505.067``) sort by their value, exactly
    (Decimal): digit runs compared one by one would put ``.2`` before ``.067``. Hidden files (macOS's
    ``._000000.png`` resource forks) are left out, with a warning."""
    if not folder.is_dir():
        raise FrameError(folder, "image folder not found")
    files = [p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()]
    hidden = sorted(p.name for p in files if p.name.startswith("."))
    if hidden:
        warnings.warn(f"{folder}: {len(hidden)} hidden file(s) left out (the first: {hidden[0]})", stacklevel=2)
        files = [p for p in files if not p.name.startswith(".")]
    if files and all(_DECIMAL.fullmatch(p.stem) for p in files):
        files.sort(key=lambda p: (Decimal(p.stem), p.name))
    else:
        files.sort(key=_natural_key)
    if not files:
        raise FrameError(folder, "image folder holds no images (" + ", ".join(IMAGE_SUFFIXES) + ")")
    return files


def checked_grey(image, camera, path: str) -> np.ndarray:
    """`image` as an array, refused (FrameError naming `path`) unless it is 8-bit grey at the size of
    `camera` (a CameraSpec)."""
    img = np.asarray(image)
    if img.shape != (camera.height_px, camera.width) or img.dtype != np.uint8:
        got = "x".join(str(v) for v in img.shape[1::-1]) + "".join(f"x{v}" for v in img.shape[2:])
        axes = "width x height" + (" x channels" if img.ndim > 2 else "")
        raise FrameError(path, f"frame is {got} {img.dtype} ({axes}), the camera expects "
                         f"{camera.width}x{camera.height_px} uint8 grey")
    return img


def first_frames(files: list[Path], max_frames) -> list[Path]:
    """``files``, or their first ``max_frames`` (a whole number, at least 1: 0 would leave no frame to
    run, and a negative number would drop frames from the end as a slice does)."""
    if max_frames is None:
        return files
    try:
        n = operator.index(max_frames)
    except TypeError:
        n = None
    if isinstance(max_frames, bool) or n is None or n < 1:
        raise ConfigError(f"max_frames must be a whole number of frames, at least 1, got {max_frames!r}")
    return files[:n]


@contextlib.contextmanager
def _opened(path: Path, problem: str):
    """A Pillow image of `path`, with a missing or undecodable file as a FrameError naming it
    (``problem``: "cannot read image" for a header, "cannot decode image" for the pixels)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            yield im
    except FileNotFoundError:
        raise FrameError(path, "frame file not found") from None
    # DecompressionBombError: a header that claims a size Pillow refuses to allocate (a corrupt file)
    except (UnidentifiedImageError, Image.DecompressionBombError, OSError, ValueError) as e:
        raise FrameError(path, f"{problem}: {e}") from None


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) of an image file, read from its header."""
    with _opened(path, "cannot read image") as im:
        return int(im.width), int(im.height)


#: Pillow modes of one channel wider than 8 bits, scaled to 8 bits by the sequence's bit depth.
WIDE_MODES = ("I;16", "I;16B", "I;16L", "I;16N", "I")


def frame_bits(files: list[Path], calib_path: Path, calib: dict) -> int:
    """The bit depth of a sequence's frames, decided once for the whole sequence, from which
    :func:`load_gray` scales every frame to 8 bits alike (a scale decided per frame would change the
    brightness from one frame to the next).

    The calibration's ``bit_depth:`` entry (8-16) when it has one; else 8 for 8-bit images; else, for
    16-bit ones, the bits that the first, middle and last of ``files`` use, rounded up to an even depth
    (10, 12, 14 or 16): a 12-bit sensor's frames in 16-bit PNGs are read as 12-bit, and frames that use
    the full 16 bits as 16-bit. Three frames, not the first alone: a dark first frame (a tunnel, a
    closed shutter) would set a depth that clips the whole log. A frame brighter than the sampled depth
    is a FrameError when it is read (:func:`load_gray`, ``clip=False``)."""
    if "bit_depth" in calib:
        v = calib["bit_depth"]
        if len(v) != 1 or not (math.isfinite(v[0]) and v[0] == int(v[0]) and 8 <= v[0] <= 16):
            raise CalibrationError(calib_path, f"bit_depth must be one whole number of bits from 8 to 16, got {v}")
        return int(v[0])
    top = 0
    for path in dict.fromkeys((files[0], files[len(files) // 2], files[-1])):
        with _opened(path, "cannot decode image") as im:
            if im.mode not in WIDE_MODES:
                return 8
            im.load()
            top = max(top, int(np.asarray(im).max()))
    bits = max(8, top.bit_length())
    return min(16, bits + (bits % 2 if bits > 8 else 0))


def load_gray(path: Path, size: tuple[int, int] | None = None, bits: int = 8, clip: bool = True) -> np.ndarray:
    """Decode an image as 8-bit grayscale (H, W); colour images are converted (ITU-R 601 luma).

    ``size`` = (width, height) the frame must have; a frame of another size raises FrameError.
    ``bits``: the sequence's bit depth (:func:`frame_bits`) for images wider than 8 bits (16-bit PNG or
    TIFF, either byte order): their values are shifted down by ``bits - 8``, the same for every frame.
    What lies above ``2**bits - 1`` is clipped, with a warning, when ``clip`` (a depth the calibration
    sets), else a FrameError (a depth sampled from a few frames, which this frame shows too low).
    8-bit images ignore it. Floating-point images are refused: their range is not known.
    """
    with _opened(path, "cannot decode image") as im:
        im.load()
        if im.mode == "F":
            raise FrameError(path, "floating-point image: its range is not known; save the frames as "
                                   "8- or 16-bit images")
        arr = np.asarray(im if im.mode in ("L",) + WIDE_MODES else im.convert("L"))
    if arr.ndim != 2:
        raise FrameError(path, f"expected a grayscale image, got an array of shape {arr.shape}")
    if arr.dtype != np.uint8:  # wider than 8 bits: the sequence's scale
        wide = np.clip(arr.astype(np.int64), 0, None)
        top = int(wide.max())
        if top >> bits and not clip:
            raise FrameError(path, f"frame uses {top.bit_length()} bits, more than the {bits} that the sequence's "
                                   f"first, middle and last frames use and it is read at: set bit_depth: in the "
                                   f"calibration file")
        if top >> bits:
            # one message per folder (the warnings filter shows each text once)
            warnings.warn(f"{path.parent}: frames exceed {bits} bits, the depth bit_depth: in the calibration "
                          f"file sets; their brightest pixels are clipped", stacklevel=2)
        arr = np.minimum(wide >> (bits - 8), 255).astype(np.uint8)
    if size is not None and (arr.shape[1], arr.shape[0]) != tuple(size):
        raise FrameError(
            path, f"frame is {arr.shape[1]}x{arr.shape[0]} pixels, the sequence's frames are {size[0]}x{size[1]}"
        )
    return np.ascontiguousarray(arr)


def parse_calib(path: Path) -> dict[str, list[float]]:
    """Parse a ``key: numbers`` calibration file (KITTI calib.txt and egoga's own keys)."""
    if not path.is_file():
        raise CalibrationError(path, "calibration file not found")
    try:
        text = path.read_text(encoding="utf-8-sig")  # -sig: an editor's byte-order mark is no part of the first key
    except (OSError, UnicodeDecodeError) as e:
        raise CalibrationError(path, f"cannot read calibration file: {e}") from None
    out: dict[str, list[float]] = {}
    seen: dict[str, int] = {}
    for lineno, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        if ":" not in line:
            raise CalibrationError(path, f"line {lineno}: expected 'key: values', got {line[:40]!r}")
        key, _, rest = line.partition(":")
        key = key.strip()
        if key in seen:  # which of two P0 lines is meant is not known: neither silently wins
            raise CalibrationError(path, f"line {lineno}: a second {key} entry (the first is on line {seen[key]})")
        seen[key] = lineno
        words = rest.split()
        if key == "bev_mode":
            out[key] = words  # type: ignore[assignment]
            continue
        if key == "scene_mask":  # a file's name, spaces and all
            out[key] = [rest.strip()]  # type: ignore[list-item]
            continue
        try:
            out[key] = [float(w) for w in words]
        except ValueError:
            raise CalibrationError(path, f"line {lineno}: {key} holds a value that is not a number") from None
    return out


def intrinsics_from_calib(path: Path, calib: dict[str, list[float]], key: str = "P0") -> tuple[float, ...]:
    """(fx, fy, cx, cy) from a 3x4 projection ``P0`` (KITTI) or a 3x3 ``K`` entry."""
    if key in calib:
        vals = calib[key]
        if len(vals) != 12:
            raise CalibrationError(path, f"{key} must hold 12 numbers (3x4 projection), got {len(vals)}")
        fx, cx, fy, cy = vals[0], vals[2], vals[5], vals[6]
        name, K = key, [vals[0:3], vals[4:7], vals[8:11]]
    elif "K" in calib:
        vals = calib["K"]
        if len(vals) != 9:
            raise CalibrationError(path, f"K must hold 9 numbers (3x3 intrinsics), got {len(vals)}")
        fx, cx, fy, cy = vals[0], vals[2], vals[4], vals[5]
        name, K = "K", [vals[0:3], vals[3:6], vals[6:9]]
    else:
        raise CalibrationError(path, f"no {key} (3x4 projection) or K (3x3 intrinsics) entry")
    for what, v in (("fx", fx), ("fy", fy), ("cx", cx), ("cy", cy)):
        if not math.isfinite(v):
            raise CalibrationError(path, f"intrinsic {what} is not finite ({v})")
    if fx <= 0 or fy <= 0:
        raise CalibrationError(path, f"focal lengths must be positive, got fx={fx} fy={fy}")
    _check_pinhole(path, name, K, fx)
    return fx, fy, cx, cy


def camera_offset(path: Path, calib: dict[str, list[float]], key: str) -> np.ndarray:
    """The translation t [m] of a rectified camera's projection ``key`` = K [I | t] (KITTI's P0-P3): a
    point at X in the rectified frame (KITTI's camera 0, whose t is 0) is at X + t in this camera.
    Zero for a calibration without ``key`` (a 3x3 ``K``: the camera is the reference)."""
    if key not in calib:
        return np.zeros(3)
    if len(calib[key]) != 12:
        raise CalibrationError(path, f"{key} must hold 12 numbers (3x4 projection), got {len(calib[key])}")
    P = np.asarray(calib[key], dtype=float).reshape(3, 4)
    try:
        t = np.linalg.solve(P[:, :3], P[:, 3])
    except np.linalg.LinAlgError:
        raise CalibrationError(path, f"{key}'s 3x3 part is singular") from None
    if not np.all(np.isfinite(t)):
        raise CalibrationError(path, f"{key}'s translation column is not finite")
    return t


def _check_pinhole(path: Path, name: str, K: list, fx: float) -> None:
    """The camera model is a pinhole without skew: the 3x3 part must read [[fx 0 cx] [0 fy cy] [0 0 1]].
    A skew or a bottom row other than (0, 0, 1) would be dropped silently by (fx, fy, cx, cy)."""
    off = {f"{name}[0][1] (skew)": K[0][1], f"{name}[1][0]": K[1][0]}
    for what, v in off.items():
        if not (math.isfinite(v) and abs(v) <= 1e-6 * fx):
            raise CalibrationError(path, f"{what} is {v}: egoga's camera is a pinhole without skew, it must be 0")
    bottom = K[2]
    if not all(math.isfinite(v) for v in bottom) or max(abs(bottom[0]), abs(bottom[1]), abs(bottom[2] - 1.0)) > 1e-6:
        raise CalibrationError(path, f"the bottom row of {name}'s 3x3 part must be (0, 0, 1), got "
                                     f"({bottom[0]}, {bottom[1]}, {bottom[2]})")


def scalar(path: Path, calib: dict, key: str, default: float) -> float:
    """An optional one-number entry of a calibration file."""
    if key not in calib:
        return default
    vals = calib[key]
    if len(vals) != 1 or not math.isfinite(vals[0]):
        raise CalibrationError(path, f"{key} must be one finite number")
    return float(vals[0])


def frame_numbers(files: list[Path]) -> np.ndarray:
    """Each file's frame number, for frames named by their number (KITTI's ``000123.png``): line k of
    times.txt and of the pose file belongs to frame k, so a frame missing from the folder must not
    shift the later frames onto earlier lines. A name that is not a number is a FrameError naming it
    (counting such a folder by position would shift every frame after a missing one). A gap in the
    numbers warns (each pair across it takes its own interval from times.txt); two files of one number
    are a FrameError."""
    odd = next((p for p in files if not p.stem.isdigit()), None)
    if odd is not None:
        raise FrameError(odd, "not a frame number: the frames of a KITTI sequence are named by their number "
                              "(000123.png), by which times.txt and the pose file are read; move the file away")
    idx = np.array([int(p.stem) for p in files], dtype=np.int64)
    dup = np.flatnonzero(np.diff(idx) == 0)
    if dup.size:
        raise FrameError(files[int(dup[0]) + 1], f"a second image of frame {idx[dup[0]]} ({files[int(dup[0])].name})")
    missing = int(idx[-1] - idx[0] + 1 - len(idx))
    if missing:
        first = int(idx[np.flatnonzero(np.diff(idx) > 1)[0]] + 1)
        warnings.warn(f"{files[0].parent}: {missing} frame(s) missing from the numbering (the first: {first}); "
                      f"times and poses are read by frame number, each pair across a gap takes its own "
                      f"interval, and the written pose files hold one line per image read", stacklevel=2)
    return idx


def _rows(values, index: np.ndarray, path: Path, noun: str, what: str, exact: bool = False):
    """``values[index]``; PosesError when ``values`` holds too few rows, or, ``exact``, not one per frame
    (a file longer than the frame list: a missing image would shift every later frame onto an earlier
    line)."""
    from egoga.errors import PosesError

    need = int(index[-1]) + 1 if len(index) else 0
    if len(values) < need:
        tail = f"{len(index)} frames" if need == len(index) else f"frames up to number {need - 1}"
        raise PosesError(path, f"holds {len(values)} {noun} but the {what} has {tail}")
    if exact and len(values) != need:
        raise PosesError(path, f"holds {len(values)} {noun} but the {what} has {need} images: it must hold one "
                               f"line per image (an image missing from the folder would shift every later "
                               f"frame onto an earlier line); --max-frames N reads the first N lines")
    return values[index]


def first_timestamps(path: Path, n: int, what: str, index: np.ndarray | None = None,
                     exact: bool = False) -> np.ndarray:
    """The timestamps of a times.txt for the first ``n`` frames, or for the frame numbers ``index``
    (:func:`frame_numbers`); PosesError if it holds too few (``what``: "sequence"), or, ``exact``, more."""
    from egoga.formats import read_times

    t = np.asarray(read_times(path), dtype=float)
    return _rows(t, np.arange(n) if index is None else np.asarray(index), path, "timestamps", what, exact)


def first_poses(path: Path, n: int, what: str, index: np.ndarray | None = None, exact: bool = False) -> np.ndarray:
    """The poses of a KITTI pose file for the first ``n`` frames, or for the frame numbers ``index``;
    PosesError if it holds too few, or, ``exact``, more."""
    from egoga.formats import read_kitti_poses

    T = read_kitti_poses(path)
    return _rows(T, np.arange(n) if index is None else np.asarray(index), path, "poses", what, exact)
