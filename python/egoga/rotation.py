"""Rotation between consecutive frames from the image itself (the camera's yaw, pitch and roll changes).

Why: the BEV search pins the translation, but its yaw is the weak part of it. On the KITTI subsets
the BEV's yaw error is 0.07 deg per pair and up to 7 % of the turn rate in slow turns (things that
are not road, kerbs and walls, lean the cost's minimum), and its roll changes are too poor for the
3-D output, while the devkit's r_err integrates exactly these. A relative rotation needs no road
plane: tracked corners anywhere in the image (buildings, trees, the far field) give it through the
epipolar geometry. So the pipeline measures the rotation here and hands it to the core as a
``RotationPrior`` (``Odometry.register_frame(..., rotation=...)``); the GA then searches the
translation and the camera's absolute attitude only. Measured on the shared KITTI subsets (00, 01,
06, 07; docs/PERFORMANCE.md): 0.010-0.026 deg mean yaw error per pair, and 0.015-0.025 deg in pitch
and roll.

Method, per pair (OpenCV):

1. Shi-Tomasi corners in frame k, tracked into frame k+1 by pyramidal Lucas-Kanade and back; a track
   is kept when it returns within ``fb_px`` of where it started.
2. A camera that only rotated (a stopped car) maps the image by the infinite homography
   ``K R K^-1``: a RANSAC homography whose ``K^-1 H K`` is a rotation (within ``pure_tol``) for at
   least ``pure_inliers`` of the tracks gives R directly.
3. Otherwise the essential matrix (Nister's five-point solver in OpenCV's USAC loop), decomposed
   into its two rotations; the one closer to the identity is the camera's (the other is the first
   turned half a revolution about the baseline, no vehicle does that between two frames). No
   cheirality test is needed, so slow pairs whose triangulation fails still get their rotation.
4. The camera rotation goes to the vehicle frame through the mounting,
   ``R_v = R_vc R_ck_ck1 R_vc^T``, and is split as R_v = Rz(dtheta) Ry(dpitch) Rx(droll), the
   conventions of the core's Motion (pitch down positive, roll left side up).

No estimate (None, and the GA searches the rotation as before) when too few tracks or inliers
survive, or the rotation is implausible (over ``max_angle`` between two frames).
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass

import cv2
import numpy as np

from egoga.errors import ConfigError

#: The rotation genes of the core's Motion, in RotationPrior order.
GENES = ("dtheta", "dpitch", "droll")


@dataclass(frozen=True)
class RotationEstimate:
    """One pair's rotation in the vehicle frame [rad] and how it was found."""

    dtheta: float  # yaw change, counter-clockwise positive
    dpitch: float  # camera pitch change, down positive
    droll: float  # camera roll change, left side up
    inliers: int  # tracks that agree with the model
    model: str  # "essential" or "rotation" (a pure rotation: the camera did not move)
    #: first-order standard deviations of (dtheta, dpitch, droll) [rad] from the fit's residuals
    sigma: tuple[float, float, float] = (math.inf, math.inf, math.inf)

    def as_prior(self, genes=GENES, standstill: bool = False) -> tuple:
        """(dtheta, dpitch, droll) as ``Odometry.register_frame(rotation=...)`` takes it: NaN (the
        search finds it) for a gene not in ``genes``. With ``standstill``, a pure rotation (model
        "rotation": the camera did not translate) adds a fourth entry, True, and the core takes the
        pair as at rest (flag stationary)."""
        angles = tuple(float(getattr(self, g)) if g in genes else math.nan for g in GENES)
        return angles + (True,) if standstill and self.model == "rotation" else angles

    def precise(self, max_sigma: float) -> bool:
        """True when the yaw's standard deviation is at most ``max_sigma`` [rad]. Yaw is the gene the
        epipolar fit pins worst (it trades off against the lateral direction of the translation),
        at about twice the pitch's and roll's sigma, so it stands for the whole estimate."""
        return self.sigma[0] <= max_sigma


