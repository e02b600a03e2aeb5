"""Phase correlation of consecutive BEVs: rotation first, then translation (Reddy & Chatterji, IEEE TIP 1996).

The magnitude of an image's Fourier transform does not change when the image shifts, and rotates
with it. The scale of the BEV is known (1), so a *polar* resampling of the magnitude spectra turns the
rotation into a circular shift along the angle axis, which ``cv2.phaseCorrelate`` measures (the
log-polar resampling of the original method is needed only when the scale is unknown). Frame k+1's
BEV is then derotated about the grid centre and ``cv2.phaseCorrelate`` measures the remaining shift
(sub-cell, by its 5x5 weighted centroid). :func:`motion_from_pixel_warp` turns the pixel rotation and
shift into the motion about the vehicle origin (eq. 9).

Before every FFT the BEV's invalid cells (outside the trapezoid the camera sees) are set to its valid
mean and a Hanning window is applied. The spectrum is weighted by a high-pass ramp (the window's and
the trapezoid's own spectra, which do not move, live at low frequencies).

Fallback (previous motion): a textureless BEV, an implausible result. Not done: no search over the
pi ambiguity of the magnitude spectrum (|dtheta| < pi/2 assumed), no iteration of the two steps,
no robustness to objects above the road.
"""

from __future__ import annotations

import cv2
import numpy as np

from egoga.baselines._common import Baseline, motion_from_pixel_warp


class PhaseBev(Baseline):
    """Polar phase correlation of BEV spectra (rotation), then ``cv2.phaseCorrelate`` (translation).

    Attributes:
        angle_bins, radius_bins: size of the polar spectrum (one bin = 360 / angle_bins degrees before the
            sub-bin centroid); coarse on purpose, see the module docstring.
        radius_band: the band of spectral radii used, as fractions of the Nyquist radius.
        passes: rotation + translation passes (each on frame k+1's BEV aligned by the previous ones).
    """

    name = "phase_bev"
    description = "phase correlation on egoga's BEV: polar FFT magnitude (rotation), then translation"
    angle_bins = 360
    radius_bins = 16
    radius_band = (0.02, 0.4)
    passes = 2

    def __init__(self, dataset, config):
        super().__init__(dataset, config)
        rows, cols = self.grid.rows, self.grid.cols
        self.window = cv2.createHanningWindow((cols, rows), cv2.CV_64F)
        self.n_fft = cv2.getOptimalDFTSize(max(rows, cols))  # square: the same frequency step on both axes
        f = np.fft.fftshift(np.fft.fftfreq(self.n_fft))
        self.ramp = np.hypot(f[:, None], f[None, :])  # high-pass weight |frequency|
        self.centre = np.array([(cols - 1) / 2.0, (rows - 1) / 2.0])

    def prepare(self, image: np.ndarray):
        bev = self.bev(image)
        return None if self.textureless(bev) else bev

    def _polar_spectrum(self, img: np.ndarray) -> np.ndarray:
        """|FFT| of a windowed BEV, zero-padded to a square, high-passed, on a coarse (angle, radius) grid."""
        n, half = self.n_fft, self.n_fft // 2
        pad = np.zeros((n, n))
        r0, c0 = (n - img.shape[0]) // 2, (n - img.shape[1]) // 2
        pad[r0:r0 + img.shape[0], c0:c0 + img.shape[1]] = img
        mag = np.abs(np.fft.fftshift(np.fft.fft2(pad))) * self.ramp
        polar = cv2.warpPolar(mag, (half, 4 * self.angle_bins), (half, half), half, cv2.INTER_LINEAR)
        band = polar[:, int(self.radius_band[0] * half):int(self.radius_band[1] * half)]
        return cv2.resize(band, (self.radius_bins, self.angle_bins), interpolation=cv2.INTER_AREA)

    def _warp(self, img: np.ndarray, W: np.ndarray, interpolation=cv2.INTER_LINEAR) -> np.ndarray:
        """``out(P) = img(W P)`` (OpenCV's WARP_INVERSE_MAP)."""
        size = (self.grid.cols, self.grid.rows)
        return cv2.warpAffine(img, W, size, flags=interpolation | cv2.WARP_INVERSE_MAP)

    def estimate(self, prev, cur, prior, dt):
        if prev is None or cur is None:
            return None, ["textureless"]
        valid_u8 = self.valid.astype(np.uint8)
        W = np.hstack([np.eye(2), np.zeros((2, 1))])  # ref(P) = cur(W P), refined pass by pass
        C = self.centre
        for _ in range(self.passes):
            aligned = self._warp(cur, W)
            valid = self._warp(valid_u8, W, cv2.INTER_NEAREST).astype(bool) & self.valid
            ref = self.filled(prev, valid).astype(np.float64)
            img = self.filled(aligned, valid).astype(np.float64)
            # Rotation: a circular shift of the polar spectrum along its angle rows.
            (_, shift_rows), _ = cv2.phaseCorrelate(self._polar_spectrum(ref * self.window),
                                                    self._polar_spectrum(img * self.window))
            phi = 2.0 * np.pi * shift_rows / self.angle_bins
            phi = (phi + np.pi / 2) % np.pi - np.pi / 2  # |F| is point-symmetric: phi is known modulo pi
            # Derotate about the grid centre C: img'(P) = img(Rp (P - C) + C).
            Rp = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
            W_rot = np.hstack([Rp, (C - Rp @ C)[:, None]])
            derot_valid = self._warp(valid.astype(np.uint8), W_rot, cv2.INTER_NEAREST).astype(bool)
            derot = self.filled(self._warp(img, W_rot), derot_valid).astype(np.float64)
            # Translation: ref(P) = img'(P + s), so ref(P) = aligned(Rp (P + s - C) + C).
            s, _ = cv2.phaseCorrelate(ref, derot, self.window)
            W_inc = np.hstack([Rp, (Rp @ (np.asarray(s) - C) + C)[:, None]])
            W = np.hstack([W[:, :2] @ W_inc[:, :2], (W[:, :2] @ W_inc[:, 2] + W[:, 2])[:, None]])
        return motion_from_pixel_warp(W, self.grid), []
