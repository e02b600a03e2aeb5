"""SE(2)/SE(3) helpers and the conversion between KITTI camera poses and planar vehicle motion.

Frames follow ``shared/CONVENTIONS.md``:

* vehicle frame: REP-103 (x forward, y left, z up), origin on the road straight below the camera;
* KITTI camera frame (cam0): x right, y down, z forward; ``T_world_cam`` maps camera_k -> world,
  world being camera 0 at frame 0.

A planar motion ``M_k = (dx, dy, dtheta)`` is the pose of vehicle frame k+1 in vehicle frame k, so a
trajectory is ``T_k+1 = T_k * M_k``. Poses are rows ``(x, y, yaw)``, radians throughout.

Pure numpy: nothing here needs the C++ extension.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from egoga.errors import ConfigError

__all__ = [
    "R_VEHICLE_CAMERA_LEVEL",
    "T_vehicle_camera",
    "MAX_ROAD_PITCH",
    "align_axes",
    "check_road_mounting",
    "compose_motions",
    "invert_se3",
    "kitti_to_vehicle_motions",
    "kitti_to_vehicle_rotations",
    "kitti_to_vehicle_poses",
    "level_mounting_rotation",
    "leaky_sum",
    "lift_to_kitti",
    "project_se3_to_se2",
    "relative_motions",
    "rotation_angles",
    "rotation_matrix",
    "se2_from_matrix",
    "se2_matrix",
    "se3_from_se2",
    "to_homogeneous",
    "vehicle_to_kitti",
    "wrap_angle",
]

#: Rotation vehicle <- camera of a level camera looking straight ahead: its columns are the camera's
#: x (right), y (down) and z (forward) axes expressed in the vehicle frame.
R_VEHICLE_CAMERA_LEVEL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
R_VEHICLE_CAMERA_LEVEL.setflags(write=False)


def wrap_angle(angle: ArrayLike) -> np.ndarray:
    """Wrap angles (radians) to [-pi, pi]."""
    a = np.asarray(angle, dtype=float)
    return np.arctan2(np.sin(a), np.cos(a))


def _as_poses2(poses: ArrayLike, name: str) -> np.ndarray:
    """Planar poses or motions (N, 3) as floats, checked finite: a NaN would reach an SVD (align_se2)
    as a LinAlgError, or every sum as a NaN metric."""
    p = np.asarray(poses, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ConfigError(f"{name}: expected an array of shape (N, 3) (x, y, yaw), got {p.shape}")
    bad = np.flatnonzero(~np.all(np.isfinite(p), axis=1))
    if bad.size:
        raise ConfigError(f"{name}: row {int(bad[0])} of {len(p)} is not finite ({p[bad[0]].tolist()})")
    return p


def se2_matrix(x: ArrayLike, y: ArrayLike, yaw: ArrayLike) -> np.ndarray:
    """Homogeneous SE(2) matrix (3x3, or (..., 3, 3) for array arguments) of a planar pose."""
    x, y, yaw = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (x, y, yaw)))
    c, s = np.cos(yaw), np.sin(yaw)
    m = np.zeros(x.shape + (3, 3))
    m[..., 0, 0], m[..., 0, 1], m[..., 0, 2] = c, -s, x
    m[..., 1, 0], m[..., 1, 1], m[..., 1, 2] = s, c, y
    m[..., 2, 2] = 1.0
    return m


def se2_from_matrix(T: ArrayLike) -> np.ndarray:
    """``(x, y, yaw)`` of an SE(2) matrix (3x3 -> (3,), or (..., 3, 3) -> (..., 3))."""
    m = np.asarray(T, dtype=float)
    if m.shape[-2:] != (3, 3):
        raise ConfigError(f"expected SE(2) matrices of shape (..., 3, 3), got {m.shape}")
    return np.stack([m[..., 0, 2], m[..., 1, 2], np.arctan2(m[..., 1, 0], m[..., 0, 0])], axis=-1)


def compose_motions(motions: ArrayLike, start: ArrayLike = (0.0, 0.0, 0.0)) -> np.ndarray:
    """Chain planar motions into poses: ``T_k+1 = T_k * M_k`` starting at ``start``.

    ``motions`` is (N-1, 3) rows ``(dx, dy, dtheta)``; returns (N, 3) poses ``(x, y, yaw)`` with yaw
    wrapped to [-pi, pi]. Exact closed form: in SE(2) the headings add, and each step's translation is
    the motion's rotated by the heading before it.
    """
    m = _as_poses2(motions, "motions")
    s = np.asarray(start, dtype=float)
    if s.shape != (3,):
        raise ConfigError(f"start: expected (x, y, yaw), got shape {s.shape}")
    yaw = s[2] + np.concatenate([[0.0], np.cumsum(m[:, 2])])  # unwrapped heading of frames 0..N-1
    c, sn = np.cos(yaw[:-1]), np.sin(yaw[:-1])
    x = s[0] + np.concatenate([[0.0], np.cumsum(c * m[:, 0] - sn * m[:, 1])])
    y = s[1] + np.concatenate([[0.0], np.cumsum(sn * m[:, 0] + c * m[:, 1])])
    return np.stack([x, y, wrap_angle(yaw)], axis=1)


def relative_motions(poses: ArrayLike) -> np.ndarray:
    """Motions between consecutive poses, the inverse of :func:`compose_motions`.

    ``poses`` is (N, 3); returns (N-1, 3) rows ``(dx, dy, dtheta)``, each the pose of frame k+1 in frame
    k, dtheta wrapped to [-pi, pi].
    """
    p = _as_poses2(poses, "poses")
    d = p[1:, :2] - p[:-1, :2]
    c, s = np.cos(p[:-1, 2]), np.sin(p[:-1, 2])
    dx = c * d[:, 0] + s * d[:, 1]
    dy = -s * d[:, 0] + c * d[:, 1]
    return np.stack([dx, dy, wrap_angle(p[1:, 2] - p[:-1, 2])], axis=1)


def se3_from_se2(x: ArrayLike, y: ArrayLike, yaw: ArrayLike) -> np.ndarray:
    """4x4 (or (..., 4, 4)) transform of a planar pose: translation (x, y, 0), rotation yaw about z."""
    x, y, yaw = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (x, y, yaw)))
    c, s = np.cos(yaw), np.sin(yaw)
    m = np.zeros(x.shape + (4, 4))
    m[..., 0, 0], m[..., 0, 1], m[..., 0, 3] = c, -s, x
    m[..., 1, 0], m[..., 1, 1], m[..., 1, 3] = s, c, y
    m[..., 2, 2] = 1.0
    m[..., 3, 3] = 1.0
    return m


def to_homogeneous(T: ArrayLike) -> np.ndarray:
    """Poses (N, 3, 4) or (N, 4, 4) (or a single 3x4 / 4x4) as homogeneous 4x4 matrices (float64)."""
    m = np.asarray(T, dtype=float)
    if m.ndim < 2 or m.shape[-1] != 4 or m.shape[-2] not in (3, 4):
        raise ConfigError(f"expected poses of shape (..., 3, 4) or (..., 4, 4), got {m.shape}")
    if m.shape[-2] == 4:
        return m.copy()
    out = np.zeros(m.shape[:-2] + (4, 4))
    out[..., :3, :] = m
    out[..., 3, 3] = 1.0
    return out


def invert_se3(T: ArrayLike) -> np.ndarray:
    """Inverse of rigid transforms (4x4 or (..., 4, 4)) in closed form: (R, t) -> (R^T, -R^T t)."""
    m = to_homogeneous(T)
    R_t = np.swapaxes(m[..., :3, :3], -1, -2)
    out = np.zeros_like(m)
    out[..., :3, :3] = R_t
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", R_t, m[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def project_se3_to_se2(T: ArrayLike) -> np.ndarray:
    """Planar part of vehicle-frame transforms: ``(t_x, t_y, atan2(R[1,0], R[0,0]))`` per matrix."""
    m = to_homogeneous(T)
    return np.stack([m[..., 0, 3], m[..., 1, 3], np.arctan2(m[..., 1, 0], m[..., 0, 0])], axis=-1)


def level_mounting_rotation(pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """Rotation vehicle <- camera of a camera pitched and rolled relative to the road (test helper).

    ``R = Ry(pitch) @ Rx(roll) @ R_base`` with ``R_base`` the level mounting
    (:data:`R_VEHICLE_CAMERA_LEVEL`); a positive pitch tilts the optical axis down. The calibrated
    mounting itself comes from the C++ core; this numpy version exists for tests and synthetic data.
    """
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    Ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return Ry @ Rx @ R_VEHICLE_CAMERA_LEVEL


def T_vehicle_camera(R_vehicle_camera: ArrayLike, camera_height: float) -> np.ndarray:
    """Camera -> vehicle transform (4x4) of a camera mounted ``camera_height`` metres above the road.

    The vehicle frame's origin is on the road straight below the camera, so the translation is
    ``(0, 0, camera_height)``. ``R_vehicle_camera`` must be a rotation (orthonormal, det +1).
    """
    R = np.asarray(R_vehicle_camera, dtype=float)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise ConfigError(f"R_vehicle_camera: expected a finite 3x3 rotation, got shape {R.shape}")
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0.0:
        raise ConfigError("R_vehicle_camera is not a rotation (not orthonormal or det -1)")
    h = float(camera_height)
    if not np.isfinite(h) or h <= 0.0:  # at 0 every point of the road projects to the horizon
        raise ConfigError(f"camera_height must be a finite height above the road (> 0 m), got {camera_height}")
    T = np.eye(4)
    T[:3, :3] = R
    T[2, 3] = h
    return T


#: The largest mounting pitch and roll [rad] of a road camera (29 deg) that the commands describing one
#: by numbers take (``lut build``, ``calibrate lateral``; ``eval`` scores floor cameras too): KITTI's is
#: 0.019. Beyond it a camera sees hardly any road ahead (or only sky); such a value is degrees typed for
#: radians, or a camera looking down at a floor (pi/2), which a road mounting does not describe.
MAX_ROAD_PITCH = 0.5


def check_road_mounting(pitch: float, camera_height: float | None = None, roll: float = 0.0) -> None:
    """Refuse (ConfigError) a road camera's mounting out of range: a pitch or roll that is not finite or is
    over :data:`MAX_ROAD_PITCH` in size, a camera height (when given) that is not above the road."""
    for name, v in (("pitch", pitch), ("roll", roll)):
        if not (math.isfinite(float(v)) and abs(float(v)) <= MAX_ROAD_PITCH):
            raise ConfigError(f"camera {name} must be a finite angle of at most {MAX_ROAD_PITCH} rad "
                              f"({math.degrees(MAX_ROAD_PITCH):.0f} deg) either way [rad, not degrees], got {v!r}")
    if camera_height is not None and not (math.isfinite(float(camera_height)) and camera_height > 0):
        raise ConfigError(f"camera height must be a finite height above the road (> 0 m), got {camera_height!r}")


def _check_T_vc(T_vc: ArrayLike) -> np.ndarray:
    m = np.asarray(T_vc, dtype=float)
    if m.shape != (4, 4):
        raise ConfigError(f"T_vehicle_camera: expected a 4x4 transform, got shape {m.shape}")
    return m


def kitti_to_vehicle_motions(T_world_cam: ArrayLike, T_vehicle_camera: ArrayLike) -> np.ndarray:
    """Planar vehicle motions (N-1, 3) between consecutive KITTI camera poses.

    ``T_vk_vk1 = T_v_c * inv(T_w_ck) * T_w_ck1 * T_c_v``, projected onto SE(2) (the out-of-plane part
    of the motion, e.g. on a slope, is dropped). ``T_world_cam`` is (N, 3, 4) or (N, 4, 4).
    """
    T_w_c = to_homogeneous(T_world_cam)
    if T_w_c.ndim != 3:
        raise ConfigError(f"T_world_cam: expected (N, 3, 4) or (N, 4, 4), got {np.shape(T_world_cam)}")
    T_v_c = _check_T_vc(T_vehicle_camera)
    T_c_v = invert_se3(T_v_c)
    T_ck_ck1 = invert_se3(T_w_c[:-1]) @ T_w_c[1:]
    return project_se3_to_se2(T_v_c @ T_ck_ck1 @ T_c_v).reshape(-1, 3)


def rotation_matrix(yaw: ArrayLike, pitch: ArrayLike, roll: ArrayLike) -> np.ndarray:
    """``Rz(yaw) Ry(pitch) Rx(roll)``, shape (..., 3, 3): the vehicle-frame rotation that
    :func:`rotation_angles` splits (pitch down positive, roll left side up)."""
    return _rot(2, yaw) @ _rot(1, pitch) @ _rot(0, roll)


def rotation_angles(R: ArrayLike) -> np.ndarray:
    """(yaw, pitch, roll) of vehicle-frame rotations ``R = Rz(yaw) Ry(pitch) Rx(roll)``, shape (..., 3)
    for rotations (..., 3, 3): the split of the core's Motion (pitch down positive, roll left side up)."""
    R = np.asarray(R, dtype=float)
    return np.stack([np.arctan2(R[..., 1, 0], R[..., 0, 0]), np.arcsin(np.clip(-R[..., 2, 0], -1.0, 1.0)),
                     np.arctan2(R[..., 2, 1], R[..., 2, 2])], axis=-1)