def vehicle_rotation_angles(R_v: np.ndarray) -> tuple[float, float, float]:
    """(yaw, pitch, roll) of a vehicle-frame rotation R_v = Rz(yaw) Ry(pitch) Rx(roll)
    (:func:`egoga.trajectory.rotation_angles` of one rotation)."""
    from egoga.trajectory import rotation_angles

    yaw, pitch, roll = rotation_angles(R_v)
    return float(yaw), float(pitch), float(roll)


def _angle(R: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def _skew(w) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _exp_so3(w) -> np.ndarray:
    th = float(np.linalg.norm(w))
    K = _skew(w)
    if th < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + np.sin(th) / th * K + (1.0 - np.cos(th)) / th**2 * (K @ K)


def _sampson(R: np.ndarray, t: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """Signed Sampson distances of normalised correspondences to the epipolar geometry (R, t)."""
    E = _skew(t) @ R
    Ex1 = x1 @ E.T
    Etx2 = x2 @ E
    den = np.sqrt(Ex1[:, 0] ** 2 + Ex1[:, 1] ** 2 + Etx2[:, 0] ** 2 + Etx2[:, 1] ** 2) + 1e-300
    return np.sum(x2 * Ex1, axis=1) / den


def essential_residuals(R: np.ndarray, t: np.ndarray, x1: np.ndarray, x2: np.ndarray, f: float,
                        free=(0, 1, 2)):
    """The Sampson distances [px] of normalised tracks x1 -> x2 about the epipolar geometry (R, direction
    t), as a function of p: a rotation vector over the camera axes ``free`` applied to R, then two offsets
    of t's direction orthogonal to it. All three axes free: the five-parameter fit of an essential matrix."""
    basis = np.linalg.svd(t[None, :])[2][1:]  # two directions orthogonal to t
    free = list(free)

    def residuals(p):
        w = np.zeros(3)
        w[free] = p[:len(free)]
        tp = t + p[-2] * basis[0] + p[-1] * basis[1]
        return f * _sampson(_exp_so3(w) @ R, tp / np.linalg.norm(tp), x1, x2)

    return residuals


def _nearest_rotation(M: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(M)
    R = U @ Vt
    return R if np.linalg.det(R) > 0 else -R


class ImageRotation:
    """Per-pair rotation from tracked corners (see the module docstring).

    Args:
        K: 3x3 intrinsics of the (rectified) image.
        R_vehicle_camera: 3x3 mounting rotation (camera axes in the vehicle frame).
        features: corners detected per frame.
        min_inliers: fewer inliers (or tracks) than this give no estimate.
        ransac_px: RANSAC threshold of the essential matrix (pixels).
        fb_px: forward-backward tracking tolerance (pixels).
        pure_tol, pure_inliers: the pure-rotation test of step 2.
        max_angle: rotations larger than this between two frames are rejected [rad].
        max_sigma: estimate_pairs keeps an estimate only when it is this precise (RotationEstimate.precise) [rad].
        window_px, levels: the Lucas-Kanade window (pixels, odd) and pyramid levels above the image.
    """

    def __init__(self, K, R_vehicle_camera, features: int = 1000, min_inliers: int = 30, ransac_px: float = 0.5,
                 fb_px: float = 0.5, pure_tol: float = 0.003, pure_inliers: float = 0.7, max_angle: float = 0.3,
                 max_sigma: float = math.radians(0.01), window_px: int = 11, levels: int = 3):
        self.K = np.asarray(K, dtype=float).reshape(3, 3)
        self.K_inv = np.linalg.inv(self.K)
        self.R_vc = np.asarray(R_vehicle_camera, dtype=float).reshape(3, 3)
        if int(features) < 8 or int(min_inliers) < 8:
            raise ConfigError("rotation.features and rotation.min_inliers must be at least 8")
        for name, v in (("ransac_px", ransac_px), ("fb_px", fb_px), ("pure_tol", pure_tol), ("max_angle", max_angle),
                        ("max_sigma", max_sigma)):
            if not (np.isfinite(v) and v > 0):
                raise ConfigError(f"rotation.{name} must be positive, got {v}")
        if not (0.0 < pure_inliers <= 1.0):
            raise ConfigError(f"rotation.pure_inliers must be in (0, 1], got {pure_inliers}")
        self.features = int(features)
        self.min_inliers = int(min_inliers)
        self.ransac_px = float(ransac_px)
        self.fb_px = float(fb_px)
        self.pure_tol = float(pure_tol)
        self.pure_inliers = float(pure_inliers)
        self.max_angle = float(max_angle)
        self.max_sigma = float(max_sigma)
        if int(window_px) < 5 or int(window_px) % 2 == 0 or not (0 <= int(levels) <= 6):  # config.py checks types
            raise ConfigError(f"rotation.window_px must be odd and >= 5 and rotation.levels in [0, 6], got "
                              f"{window_px}, {levels}")
        self.window_px = int(window_px)
        self.levels = int(levels)

    @classmethod
    def for_camera(cls, camera, T_vehicle_camera, **options) -> ImageRotation:
        """From a resolved CameraSpec and its 4x4 mounting (egoga.config.resolve_camera / T_vehicle_camera)."""
        K = np.array([[camera.fx, 0.0, camera.cx], [0.0, camera.fy, camera.cy], [0.0, 0.0, 1.0]])
        return cls(K, np.asarray(T_vehicle_camera)[:3, :3], **options)

    def tracks(self, prev: np.ndarray, cur: np.ndarray, mask: np.ndarray | None = None, quality: float = 0.01,
               min_distance: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
        """Corners of `prev` and where they are in `cur`, forward-backward checked: (N, 2) each. `mask`
        (uint8, nonzero where corners may be taken), `quality` (of the best corner) and `min_distance` [px]
        are Shi-Tomasi's."""
        none = np.zeros((0, 2)), np.zeros((0, 2))
        try:
            p0 = cv2.goodFeaturesToTrack(prev, self.features, quality, min_distance, mask=mask, blockSize=7)
            if p0 is None or len(p0) < self.min_inliers:
                return none
            lk = dict(winSize=(self.window_px, self.window_px), maxLevel=self.levels)
            p1, st, _ = cv2.calcOpticalFlowPyrLK(prev, cur, p0, None, **lk)
            pb, st2, _ = cv2.calcOpticalFlowPyrLK(cur, prev, p1, None, **lk)
        except cv2.error:  # an image OpenCV cannot track in (too small for the window, ...): no estimate
            return none
        ok = (st[:, 0] == 1) & (st2[:, 0] == 1) & (np.linalg.norm(pb - p0, axis=2)[:, 0] < self.fb_px)
        return p0[ok, 0].astype(np.float64), p1[ok, 0].astype(np.float64)

    def _to_angles(self, R: np.ndarray) -> np.ndarray:
        """(dtheta, dpitch, droll) of camera rotation R (x_k+1 = R x_k + t) in the vehicle frame."""
        return np.array(vehicle_rotation_angles(self.R_vc @ R.T @ self.R_vc.T))

    def _angle_sigmas(self, R: np.ndarray, residuals, n_params: int) -> np.ndarray:
        """First-order standard deviations of (dtheta, dpitch, droll) of a fit about R: the residuals'
        variance through the fit's Jacobian (parameters: a rotation vector applied to R, then
        `n_params - 3` others), then through the angles' Jacobian."""
        eps = 1e-6

        def jacobian(fun, n):
            cols = []
            for i in range(n):
                d = np.zeros(n)
                d[i] = eps
                cols.append((fun(d) - fun(-d)) / (2 * eps))
            return np.stack(cols, axis=-1)

        r0 = residuals(np.zeros(n_params))
        J = jacobian(residuals, n_params)
        try:
            C = (float(r0 @ r0) / max(len(r0) - n_params, 1)) * np.linalg.inv(J.T @ J)
        except np.linalg.LinAlgError:
            return np.full(3, np.inf)
        G = jacobian(lambda w: self._to_angles(_exp_so3(w) @ R), 3)
        var = np.diag(G @ C[:3, :3] @ G.T)
        return np.sqrt(np.where(np.isfinite(var) & (var >= 0), var, np.inf))

    def _essential_sigma(self, R: np.ndarray, t: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
        """Sigmas of the five-parameter (R, direction of t) fit, from its Sampson residuals."""
        return self._angle_sigmas(R, essential_residuals(R, t, x1, x2, float(self.K[0, 0])), 5)

    def _pure_sigma(self, R: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
        """Sigmas of a pure rotation fitted to the tracks, from its reprojection residuals."""
        f = float(self.K[0, 0])
        x1, x2 = self._normalised(q0), self._normalised(q1)

        def residuals(w):
            p = x1 @ (_exp_so3(w) @ R).T
            return f * ((p[:, :2] / p[:, 2:3]) - x2[:, :2]).ravel()

        return self._angle_sigmas(R, residuals, 3)

    def camera_rotation(self, q0: np.ndarray, q1: np.ndarray) -> tuple[np.ndarray, int, str, np.ndarray] | None:
        """R (x_k+1 = R x_k + t, camera axes), its inlier count, model and the (dtheta, dpitch, droll)
        standard deviations, or None."""
        if len(q0) < self.min_inliers:
            return None
        try:
            # The pure-rotation test needs pure_inliers (70 %) of the tracks on one homography; at that
            # share 200 four-point samples all miss an outlier-free one with probability
            # (1 - 0.7^4)^200 < 1e-23, so the cap only cuts short the pairs that fail the test anyway.
            H, hmask = cv2.findHomography(q0, q1, cv2.RANSAC, 1.0, maxIters=200)
            if H is not None and hmask is not None and hmask.mean() >= self.pure_inliers:
                M = self.K_inv @ H @ self.K
                d = np.linalg.det(M)
                if d > 0:
                    M = M / np.cbrt(d)
                    R = _nearest_rotation(M)
                    if np.abs(M - R).max() < self.pure_tol:
                        return R, int(hmask.sum()), "rotation", self._pure_sigma(R, q0[hmask.ravel() > 0],
                                                                                 q1[hmask.ravel() > 0])
        except cv2.error:  # a degenerate sample (all tracks on a line, ...)
            return None
        found = self.essential(q0, q1)
        if found is None:
            return None
        E, mask = found
        n = int(mask.sum())
        R1, R2, t = cv2.decomposeEssentialMat(E)
        R = R1 if _angle(R1) <= _angle(R2) else R2
        keep = mask.ravel() > 0
        x1, x2 = self._normalised(q0[keep]), self._normalised(q1[keep])
        return R, n, "essential", self._essential_sigma(R, t.ravel(), x1, x2)

    def essential(self, q0: np.ndarray, q1: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """The essential matrix of tracks q0 -> q1 (RANSAC at ransac_px) and its inlier mask, or None
        when OpenCV finds none or fewer than min_inliers tracks agree."""
        try:
            E, mask = cv2.findEssentialMat(q0, q1, self.K, cv2.USAC_DEFAULT, 0.999, self.ransac_px)
        except cv2.error:  # a degenerate sample (all tracks on a line, ...)
            return None
        if E is None or E.shape[0] < 3 or mask is None or int(mask.sum()) < self.min_inliers:
            return None
        return E[:3], mask

    def _normalised(self, q: np.ndarray) -> np.ndarray:
        return np.hstack([q, np.ones((len(q), 1))]) @ self.K_inv.T

    def estimate(self, prev: np.ndarray, cur: np.ndarray) -> RotationEstimate | None:
        """The rotation from frame `prev` to frame `cur` (8-bit images), or None."""
        q0, q1 = self.tracks(prev, cur)
        found = self.camera_rotation(q0, q1)
        if found is None:
            return None
        R, n, model, sigma = found
        if not np.all(np.isfinite(R)) or _angle(R) > self.max_angle:
            return None
        yaw, pitch, roll = self._to_angles(R)  # camera k+1 in camera k, in vehicle axes
        return RotationEstimate(float(yaw), float(pitch), float(roll), n, model, tuple(float(v) for v in sigma))

    def estimate_pairs(self, pairs, pool) -> list[RotationEstimate | None]:
        """estimate() of every (prev, cur) pair over the executor `pool`, keeping only the precise ones
        (None for a pair without a previous frame, refused, or above max_sigma)."""
        def one(ab):
            if ab[0] is None:
                return None
            e = self.estimate(*ab)
            return e if e is not None and e.precise(self.max_sigma) else None

        return list(pool.map(one, pairs))


@contextlib.contextmanager
def pair_threads(workers: int):
    """A thread pool for ImageRotation.estimate over many pairs. With more than one worker, OpenCV's
    own thread pool is switched off meanwhile (restored after): on a 16-core host, 16 Python threads
    over single-threaded OpenCV gave 221 pairs/s against 136 with OpenCV's threads on as well
    (KITTI 07, benchmarks/bench_rotation.py)."""
    from concurrent.futures import ThreadPoolExecutor

    previous = cv2.getNumThreads()
    if workers > 1:
        cv2.setNumThreads(1)
    try:
        with ThreadPoolExecutor(max_workers=max(1, int(workers))) as pool:
            yield pool
    finally:
        cv2.setNumThreads(previous)


def direction_of_travel_pitch(images, K, max_pairs: int = 60, min_flow_px: float = 2.0,
                              min_pairs: int = 10) -> tuple[float, int] | None:
    """The camera's pitch as its own frames show it: the median elevation of the direction of travel.

    For consecutive 8-bit frames of ``images`` (an iterable, at most ``max_pairs`` + 1 read), each
    pair's tracked corners give an essential matrix and the camera's motion direction ``c`` in the
    first frame's axes (``cv2.recoverPose``); a pair whose median corner flow is under ``min_flow_px``
    pins no direction and is skipped. The vehicle drives along the road, so ``atan2(-c_y, c_z)`` is the
    camera's downward pitch relative to the road, as :func:`egoga.datasets.kitti.estimate_pitch` takes
    it from ground truth. On KITTI this image estimate reads 0.003-0.009 rad lower than the ground
    truth's (docs/PERFORMANCE.md), too coarse to replace it but enough to tell a mounting 1.5 deg off.
    Returns ``(pitch, pairs used)``, or None with fewer than ``min_pairs`` usable pairs.
    """
    rot = ImageRotation(K, np.eye(3))
    elevations = []
    prev = None
    for i, img in enumerate(images):
        if i > max_pairs:
            break
        if prev is not None:
            q0, q1 = rot.tracks(prev, img)
            found = None
            if len(q0) >= rot.min_inliers and np.median(np.linalg.norm(q1 - q0, axis=1)) >= min_flow_px:
                found = rot.essential(q0, q1)
            if found is not None:
                try:
                    _, R, t, _ = cv2.recoverPose(found[0], q0, q1, rot.K, mask=found[1])
                except cv2.error:
                    R = None
                if R is not None:
                    c = (-R.T @ t).ravel()  # the second camera's centre in the first camera's axes
                    if c[2] > 0:
                        elevations.append(math.atan2(-c[1], math.hypot(c[0], c[2])))
        prev = img
    if len(elevations) < min_pairs:
        return None
    return float(np.median(elevations)), len(elevations)
