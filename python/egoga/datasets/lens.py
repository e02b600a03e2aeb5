"""Lens distortion: frames of a camera with OpenCV's distortion model mapped onto a pinhole camera.

egoga's camera is a pinhole (the BEV's inverse perspective map, the front end's essential matrix). A camera
whose lens bends straight lines (a dashcam, a robot's wide lens) gives a BEV whose cells read the wrong
road points, more the further from the image's centre: the motions come out wrong, with no error. Its
frames are first resampled onto a pinhole camera of the same size: ``Undistortion`` holds that map and the
pinhole's intrinsics, which are what the rest of egoga sees.
"""

from __future__ import annotations

import math

import numpy as np

from egoga.errors import ConfigError

#: The counts of OpenCV's distortion coefficients (k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4 [tx ty]]]]), the
#: ROS CameraInfo ``D`` of the plumb_bob (5) and rational_polynomial (8) models.
COEFFICIENT_COUNTS = (4, 5, 8, 12, 14)
#: The pinhole's focal length may differ from the lens's by at most this factor either way: past it the
#: lens is too far from a pinhole for one image of the same size (a fisheye), or the coefficients are wrong.
MAX_FOCAL_CHANGE = 2.0


class Undistortion:
    """The map of a camera's frames (intrinsics fx, fy, cx, cy, OpenCV distortion coefficients ``D``, frames
    of ``size`` = (width, height) pixels) onto a pinhole camera of the same size whose every pixel sees the
    scene (OpenCV's ``getOptimalNewCameraMatrix`` at alpha 0: no pixel outside the lens's image).

    ``fx, fy, cx, cy`` are then the pinhole's: give those to egoga (``CameraSpec``) and the frames through
    ``__call__``. Raises ConfigError for coefficients of another count, not finite, or a lens too far from
    a pinhole for that (the pinhole's focal length off the lens's by more than ``MAX_FOCAL_CHANGE``)."""

    def __init__(self, fx: float, fy: float, cx: float, cy: float, D, size: tuple[int, int]):
        import cv2

        d = np.asarray(D, dtype=np.float64).ravel()
        if d.size not in COEFFICIENT_COUNTS or not np.all(np.isfinite(d)):
            raise ConfigError(f"the distortion coefficients D must be {', '.join(map(str, COEFFICIENT_COUNTS))} "
                              f"finite numbers (OpenCV's k1 k2 p1 p2 [k3 ...]), got {d.tolist()}")
        w, h = int(size[0]), int(size[1])
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        new, _ = cv2.getOptimalNewCameraMatrix(K, d, (w, h), 0.0, (w, h))
        f_new = (float(new[0, 0]), float(new[1, 1]))
        ok = all(math.isfinite(v) for v in new.ravel()) and all(
            1.0 / MAX_FOCAL_CHANGE <= f / f0 <= MAX_FOCAL_CHANGE for f, f0 in zip(f_new, (fx, fy)))
        if not ok:
            raise ConfigError(f"the distortion coefficients D = {d.tolist()} need a pinhole focal length of "
                              f"{f_new[0]:.1f} / {f_new[1]:.1f} px for fx / fy = {fx:g} / {fy:g}: too far from a "
                              "pinhole camera for one image of this size (a fisheye lens?), or the coefficients "
                              "are wrong")
        self.D = d
        self.fx, self.fy, self.cx, self.cy = f_new[0], f_new[1], float(new[0, 2]), float(new[1, 2])
        self.size = (w, h)
        # Fixed-point maps: cv2.remap's fast path, and 1/32 px is far below what the BEV resolves.
        self._maps = cv2.initUndistortRectifyMap(K, d, None, new, (w, h), cv2.CV_16SC2)

    def __call__(self, image: np.ndarray) -> np.ndarray:
        """The frame (uint8 grey, (height, width)) resampled onto the pinhole camera (bilinear)."""
        import cv2

        if image.shape != (self.size[1], self.size[0]):
            raise ConfigError(f"the undistortion is for {self.size[0]}x{self.size[1]} frames, got "
                              f"{image.shape[1]}x{image.shape[0]}")
        return cv2.remap(image, self._maps[0], self._maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def scene_mask(self, mask: np.ndarray) -> np.ndarray:
        """A scene mask of the raw frames (uint8, 0 where a pixel shows the vehicle) on the pinhole the frames are
        resampled onto: a resampled pixel is the scene only where every raw pixel it reads is (read-only)."""
        import cv2

        out = cv2.remap(np.where(mask != 0, 255, 0).astype(np.uint8), self._maps[0], self._maps[1], cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)
        out = np.where(out == 255, 255, 0).astype(np.uint8)
        out.setflags(write=False)
        return out