def kitti_to_vehicle_rotations(T_world_cam: ArrayLike, T_vehicle_camera: ArrayLike) -> np.ndarray:
    """(yaw, pitch, roll) changes (N-1, 3) of the vehicle between consecutive KITTI camera poses: the
    rotation of ``T_v_c * inv(T_w_ck) * T_w_ck1 * T_c_v`` split by :func:`rotation_angles`, as the image
    front end splits its own (egoga.rotation)."""
    T_w_c = to_homogeneous(T_world_cam)
    if T_w_c.ndim != 3:
        raise ConfigError(f"T_world_cam: expected (N, 3, 4) or (N, 4, 4), got {np.shape(T_world_cam)}")
    T_v_c = _check_T_vc(T_vehicle_camera)
    rel = T_v_c @ invert_se3(T_w_c[:-1]) @ T_w_c[1:] @ invert_se3(T_v_c)
    return rotation_angles(rel[:, :3, :3]).reshape(-1, 3)


def kitti_to_vehicle_poses(T_world_cam: ArrayLike, T_vehicle_camera: ArrayLike) -> np.ndarray:
    """Planar poses (N, 3) of vehicle k in the frame of vehicle 0.

    ``T_v0_vk = T_v_c * inv(T_w_c0) * T_w_ck * T_c_v``, projected onto SE(2). On a non-flat road this
    differs slightly from composing :func:`kitti_to_vehicle_motions` (each projection drops a different
    out-of-plane part).
    """
    T_w_c = to_homogeneous(T_world_cam)
    if T_w_c.ndim != 3 or len(T_w_c) == 0:
        raise ConfigError(
            f"T_world_cam: expected (N, 3, 4) or (N, 4, 4), N >= 1, got {np.shape(T_world_cam)}"
        )
    T_v_c = _check_T_vc(T_vehicle_camera)
    T_c0_ck = invert_se3(T_w_c[0]) @ T_w_c
    return project_se3_to_se2(T_v_c @ T_c0_ck @ invert_se3(T_v_c)).reshape(-1, 3)


