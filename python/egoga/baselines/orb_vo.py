"""Monocular feature VO: ORB matches, essential matrix, scale from the camera height (the VISO2-M idea).

On the raw image (not the BEV): ORB keypoints (Rublee et al., ICCV 2011), bucketed over a 16 x 8 grid as
libviso2 does so that the road keeps its share of them, brute-force Hamming
matching with Lowe's ratio test, ``cv2.findEssentialMat`` (Nister's five-point solver in OpenCV's
USAC loop; its classic RANSAC raised inside the solver on some noise-free synthetic pairs) and
``cv2.recoverPose`` (cheirality) give the rotation and the direction of the translation. Monocular VO
has no metric scale; as libviso2's mono odometry (Geiger et al., IV 2011) does, the inliers below the
horizon are triangulated, their heights below the camera along the calibrated road normal are voted on
with a Gaussian kernel, and the mode (the road) is scaled to the calibrated camera height. The camera
motion goes to the vehicle frame through the mounting, ``T_vk_vk1 = T_v_c T_ck_ck1 T_c_v``, and is
projected onto the plane.

``bev_mode == "image"`` (a camera looking straight down at a floor): the essential matrix of a
planar scene seen head-on is degenerate, so there the ORB matches are registered by a 2-D rotation +
translation (``cv2.estimateAffinePartial2D``, RANSAC; the scale it also estimates must stay within
5 % of 1 and is then dropped), which is the floor motion in pixels (one pixel = ``res`` metres).

Fallback (previous motion): too few matches or inliers, too little ground support, an implausible
result. Not done: no bundle adjustment, no keyframes, no local map: every pair on its own.
"""

from __future__ import annotations

import cv2
import numpy as np

from egoga.baselines._common import Baseline, motion_from_pixel_warp
from egoga.trajectory import invert_se3, project_se3_to_se2


