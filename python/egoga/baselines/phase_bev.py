"""Phase correlation of consecutive BEVs: rotation from the spectra first, then translation
(after Reddy & Chatterji, IEEE TIP 1996).

The magnitude of an image's Fourier transform does not change when the image shifts, and rotates
with it. The scale of the BEV is known (1), so a *polar* resampling of the magnitude spectra (not the
log-polar one, needed only for an unknown scale) turns the rotation into a circular shift along the
angle axis, with no radial shift. Frame k+1's BEV is then derotated about the grid centre and
``cv2.phaseCorrelate`` measures the remaining shift (sub-cell, by its 5x5 weighted centroid).
:func:`motion_from_pixel_warp` turns the pixel rotation and shift into the motion about the vehicle
origin (eq. 9). A second pass repeats both steps on frame k+1's BEV aligned by the first, when the
two windows see nearly the same road.

Where this departs from the textbook recipe, measured on the synthetic sequence: the angular shift
is found by a plain (not whitened) circular cross-correlation of the polar spectra, summed over
radii and searched within the yaw-rate bound. ``cv2.phaseCorrelate`` on the polar spectra whitens
every angular frequency equally, and its global peak sat on what does not move between frames (the
window's and the trapezoid's own spectra, the BEV's anisotropic resolution): 0 or 90 deg, mean yaw
error 0.55 deg, i.e. no rotation seen; the plain correlation gives 0.05 deg.

Before every FFT the BEV's invalid cells (outside the trapezoid the camera sees) are set to its valid
mean and a Hanning window is applied; the spectra are weighted by |frequency| (high-pass) and only
radii 2-40 % of Nyquist are kept (the road texture's band).

Fallback (previous motion): a textureless BEV, an implausible result. Not done: no robustness to
objects above the road; no search beyond +-MAX_YAW_RATE * dt of rotation.
"""

from __future__ import annotations

import cv2
import numpy as np

from egoga.baselines._common import MAX_YAW_RATE, Baseline, motion_from_pixel_warp


class PhaseBev(Baseline):
    """Rotation from polar BEV spectra, then translation by ``cv2.phaseCorrelate``, two passes.

    Attributes:
        angle_bins, radius_bins: size of the polar spectrum (one bin = 360 / angle_bins degrees before the
            parabolic sub-bin refinement).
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

    def _rotation(self, ref_polar: np.ndarray, img_polar: np.ndarray, max_angle: float) -> float:
        """Angle [rad] by which frame k+1's spectrum is turned: the peak of the circular cross-correlation of
        the polar spectra along the angle axis (summed over radii: the scale is 1, so no radial shift),
        searched within +-max_angle, refined by a parabola through the peak and its neighbours."""
        n = self.angle_bins
        A, B = np.fft.rfft(ref_polar, axis=0), np.fft.rfft(img_polar, axis=0)
        corr = np.fft.irfft(np.conj(A) * B, n=n, axis=0).sum(axis=1)
        shifts = np.arange(-int(np.ceil(max_angle / (2 * np.pi) * n)), int(np.ceil(max_angle / (2 * np.pi) * n)) + 1)
        c = corr[shifts % n]
        j = int(np.argmax(c))
        offset = 0.0
        if 0 < j < len(c) - 1 and c[j - 1] - 2 * c[j] + c[j + 1] < 0:
            offset = 0.5 * (c[j - 1] - c[j + 1]) / (c[j - 1] - 2 * c[j] + c[j + 1])
        return 2.0 * np.pi * (shifts[j] + offset) / n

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
            phi = self._rotation(self._polar_spectrum(ref * self.window), self._polar_spectrum(img * self.window),
                                 MAX_YAW_RATE * dt)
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
