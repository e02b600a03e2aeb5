"""ECC image alignment (Evangelidis & Psarakis, PAMI 2008) of consecutive BEVs, Euclidean motion model.

``cv2.findTransformECC`` with ``MOTION_EUCLIDEAN`` maximises the enhanced correlation coefficient
between frame k's BEV (template) and frame k+1's BEV warped by a rotation + translation of pixel
coordinates, which on the BEV is eq. 9 exactly (:func:`motion_from_pixel_warp` turns the pixel warp
about the grid's corner into the rotation about the vehicle origin). Coarse to fine over area-averaged
levels (0.4, 0.2, 0.1 m cells), initialised with the previous motion (constant velocity).

Fallback (previous motion): a textureless BEV, ``cv2.error`` (ECC did not converge), an implausible
result. Not done: no robust weighting (objects above the road count as road), no outlier mask.
"""

from __future__ import annotations

import cv2
import numpy as np

from egoga.baselines._common import Baseline, motion_from_pixel_warp, pixel_warp_from_motion


class EccBev(Baseline):
    """``cv2.findTransformECC`` (MOTION_EUCLIDEAN) on egoga's BEV, coarse to fine.

    Attributes:
        levels: shrink factors, coarse to fine (1 = the BEV's own cells).
        iterations, epsilon: ECC's stop criteria per level.
        gauss_filt_size: ECC's Gaussian pre-filter (pixels, odd).
    """

    name = "ecc_bev"
    description = "OpenCV ECC (Euclidean) on egoga's BEV, coarse to fine, constant-velocity init"
    levels = (4, 2, 1)
    iterations = 50
    epsilon = 1e-5
    gauss_filt_size = 3

    def prepare(self, image: np.ndarray):
        bev = self.bev(image)
        if self.textureless(bev):
            return None
        filled = self.filled(bev)
        pyramid = []
        for f in self.levels:
            g = self.grid.scaled(f)
            img = _shrink(filled, f, g)
            # A coarse cell is valid when all of its fine cells are.
            mask = (_shrink(self.valid.astype(np.float32), f, g) > 0.999).astype(np.uint8)
            pyramid.append((g, img, mask))
        return pyramid

    def estimate(self, prev, cur, prior, dt):
        if prev is None or cur is None:
            return None, ["textureless"]
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, self.iterations, self.epsilon)
        m = np.asarray(prior, dtype=float)
        for (g, ref, _), (_, img, mask) in zip(prev, cur):
            W = pixel_warp_from_motion(m, g).astype(np.float32)
            try:
                _, W = cv2.findTransformECC(ref, img, W, cv2.MOTION_EUCLIDEAN, criteria, mask, self.gauss_filt_size)
            except cv2.error:
                return None, ["no_convergence"]
            m = motion_from_pixel_warp(W, g)
        return m, []


def _shrink(img: np.ndarray, f: int, g) -> np.ndarray:
    """Area average over f x f blocks (the grid's top-left corner is kept, odd remainders dropped)."""
    if f == 1:
        return np.ascontiguousarray(img, dtype=np.float32)
    crop = img[: g.rows * f, : g.cols * f].astype(np.float32)
    return crop.reshape(g.rows, f, g.cols, f).mean(axis=(1, 3))