class OrbVo(Baseline):
    """ORB + five-point RANSAC + ground-plane scale, pair by pair.

    Attributes:
        n_features, fast_threshold: ORB keypoints per frame and FAST corner threshold (grey levels; 10
            instead of OpenCV's 20 so that smooth road texture gets keypoints too).
        buckets: (columns, rows) of cells over the image; each keeps its strongest keypoints, at most
            ``n_features`` over all of them, out of ``4 n_features`` detected.
        ratio: Lowe's ratio test on the two nearest Hamming neighbours.
        ransac_px: RANSAC threshold (epipolar distance, pixels; 0.5 beat 1.0 on synthetic and KITTI 06).
        min_matches, min_inliers, min_ground: below these the pair falls back.
        below_horizon_deg: ground candidates look at least this far below the horizon.
        ground_sigma: relative width of the height vote (a fraction of the height).
    """

    name = "orb_vo"
    description = "monocular ORB + essential matrix (RANSAC), scale from the camera height over the road"
    n_features = 3000
    buckets = (16, 8)
    fast_threshold = 10
    ratio = 0.8
    ransac_px = 0.5
    min_matches = 30
    min_inliers = 20
    min_ground = 10
    below_horizon_deg = 3.0
    ground_sigma = 0.05
    max_scale_change = 0.05

    def __init__(self, dataset, config):
        super().__init__(dataset, config)
        cam = self.camera
        self.K = np.array([[cam.fx, 0.0, cam.cx], [0.0, cam.fy, cam.cy], [0.0, 0.0, 1.0]])
        self.up_camera = self.T_vehicle_camera[:3, :3].T @ np.array([0.0, 0.0, 1.0])  # road normal, camera frame
        self.orb = cv2.ORB_create(nfeatures=4 * self.n_features, fastThreshold=self.fast_threshold)
        self.matcher = cv2.BFMatcher(cv2.NORM_HAMMING)

    def prepare(self, image: np.ndarray):
        # Bucketing (as libviso2): the strongest keypoints of each cell, so that the road gets its share.
        keypoints = sorted(self.orb.detect(image, None), key=lambda k: -k.response)
        cols, rows = self.buckets
        cap = -(-self.n_features // (cols * rows))
        count = np.zeros((rows, cols), dtype=int)
        kept = []
        for k in keypoints:
            r, c = int(k.pt[1] * rows / image.shape[0]), int(k.pt[0] * cols / image.shape[1])
            if count[r, c] < cap:
                count[r, c] += 1
                kept.append(k)
        keypoints, descriptors = self.orb.compute(image, kept)
        return np.array([k.pt for k in keypoints], dtype=np.float64).reshape(-1, 2), descriptors

    def _matches(self, prev, cur) -> tuple[np.ndarray, np.ndarray]:
        (p0, d0), (p1, d1) = prev, cur
        if d0 is None or d1 is None or len(d0) < 2 or len(d1) < 2:
            return np.zeros((0, 2)), np.zeros((0, 2))
        pairs = [m for m in self.matcher.knnMatch(d0, d1, k=2) if len(m) == 2]
        good = [a for a, b in pairs if a.distance < self.ratio * b.distance]
        return p0[[m.queryIdx for m in good]].reshape(-1, 2), p1[[m.trainIdx for m in good]].reshape(-1, 2)

    def estimate(self, prev, cur, prior, dt):
        p0, p1 = self._matches(prev, cur)
        if len(p0) < self.min_matches:
            return None, ["few_matches"]
        if self.camera.bev_mode == "image":
            return self._floor_motion(p0, p1)
        try:
            E, mask = cv2.findEssentialMat(p0, p1, self.K, cv2.USAC_DEFAULT, 0.999, self.ransac_px)
            if E is None or E.shape[0] < 3:
                return None, ["few_inliers"]
            # Triangulated inliers in camera k, in units of the (unit) baseline; 1e4 keeps far points too.
            n_in, R, t, mask, X = cv2.recoverPose(E[:3], p0, p1, self.K, distanceThresh=1e4, mask=mask)
        except cv2.error:  # a degenerate sample (e.g. all matches on a line) fails inside the solver
            return None, ["degenerate"]
        if n_in < self.min_inliers:
            return None, ["few_inliers"]
        keep = mask.ravel() > 0
        scale = self._ground_scale(X[:3, keep] / X[3, keep], p0[keep])
        if scale is None:
            return None, ["no_ground"]
        T_ck1_ck = np.eye(4)  # x_k+1 = R x_k + t
        T_ck1_ck[:3, :3], T_ck1_ck[:3, 3] = R, scale * t.ravel()
        T_vc = self.T_vehicle_camera
        return project_se3_to_se2(T_vc @ invert_se3(T_ck1_ck) @ invert_se3(T_vc)), []

    def _ground_scale(self, X: np.ndarray, pts: np.ndarray) -> float | None:
        """Calibrated height / the mode of the triangulated heights below the horizon, or None."""
        rays = np.linalg.solve(self.K, np.vstack([pts.T, np.ones(len(pts))]))
        below = self.up_camera @ rays < -np.sin(np.radians(self.below_horizon_deg)) * np.linalg.norm(rays, axis=0)
        h = -(self.up_camera @ X)[below]  # height of each point below the camera
        h = h[np.isfinite(h) & (h > 0)]
        if len(h) < self.min_ground:
            return None
        # VISO2-M: a Gaussian kernel vote; the densest height is the road. Objects on the road (cars,
        # kerbs, walls) stand above it, so the road is sought only among the points at least as far
        # below the camera as the median.
        votes = np.exp(-0.5 * ((h[:, None] - h[None, :]) / (self.ground_sigma * h[None, :])) ** 2).sum(axis=0)
        votes[h < np.median(h)] = -1.0
        best = h[np.argmax(votes)]
        road = np.abs(h - best) < 2.0 * self.ground_sigma * best
        if road.sum() < self.min_ground:
            return None
        return self.camera.height / float(np.median(h[road]))

    def _floor_motion(self, p0: np.ndarray, p1: np.ndarray):
        """Image mode: 2-D RANSAC rotation + translation of the floor (frame k pixel -> frame k+1 pixel)."""
        M, inliers = cv2.estimateAffinePartial2D(p0, p1, method=cv2.RANSAC, ransacReprojThreshold=2.0)
        if M is None or int(inliers.sum()) < self.min_inliers:
            return None, ["few_inliers"]
        scale = float(np.sqrt(abs(np.linalg.det(M[:, :2]))))
        if abs(scale - 1.0) > self.max_scale_change:
            return None, ["scale"]
        M[:, :2] /= scale
        return motion_from_pixel_warp(M, self.grid), []
