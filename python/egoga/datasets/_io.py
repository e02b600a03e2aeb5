"""Frame decoding and calibration parsing shared by the file-based datasets."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from egoga.errors import CalibrationError, FrameError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".pgm", ".bmp", ".tif", ".tiff")


def list_images(folder: Path) -> list[Path]:
    """Image files of a folder, sorted by name."""
    if not folder.is_dir():
        raise FrameError(folder, "image folder not found")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
    if not files:
        raise FrameError(folder, "image folder holds no images (" + ", ".join(IMAGE_SUFFIXES) + ")")
    return files


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) of an image file, read from its header."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            return int(im.width), int(im.height)
    except FileNotFoundError:
        raise FrameError(path, "frame file not found") from None
    except (UnidentifiedImageError, OSError) as e:
        raise FrameError(path, f"cannot read image: {e}") from None


def load_gray(path: Path, size: tuple[int, int] | None = None) -> np.ndarray:
    """Decode an image as 8-bit grayscale (H, W); colour images are converted (ITU-R 601 luma).

    ``size`` = (width, height) the frame must have; a frame of another size raises FrameError.
    """
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            im.load()
            if im.mode not in ("L", "I;16", "I"):
                im = im.convert("L")
            arr = np.asarray(im)
    except FileNotFoundError:
        raise FrameError(path, "frame file not found") from None
    except (UnidentifiedImageError, OSError, ValueError) as e:
        raise FrameError(path, f"cannot decode image: {e}") from None
    if arr.dtype != np.uint8:  # 16-bit grayscale: keep the top 8 bits
        arr = (arr.astype(np.uint32) >> 8).astype(np.uint8) if arr.max() > 255 else arr.astype(np.uint8)
    if arr.ndim != 2:
        raise FrameError(path, f"expected a grayscale image, got an array of shape {arr.shape}")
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
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise CalibrationError(path, f"cannot read calibration file: {e}") from None
    out: dict[str, list[float]] = {}
    for lineno, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        if ":" not in line:
            raise CalibrationError(path, f"line {lineno}: expected 'key: values', got {line[:40]!r}")
        key, _, rest = line.partition(":")
        key = key.strip()
        words = rest.split()
        if key == "bev_mode":
            out[key] = words  # type: ignore[assignment]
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


def first_timestamps(path: Path, n: int, what: str) -> np.ndarray:
    """The first ``n`` timestamps of a times.txt; PosesError if it holds fewer (``what``: "sequence")."""
    from egoga.errors import PosesError
    from egoga.formats import read_times

    t = read_times(path)
    if len(t) < n:
        raise PosesError(path, f"holds {len(t)} timestamps but the {what} has {n} frames")
    return np.asarray(t[:n], dtype=float)


def first_poses(path: Path, n: int, what: str) -> np.ndarray:
    """The first ``n`` poses of a KITTI pose file; PosesError if it holds fewer."""
    from egoga.errors import PosesError
    from egoga.formats import read_kitti_poses

    T = read_kitti_poses(path)
    if len(T) < n:
        raise PosesError(path, f"holds {len(T)} poses but the {what} has {n} frames")
    return T[:n]