def vehicle_to_kitti(poses: ArrayLike, T_vehicle_camera: ArrayLike) -> np.ndarray:
    """KITTI camera poses (N, 3, 4) of planar vehicle poses (N, 3): ``T_c0_ck = T_c_v * se3(pose_k) * T_v_c``.

    The first pose is the identity when ``poses[0]`` is zero, as KITTI files require.
    """
    p = _as_poses2(poses, "poses")
    T_v_c = _check_T_vc(T_vehicle_camera)
    # Conjugate (M - I) and add I back: the same value up to rounding, but a zero pose gives the
    # identity exactly rather than T_c_v * T_v_c (off by ~1e-16 for a pitched mounting).
    M_minus_I = se3_from_se2(p[:, 0], p[:, 1], p[:, 2]) - np.eye(4)
    T = invert_se3(T_v_c) @ M_minus_I @ T_v_c + np.eye(4)
    return T[:, :3, :]


def _rot(axis: int, angle: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations about the vehicle axis ``axis`` (0 = x, 1 = y, 2 = z)."""
    a = np.asarray(angle, dtype=float)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[..., axis, axis] = 1.0
    R[..., i, i] = c
    R[..., j, j] = c
    R[..., i, j] = -s
    R[..., j, i] = s
    return R


def leaky_sum(changes: ArrayLike, distances: ArrayLike, leak_per_m: float) -> np.ndarray:
    """Per-step changes of an angle whose running sum decays towards zero by ``leak_per_m`` per metre.

    ``out_k = changes_k - leak_per_m * distances_k * sum(out_0 .. out_k-1)``: the sum of ``out`` follows
    that of ``changes`` over short distances and forgets a constant bias b per step, settling at
    ``b / (leak_per_m * distance per step)`` instead of growing without bound. ``leak_per_m = 0`` returns
    ``changes`` unchanged; a standing vehicle (distance 0) leaks nothing.
    """
    c = np.asarray(changes, dtype=float).reshape(-1)
    d = np.asarray(distances, dtype=float).reshape(-1)
    lam = float(leak_per_m)
    if not (math.isfinite(lam) and 0.0 <= lam <= 1.0):
        raise ConfigError(f"leak_per_m must be a number in [0, 1] [1/m], got {leak_per_m!r}")
    if d.shape != c.shape:
        raise ConfigError(f"leaky_sum: need one distance per change ({c.shape}), got {d.shape}")
    if lam == 0.0:
        return c.copy()
    out = np.empty_like(c)
    total = 0.0
    for k in range(len(c)):
        out[k] = c[k] - lam * min(abs(d[k]), 1.0 / lam) * total
        total += out[k]
    return out


def align_axes(dtheta: ArrayLike, dpitch: ArrayLike, droll: ArrayLike, axes_pitch) -> tuple:
    """Per-step rotations ``Rz(dtheta) Ry(dpitch) Rx(droll)`` re-expressed in axes pitched by ``axes_pitch``.

    Each rotation R becomes ``Ry(a) R Ry(a)^T`` (a = ``axes_pitch`` [rad], down positive as the
    mounting's pitch; one number, or one per step), split again into (dtheta, dpitch, droll). To
    first order the roll change gains ``a * dtheta``, the yaw change loses ``a * droll`` and the pitch
    change is kept: a turn about an axis that is not the frame's z shows as a turn and a roll. Returns
    three arrays; a step with ``a = 0`` keeps its values exactly.
    """
    th = np.asarray(dtheta, dtype=float).reshape(-1)
    dp = np.asarray(dpitch, dtype=float).reshape(-1)
    dr = np.asarray(droll, dtype=float).reshape(-1)
    try:
        a = np.broadcast_to(np.asarray(axes_pitch, dtype=float), th.shape)
    except (TypeError, ValueError):
        raise ConfigError(f"axes_pitch must be a number in [-0.1, 0.1] [rad] or one per step ({th.shape}), "
                          f"got {axes_pitch!r}") from None
    if isinstance(axes_pitch, bool) or not np.all(np.isfinite(a) & (np.abs(a) <= 0.1)):
        raise ConfigError(f"axes_pitch must be a number in [-0.1, 0.1] [rad] or one per step, got {axes_pitch!r}")
    if dp.shape != th.shape or dr.shape != th.shape:
        raise ConfigError(f"align_axes: need as many pitch and roll changes as yaw changes ({th.shape}), "
                          f"got {dp.shape} and {dr.shape}")
    th, dp, dr = th.copy(), dp.copy(), dr.copy()
    on = a != 0.0
    if np.any(on):
        A = _rot(1, a[on])
        R = A @ rotation_matrix(th[on], dp[on], dr[on]) @ np.swapaxes(A, -1, -2)
        th[on], dp[on], dr[on] = rotation_angles(R).T
    return th, dp, dr


def lift_to_kitti(motions: ArrayLike, dpitch: ArrayLike, droll: ArrayLike, T_vehicle_camera: ArrayLike,
                  roll_leak_per_m: float = 0.0, axes_pitch=0.0) -> np.ndarray:
    """KITTI camera poses (N, 3, 4) of planar motions (N-1, 3) lifted to 3-D by the camera's attitude changes.

    Each step is ``D_k = [Rz(dtheta) Ry(dpitch) Rx(droll) | (dx, dy, 0)]`` in the vehicle frame of
    frame k, so the trajectory climbs and banks with the pitch and roll changes the search measured
    between consecutive frames (the plane genes, ``FrameResult.dpitch`` / ``droll``); the camera pose
    is ``T_c0_ck = T_c_v * (D_0 ... D_k-1) * T_v_c``, the identity for frame 0. With zero pitch and roll
    changes this equals :func:`vehicle_to_kitti` of the composed planar poses.

    ``roll_leak_per_m`` > 0 lets the accumulated roll decay towards level (:func:`leaky_sum` over each
    step's planar distance): a road's bank is bounded, while a small bias of the measured roll changes
    summed over kilometres would bank the trajectory without limit and turn every later turn into a
    climb (docs/PERFORMANCE.md, "The 3-D lift over whole sequences").

    ``axes_pitch`` (one number, or one per step) re-expresses each step's rotation first
    (:func:`align_axes`): the rotations the image measured are in its camera axes, and the written
    poses' axes (a ground truth's, through the mounting pitch estimated from it) may be pitched
    against them. KITTI's are, by about -0.0075 rad (``egoga.calibration.kitti_axes_pitch``). A step
    whose rotation the search found on the BEV, which the mounting defines, takes 0. The translations
    are kept: they are in the mounting's vehicle frame already.
    """
    m = _as_poses2(motions, "motions")
    dp = np.asarray(dpitch, dtype=float).reshape(-1)
    dr = np.asarray(droll, dtype=float).reshape(-1)
    if dp.shape != (len(m),) or dr.shape != (len(m),):
        raise ConfigError(f"lift_to_kitti: need one pitch and roll change per motion ({len(m)}), "
                          f"got {dp.shape} and {dr.shape}")
    T_v_c = _check_T_vc(T_vehicle_camera)
    th, dp, dr = align_axes(m[:, 2], dp, dr, axes_pitch)
    dr = leaky_sum(dr, np.hypot(m[:, 0], m[:, 1]), roll_leak_per_m)
    D = np.tile(np.eye(4), (len(m), 1, 1))
    D[:, :3, :3] = rotation_matrix(th, dp, dr)
    D[:, 0, 3] = m[:, 0]
    D[:, 1, 3] = m[:, 1]
    V = np.empty((len(m) + 1, 4, 4))
    V[0] = np.eye(4)
    for k in range(len(m)):
        V[k + 1] = V[k] @ D[k]
    T = invert_se3(T_v_c) @ (V - np.eye(4)) @ T_v_c + np.eye(4)  # exact identity for frame 0
    return T[:, :3, :]
