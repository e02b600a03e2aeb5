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
survive, or the rotation is implausible (over ``max_angle`` between two frames). The pipeline hands over
no pair of a frame without texture at the scale of :func:`coarse_texture_std` (sensor noise alone: two
frames of independent noise keep Lucas-Kanade's tracks where they started, and their fit is a
confident identity).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np

from egoga.errors import ConfigError, FrameError

#: The rotation genes of the core's Motion, in RotationPrior order.
GENES = ("dtheta", "dpitch", "droll")
#: A pair's direction of travel counts (RotationEstimate.travel_pitch) where its tracks moved at least this far
#: at the median [px], as in direction_of_travel_pitch: a shorter baseline pins no direction.
TRAVEL_MIN_FLOW_PX = 2.0
#: The camera's pitch from its frames' directions of travel needs this many of them (direction_of_travel_pitch,
#: and pipeline.frames_pitch over a run's pairs).
TRAVEL_MIN_PAIRS = 10


#: coarse_texture_std averages the frame over blocks of this many pixels a side (a KITTI BEV cell near the car
#: averages 4 x 4 samples, bev.supersample).
TEXTURE_BLOCK_PX = 4


def coarse_texture_std(image: np.ndarray, scene: np.ndarray | None = None, block: int = TEXTURE_BLOCK_PX) -> float:
    """The grey-level standard deviation of an 8-bit frame averaged over ``block`` x ``block`` pixels: the
    scene's texture with the sensor's noise averaged down by ``block`` (a frame of noise alone, 245 +- 3 grey
    levels, reads 0.75; KITTI's frames 40-70; a frame white but for a textured sky as much as its sky holds).
    `scene` (uint8, the frame's size, 0 where a pixel shows the vehicle): over the blocks wholly in the scene
    only (none: 0)."""
    h, w = image.shape[:2]
    keep = None if scene is None else scene != 0
    if h < block or w < block:
        pixels = image if keep is None else image[keep]
        return float(np.std(pixels)) if pixels.size else 0.0
    hb, wb = h - h % block, w - w % block
    small = cv2.resize(np.asarray(image, np.float32)[:hb, :wb], (w // block, h // block), interpolation=cv2.INTER_AREA)
    if keep is not None:
        small = small[keep[:hb, :wb].reshape(h // block, block, w // block, block).all(axis=(1, 3))]
    return float(small.std()) if small.size else 0.0


def travel_elevation(c) -> float:
    """The elevation [rad, down positive] of a direction of travel ``c`` in camera axes (x right, y down, z
    ahead): the camera's pitch against its motion, as both a pair's ``travel_pitch`` and
    direction_of_travel_pitch read it."""
    return math.atan2(-c[1], math.hypot(c[0], c[2]))


#: The road ahead that ImageRotation.road_distance tracks: (x forward, y left) corners on the nominal plane [m].
ROAD_CORNERS = ((5.0, 3.0), (5.0, -3.0), (25.0, -3.0), (25.0, 3.0))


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
    #: the translation [m] from the road points ahead, negative backwards (ImageRotation.road_distance), NaN if none
    distance: float = math.nan
    #: the pairs this estimate was measured over: 1 for its own pair, n for a share of a span of n pairs
    #: whose frames in between the front end could not use (split)
    span: int = 1
    #: the elevation of the pair's direction of travel in camera k's axes [rad, down positive: the camera's
    #: pitch against its motion, as direction_of_travel_pitch takes it], where the pair has a translation
    #: and its tracks moved at least TRAVEL_MIN_FLOW_PX at the median; NaN otherwise (and for a share)
    travel_pitch: float = math.nan

    def as_prior(self, genes=GENES, standstill: bool = False, distance: bool = False) -> tuple:
        """(dtheta, dpitch, droll) as ``Odometry.register_frame(rotation=...)`` takes it: NaN (the
        search finds it) for a gene not in ``genes``. With ``standstill``, a pure rotation (model
        "rotation": the camera did not translate) adds a fourth entry, True, and the core takes the
        pair as at rest (flag stationary). With ``distance``, a fifth entry holds the road points'
        translation length (NaN: none), which the core's speed gate then measures the search against."""
        angles = tuple(float(getattr(self, g)) if g in genes else math.nan for g in GENES)
        still = standstill and self.model == "rotation"
        if distance:
            return angles + (still, float(self.distance))
        return angles + (True,) if still else angles

    def share(self, fraction: float, pairs: int) -> RotationEstimate:
        """One pair's share of this estimate measured over ``pairs`` consecutive pairs: ``fraction`` of its
        rotation and distance (the pair's part of the span's time: the car turns and moves at about one
        rate over a short span, and the angles of a pair are small, so the shares compose to the whole to
        first order), the model, inliers and sigma of the whole span's fit kept."""
        if pairs < 1 or not 0.0 < fraction <= 1.0:
            raise ValueError(f"a share is a fraction in (0, 1] of a span of at least one pair, got {fraction!r} "
                             f"of {pairs}")
        f = float(fraction)
        return dataclasses.replace(self, dtheta=self.dtheta * f, dpitch=self.dpitch * f, droll=self.droll * f,
                                   distance=self.distance * f, span=pairs * self.span, travel_pitch=math.nan)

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


def _depths(R: np.ndarray, t: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """Depth z1 along each normalised ray x1 of camera k of the point seen at x2 in camera k+1
    (x_k+1 = R x_k + t): least squares of x2 x (R z1 x1 + t) = 0, in units of |t|."""
    a = np.cross(x2, x1 @ R.T)
    b = -np.cross(x2, np.broadcast_to(t, x2.shape))
    return np.einsum("ij,ij->i", a, b) / np.maximum(np.einsum("ij,ij->i", a, a), 1e-18)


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
        road_height: the camera's height over the road for ``road_distance`` [m] (None: no distance).
        scene_mask: the vehicle's own pixels, where no corner is taken and no track may end: a uint8 (H, W) mask
            of the frames, 0 where a pixel shows the vehicle (the camera's ``vehicle_rows`` and ``scene_mask``
            joined, ``CameraSpec.scene_pixels``); None: none.
    """

    def __init__(self, K, R_vehicle_camera, features: int = 1000, min_inliers: int = 30, ransac_px: float = 0.5,
                 fb_px: float = 0.5, pure_tol: float = 0.003, pure_inliers: float = 0.7, max_angle: float = 0.3,
                 max_sigma: float = math.radians(0.01), window_px: int = 11, levels: int = 3,
                 road_height: float | None = None, scene_mask: np.ndarray | None = None):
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
        if road_height is not None and not (math.isfinite(road_height) and road_height > 0):
            raise ConfigError(f"the camera height for the road distance must be positive, got {road_height}")
        self.road_height = None if road_height is None else float(road_height)
        if scene_mask is not None:
            scene_mask = np.asarray(scene_mask)
            if scene_mask.ndim != 2 or scene_mask.dtype != np.uint8 or not scene_mask.any():
                raise ConfigError("scene_mask must be a 2-D uint8 array, 0 where a pixel shows the vehicle, with some "
                                  f"scene left; got {scene_mask.dtype} of shape {scene_mask.shape}")
        self._scene = scene_mask
        self._road_masks: dict[tuple[int, int], np.ndarray] = {}

    @classmethod
    def for_camera(cls, camera, T_vehicle_camera, road_distance: bool = False, **options) -> ImageRotation:
        """From a resolved CameraSpec and its 4x4 mounting (egoga.config.resolve_camera / T_vehicle_camera).
        road_distance: each estimate also carries the translation's length from the road ahead at the
        camera's height (``road_distance``)."""
        K = np.array([[camera.fx, 0.0, camera.cx], [0.0, camera.fy, camera.cy], [0.0, 0.0, 1.0]])
        options.setdefault("scene_mask", camera.scene_pixels())
        return cls(K, np.asarray(T_vehicle_camera)[:3, :3], road_height=float(camera.height) if road_distance else None,
                   **options)

    def scene_mask(self, shape: tuple[int, int]) -> np.ndarray | None:
        """The uint8 mask of the scene for frames of `shape` (``scene_mask``, 0 where a pixel shows the vehicle);
        None without one. A frame of another size than the mask's is a FrameError."""
        if self._scene is not None and self._scene.shape != (int(shape[0]), int(shape[1])):
            raise FrameError("<frame>", f"the frame is {shape[1]}x{shape[0]} pixels, the camera's scene mask "
                                        f"{self._scene.shape[1]}x{self._scene.shape[0]}")
        return self._scene

    def tracks(self, prev: np.ndarray, cur: np.ndarray, mask: np.ndarray | None = None, quality: float = 0.01,
               min_distance: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
        """Corners of `prev` and where they are in `cur`, forward-backward checked: (N, 2) each. `mask`
        (uint8, nonzero where corners may be taken), `quality` (of the best corner) and `min_distance` [px]
        are Shi-Tomasi's."""
        q0, q1, _ = self._tracks(prev, cur, self.levels, mask, quality, min_distance)
        return q0, q1

    def _tracks(self, prev, cur, levels: int, mask=None, quality: float = 0.01,
                min_distance: float = 10.0) -> tuple[np.ndarray, np.ndarray, int]:
        """tracks() over a pyramid of `levels`, and the number of corners it started from (0 when too few
        to track)."""
        none = np.zeros((0, 2)), np.zeros((0, 2)), 0
        scene = self.scene_mask(prev.shape)
        if scene is not None:  # no corner on the vehicle's own pixels, and no track that ends on them
            mask = scene if mask is None else cv2.bitwise_and(mask, scene)
        try:
            p0 = cv2.goodFeaturesToTrack(prev, self.features, quality, min_distance, mask=mask, blockSize=7)
            if p0 is None or len(p0) < self.min_inliers:
                return none
            p1, ok = self._fb_track(prev, cur, p0, int(levels))
        except cv2.error:  # an image OpenCV cannot track in (too small for the window, ...): no estimate
            return none
        if scene is not None:  # the end's pixel, the image's edge for one beyond it
            end = np.floor(np.nan_to_num(p1[:, 0], nan=0.0, posinf=1e9, neginf=-1e9))
            col = np.clip(end[:, 0], 0, scene.shape[1] - 1).astype(int)
            row = np.clip(end[:, 1], 0, scene.shape[0] - 1).astype(int)
            ok &= scene[row, col] != 0
        return p0[ok, 0].astype(np.float64), p1[ok, 0].astype(np.float64), len(p0)

    def _fb_track(self, prev, cur, p0, levels: int) -> tuple[np.ndarray, np.ndarray]:
        """Lucas-Kanade of corners `p0` (N, 1, 2) from `prev` into `cur` over `levels` pyramid levels:
        where they are in `cur`, and which came back to within ``fb_px`` (raises cv2.error)."""
        lk = dict(winSize=(self.window_px, self.window_px), maxLevel=levels)
        p1, st, _ = cv2.calcOpticalFlowPyrLK(prev, cur, p0, None, **lk)
        pb, st2, _ = cv2.calcOpticalFlowPyrLK(cur, prev, p1, None, **lk)
        return p1, (st[:, 0] == 1) & (st2[:, 0] == 1) & (np.linalg.norm(pb - p0, axis=2)[:, 0] < self.fb_px)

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

    def camera_rotation(self, q0: np.ndarray, q1: np.ndarray) -> tuple | None:
        """R (x_k+1 = R x_k + t, camera axes), its inlier count, model, the (dtheta, dpitch, droll)
        standard deviations and the unit translation t (None for a pure rotation; its sign resolved by
        ``forward_sign`` only where the road distance is on), or None."""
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
                                                                                 q1[hmask.ravel() > 0]), None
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
        t = t.ravel()
        if self.road_height is not None:  # only the road distance needs the translation's sign
            t = self.forward_sign(R, t, x1, x2)
        return R, n, "essential", self._essential_sigma(R, t, x1, x2), t

    @staticmethod
    def forward_sign(R: np.ndarray, t: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
        """The unit translation +-t (x_k+1 = R x_k + t) that puts more of the normalised inliers x1 -> x2
        in front of both cameras (the essential matrix leaves its sign open)."""
        def in_front(tt):
            z1 = _depths(R, tt, x1, x2)
            z2 = (z1[:, None] * (x1 @ R.T) + tt)[:, 2]
            return int(((z1 > 0) & (z2 > 0)).sum())

        t = t / max(np.linalg.norm(t), 1e-18)
        return t if in_front(t) >= in_front(-t) else -t

    def road_mask(self, shape: tuple[int, int]) -> np.ndarray:
        """uint8 mask of the road ahead, 5-25 m forward and 3 m either side on the nominal plane (cached)."""
        key = (int(shape[0]), int(shape[1]))
        if key not in self._road_masks:
            mask = np.zeros(key, np.uint8)
            p = np.array([self.K @ (self.R_vc.T @ (np.array([x, y, 0.0]) - np.array([0.0, 0.0, self.road_height])))
                          for x, y in ROAD_CORNERS])
            if np.all(p[:, 2] > 0):  # else part of that road lies behind the camera: no mask (no distance)
                poly = np.clip(p[:, :2] / p[:, 2:3], -4.0 * max(key), 4.0 * max(key))
                cv2.fillConvexPoly(mask, np.rint(poly).astype(np.int32), 255)
            scene = self.scene_mask(key)
            if scene is not None:  # the vehicle's own pixels are no road
                mask = cv2.bitwise_and(mask, scene)
            self._road_masks[key] = mask
        return self._road_masks[key]

    def road_distance(self, q0: np.ndarray, q1: np.ndarray, R: np.ndarray, t: np.ndarray,
                      shape: tuple[int, int]) -> float:
        """The translation [m] of a pair with rotation R and unit translation t (camera axes, the sign
        that puts the tracks in front: ``forward_sign``), from its tracks q0 -> q1 (images of `shape`)
        that start on the road ahead (``road_mask``): triangulated with (R, t), those near their median
        height kept, a plane fitted (iterated least squares), and the camera height over the plane's
        distance; negative when the camera moved backwards along the vehicle's forward axis (reversing).
        This is the monocular cue of libviso2's VISO2-M, with no BEV. NaN when fewer than 8 such tracks
        remain. A car ahead hides part of the road but does not lie on the plane, so it does not scale the
        result as it does the BEV search (KITTI 06 with a car 10-15 m ahead: 1.07 of the ground truth's
        path, as without it)."""
        if self.road_height is None or len(q0) == 0:
            return math.nan
        m = self.road_mask(shape)
        iy = np.clip(np.rint(q0[:, 1]).astype(int), 0, m.shape[0] - 1)
        ix = np.clip(np.rint(q0[:, 0]).astype(int), 0, m.shape[1] - 1)
        inside = m[iy, ix] > 0
        r0, r1 = q0[inside], q1[inside]
        if len(r0) < 10:
            return math.nan
        x1, x2 = self._normalised(r0), self._normalised(r1)
        z1 = _depths(R, t, x1, x2)
        X = z1[:, None] * x1  # points in camera k (unit baseline)
        P = X @ R.T + t
        with np.errstate(divide="ignore", invalid="ignore"):
            back = float(self.K[0, 0]) * np.linalg.norm(P[:, :2] / P[:, 2:3] - x2[:, :2], axis=1)
        X = X[(z1 > 0) & (P[:, 2] > 0) & (back < 0.5)]
        up = self.R_vc.T @ np.array([0.0, 0.0, 1.0])
        h = -(X @ up)
        X = X[np.abs(h - np.median(h)) < 0.1 * np.median(h)] if len(X) else X
        if len(X) < 8:
            return math.nan
        A = np.hstack([X, np.ones((len(X), 1))])
        plane = np.zeros(4)
        for _ in range(3):
            plane = np.linalg.svd(A)[2][-1]
            plane = plane / np.linalg.norm(plane[:3])
            res = A @ plane
            inl = np.abs(res) < 2.5 * (1.4826 * np.median(np.abs(res)) + 1e-12)
            if inl.sum() > 8:
                A = A[inl]
        d = abs(float(plane[3]))
        if not d > 0:
            return math.nan
        # camera k+1's centre in camera k is -R^T t: its side of the vehicle's forward axis is the sign
        ahead = float(np.dot(self.R_vc.T @ np.array([1.0, 0.0, 0.0]), -R.T @ t))
        return math.copysign(self.road_height / d, ahead)

    #: prewarped_road_distance's guesses of the pair's translation [m] (a factor 2 apart: 0.25 m is 2.5 m/s at
    #: 10 Hz, 4 m 10 m/s at 2.5 Hz), ...
    PREWARP_GUESSES = (0.25, 0.5, 1.0, 2.0, 4.0)
    #: ... the corners it tracks on the road ahead, ...
    PREWARP_CORNERS = 400
    #: ... and how close the distance must come back to the translation it was warped with.
    PREWARP_FIXED = 0.05
    #: The warped frame's residual flow is small: two pyramid levels above it, and the rows tracked start
    #: this many pixels above the road ahead [px].
    PREWARP_LEVELS = 2
    PREWARP_MARGIN = 32

    def _road_homography(self, R: np.ndarray, t: np.ndarray, s: float) -> np.ndarray:
        """The homography of the road plane at the camera's height (pixels of camera k to camera k+1) for
        rotation R and the translation s t (x_k+1 = R x_k + s t, t a unit vector in camera axes)."""
        n_down = -(self.R_vc.T @ np.array([0.0, 0.0, 1.0]))
        return self.K @ (R + (s / self.road_height) * np.outer(t, n_down)) @ self.K_inv

    def _prewarped_distance_at(self, prev_rows, cur, top: int, p0, R, t, s) -> tuple[float, int]:
        """The road distance from corners `p0` of `prev_rows` (the previous frame's rows from `top` on)
        tracked in `cur` warped onto them by the road's homography at translation `s`, and the number of
        tracks it used (forward-backward checked)."""
        H = self._road_homography(R, t, s)
        shift = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, float(top)], [0.0, 0.0, 1.0]])
        size = (cur.shape[1], cur.shape[0] - top)
        try:
            warped = cv2.warpPerspective(cur, H @ shift, size, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
            p1, ok = self._fb_track(prev_rows, warped, p0, self.PREWARP_LEVELS)
        except cv2.error:
            return math.nan, 0
        if int(ok.sum()) < 10:
            return math.nan, int(ok.sum())
        q0 = p0[ok, 0].astype(np.float64) + (0.0, top)
        q1 = cv2.perspectiveTransform((p1[ok, 0].astype(np.float64) + (0.0, top)).reshape(1, -1, 2), H)[0]
        return self.road_distance(q0, q1, R, t, (cur.shape[0], cur.shape[1])), len(q0)

    def prewarped_road_distance(self, prev: np.ndarray, cur: np.ndarray, R: np.ndarray, t: np.ndarray) -> float:
        """road_distance() for a pair whose road corners the plain tracks lost, NaN if it finds none.

        The road ahead moves fast and stretches: at 2.5 Hz and 3 m a pair a point 7 m ahead moves some
        100 px and grows by half, which Lucas-Kanade cannot follow, and a road of little texture gives
        too few corners among the frame's. So corners are taken on the road ahead alone
        (``PREWARP_CORNERS``, at a lower quality), and `cur` is warped onto `prev` by the road's
        homography for the pair's rotation R and direction t at a guessed translation: the road's
        residual flow is then small and unstretched. Of the ``PREWARP_GUESSES``, the one that keeps the
        most tracks is refined (warped again at the distance it gave, up to three times); the distance is
        kept only when it comes back to the translation it was warped with to ``PREWARP_FIXED``. That
        check is what refuses a road that does not pin the motion (texture only across it: the tracks then
        hold still at any guess, the most of them at the smallest), and it does so only because such
        tracks drift by more than that from warp to warp (5-20 % on a rendered road striped along the
        drive), not by a measure of the texture. Only the rows from just above the road ahead down are
        warped and tracked."""
        if self.road_height is None:
            return math.nan
        mask = self.road_mask(prev.shape)
        rows = np.flatnonzero(mask.any(axis=1))
        if len(rows) == 0:
            return math.nan
        top = max(int(rows[0]) - self.PREWARP_MARGIN, 0)
        try:
            p0 = cv2.goodFeaturesToTrack(prev[top:], self.PREWARP_CORNERS, 0.001, 7.0, mask=mask[top:], blockSize=7)
        except cv2.error:
            return math.nan
        if p0 is None or len(p0) < 10:
            return math.nan
        prev_rows = np.ascontiguousarray(prev[top:])
        best = max((self._prewarped_distance_at(prev_rows, cur, top, p0, R, t, s) for s in self.PREWARP_GUESSES),
                   key=lambda dn: dn[1] if math.isfinite(dn[0]) else -1)
        d = best[0]
        for _ in range(3):
            if not (math.isfinite(d) and abs(d) > 0.05):
                return math.nan
            again, _n = self._prewarped_distance_at(prev_rows, cur, top, p0, R, t, abs(d))
            if not math.isfinite(again):
                return math.nan
            fixed = abs(abs(again) - abs(d)) < self.PREWARP_FIXED * abs(d)
            d = again
            if fixed:
                return d
        return math.nan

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
        """The rotation from frame `prev` to frame `cur` (8-bit images), or None.

        A pair the configured pyramid cannot follow is tracked once more over ``RETRY_LEVELS`` more
        levels, and the more precise of the two estimates kept. Lucas-Kanade follows a flow of about
        its half-window times 2^(levels+1) pixels: some 75 px with the default 11 px and 3 levels. A
        turn at a low frame rate moves the image further (KITTI at 2.5 Hz: up to 180 px, about 12 deg a
        pair), and most tracks are lost; the deeper pyramid follows 300 px. The second try is made when
        the first gives no estimate or one above ``max_sigma`` *and* kept fewer than ``RETRY_BELOW``
        of its corners: on KITTI at 5 and 2.5 Hz the pairs that needed it kept 1-11 %, while a pair
        that is imprecise for other reasons keeps more (the synthetic road's frames, all just above
        their 0.01 deg gate: 29-46 %) and a deeper pyramid would not mend it. Where the shallow pyramid
        holds, the deep one is no better (its coarsest levels are a few rows high): on the KITTI subsets
        at 10 Hz no pair takes the second try, and over 5 levels the yaw would be as close
        (docs/PERFORMANCE.md)."""
        return self._with_road_distance(prev, cur, *self._best_estimate(prev, cur))

    def _best_estimate(self, prev, cur, max_pairs: int = 1) -> tuple[RotationEstimate | None, tuple | None]:
        """estimate() before the prewarped road distance: the estimate kept and its (R, unit t) or None."""
        first, kept, geometry = self._estimate_at(prev, cur, self.levels, max_pairs)
        deeper = min(self.levels + self.RETRY_LEVELS, 6)
        if not ((first is not None and first.precise(self.max_sigma)) or deeper == self.levels
                or kept >= self.RETRY_BELOW):
            second, _, second_geometry = self._estimate_at(prev, cur, deeper, max_pairs)
            if second is not None and (first is None or second.sigma[0] < first.sigma[0]):
                first, geometry = second, second_geometry
        return first, geometry

    def _with_road_distance(self, prev, cur, e: RotationEstimate | None, geometry) -> RotationEstimate | None:
        """`e` with the prewarped road distance where the plain tracks lost the road ahead."""
        if e is None or geometry is None or self.road_height is None or math.isfinite(e.distance):
            return e
        return dataclasses.replace(e, distance=float(self.prewarped_road_distance(prev, cur, *geometry)))

    #: estimate()'s second try tracks over this many more pyramid levels (at most 6 in all) ...
    RETRY_LEVELS = 2
    #: ... when the first kept fewer than this share of its corners.
    RETRY_BELOW = 0.25

    def _estimate_at(self, prev: np.ndarray, cur: np.ndarray, levels: int,
                     max_pairs: int = 1) -> tuple[RotationEstimate | None, float, tuple | None]:
        """estimate() over a pyramid of `levels` with the plain tracks' road distance, the share of the
        corners it kept (1 when there were too few corners to track: a deeper pyramid finds no more), and
        the pair's (R, unit t) where it has a translation (else None). `max_pairs`: the frames lie that many
        intervals apart (a span), and the rotation may be that many times ``max_angle``."""
        q0, q1, corners = self._tracks(prev, cur, levels)
        kept = len(q0) / corners if corners else 1.0
        found = self.camera_rotation(q0, q1)
        if found is None:
            return None, kept, None
        R, n, model, sigma, t = found
        if not np.all(np.isfinite(R)) or _angle(R) > self.max_angle * max_pairs:
            return None, kept, None
        yaw, pitch, roll = self._to_angles(R)  # camera k+1 in camera k, in vehicle axes
        dist = self.road_distance(q0, q1, R, t, prev.shape) if t is not None else math.nan
        travel = math.nan
        if t is not None and np.median(np.linalg.norm(q1 - q0, axis=1)) >= TRAVEL_MIN_FLOW_PX:
            c = -R.T @ t  # camera k+1's centre in camera k's axes, along the line of travel either way
            c = c if c[2] >= 0 else -c
            travel = travel_elevation(c)
        return (RotationEstimate(float(yaw), float(pitch), float(roll), n, model, tuple(float(v) for v in sigma),
                                 float(dist), travel_pitch=float(travel)), kept, None if t is None else (R, t))

    def precise_estimate(self, prev: np.ndarray, cur: np.ndarray, max_pairs: int = 1) -> RotationEstimate | None:
        """estimate(), kept only when it is precise (at most ``max_sigma``): what the search is handed.
        `max_pairs`: the two frames lie that many intervals apart (egoga.pipeline's spans over frames
        without texture)."""
        e, geometry = self._best_estimate(prev, cur, max_pairs)
        if e is None or not e.precise(self.max_sigma):
            return None  # refused: no prewarp spent on it
        return self._with_road_distance(prev, cur, e, geometry)

    def estimate_pairs(self, pairs, pool) -> list[RotationEstimate | None]:
        """precise_estimate() of every (prev, cur) pair over the executor `pool` (None for a pair without
        a previous frame, refused, or above max_sigma)."""
        return list(pool.map(lambda ab: None if ab[0] is None else self.precise_estimate(*ab), pairs))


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


def direction_of_travel_pitch(images, K, max_pairs: int = 60, min_flow_px: float = TRAVEL_MIN_FLOW_PX,
                              min_pairs: int = TRAVEL_MIN_PAIRS,
                              scene: np.ndarray | None = None) -> tuple[float, int] | None:
    """The camera's pitch as its own frames show it: the median elevation of the direction of travel.

    For consecutive 8-bit frames of ``images`` (an iterable, at most ``max_pairs`` + 1 read), each
    pair's tracked corners give an essential matrix and the camera's motion direction ``c`` in the
    first frame's axes (``cv2.recoverPose``); a pair whose median corner flow is under ``min_flow_px``
    pins no direction and is skipped. The vehicle drives along the road, so ``atan2(-c_y, c_z)`` is the
    camera's downward pitch relative to the road, as :func:`egoga.datasets.kitti.estimate_pitch` takes
    it from ground truth. On KITTI this image estimate reads 0.003-0.009 rad lower than the ground
    truth's (docs/PERFORMANCE.md), too coarse to replace it but enough to tell a mounting 1.5 deg off.
    `scene` (uint8 of the frames' size, 0 where a pixel shows the vehicle: a bonnet, ``CameraSpec.scene_pixels``)
    takes no corner there and keeps no track that ends there: a bonnet's tracks stand still, and pull the median
    flow of a pair under ``min_flow_px``.
    Returns ``(pitch, pairs used)``, or None with fewer than ``min_pairs`` usable pairs.
    """
    rot = ImageRotation(K, np.eye(3), scene_mask=scene)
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
                        elevations.append(travel_elevation(c))
        prev = img
    if len(elevations) < min_pairs:
        return None
    return float(np.median(elevations)), len(elevations)
