"""Tests of egoga.trajectory: SE(2)/SE(3) helpers and camera <-> vehicle conversion."""

from __future__ import annotations

import numpy as np
import pytest

from egoga import trajectory as tr
from egoga.errors import ConfigError
from egoga.formats import read_kitti_poses

H = 1.65


def _random_motions(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.stack([rng.uniform(0.0, 1.5, n), rng.normal(0.0, 0.05, n), rng.normal(0.0, 0.05, n)], axis=1)


def _matrix_chain(motions: np.ndarray, start=(0.0, 0.0, 0.0)) -> np.ndarray:
    T = tr.se2_matrix(*start)
    out = [tr.se2_from_matrix(T)]
    for m in motions:
        T = T @ tr.se2_matrix(*m)
        out.append(tr.se2_from_matrix(T))
    return np.array(out)


def _Ry(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def test_se2_matrix_round_trip_and_structure():
    rng = np.random.default_rng(1)
    p = np.stack([rng.normal(0, 10, 50), rng.normal(0, 10, 50), rng.uniform(-np.pi, np.pi, 50)], axis=1)
    M = tr.se2_matrix(p[:, 0], p[:, 1], p[:, 2])
    assert M.shape == (50, 3, 3)
    np.testing.assert_allclose(M[:, 2], np.tile([0.0, 0.0, 1.0], (50, 1)))
    np.testing.assert_allclose(np.linalg.det(M[:, :2, :2]), 1.0)
    np.testing.assert_allclose(tr.se2_from_matrix(M), p, atol=1e-12)
    np.testing.assert_allclose(tr.se2_from_matrix(tr.se2_matrix(1.0, 2.0, 0.5)), [1.0, 2.0, 0.5])


def test_compose_matches_matrix_products_and_relative_inverts_it():
    rng = np.random.default_rng(2)
    m = _random_motions(rng, 300)
    start = (3.0, -2.0, 2.5)
    poses = tr.compose_motions(m, start=start)
    ref = _matrix_chain(m, start)
    np.testing.assert_allclose(poses[:, :2], ref[:, :2], atol=1e-9)
    np.testing.assert_allclose(tr.wrap_angle(poses[:, 2] - ref[:, 2]), 0.0, atol=1e-12)
    np.testing.assert_allclose(tr.relative_motions(poses), m, atol=1e-9)
    assert poses.shape == (301, 3)
    np.testing.assert_allclose(poses[0], start)


def test_compose_wraps_yaw_and_relative_handles_the_seam():
    # a full left circle: 40 steps of 1 m turning 9 degrees -> yaw crosses +pi
    m = np.tile([1.0, 0.0, np.radians(9.0)], (40, 1))
    poses = tr.compose_motions(m)
    assert np.all(np.abs(poses[:, 2]) <= np.pi)
    assert np.any(poses[:, 2] < 0)  # wrapped past +pi
    np.testing.assert_allclose(poses[-1], [0.0, 0.0, 0.0], atol=1e-9)  # closed polygon
    np.testing.assert_allclose(tr.relative_motions(poses), m, atol=1e-12)
    # a left turn is positive yaw and moves to +y (REP-103)
    assert poses[5, 1] > 0 and poses[5, 2] > 0


def test_se3_from_se2_embeds_the_planar_pose():
    T = tr.se3_from_se2(1.0, -2.0, 0.3)
    S = tr.se2_matrix(1.0, -2.0, 0.3)
    np.testing.assert_allclose(T[:2, :2], S[:2, :2])
    np.testing.assert_allclose(T[:3, 3], [1.0, -2.0, 0.0])
    np.testing.assert_allclose(T[2], [0.0, 0.0, 1.0, 0.0])
    np.testing.assert_allclose(T[3], [0.0, 0.0, 0.0, 1.0])


def test_level_mounting_maps_camera_axes_to_vehicle_axes():
    R = tr.level_mounting_rotation()
    np.testing.assert_array_equal(R, [[0, 0, 1], [-1, 0, 0], [0, -1, 0]])
    # conventions: x_vehicle = z_cam, y_vehicle = -x_cam, z_vehicle = -y_cam
    np.testing.assert_allclose(R @ [0, 0, 1], [1, 0, 0])
    np.testing.assert_allclose(R @ [1, 0, 0], [0, -1, 0])
    np.testing.assert_allclose(R @ [0, 1, 0], [0, 0, -1])


def test_positive_pitch_tilts_the_optical_axis_down_and_roll_keeps_it():
    R = tr.level_mounting_rotation(pitch=0.1)
    axis = R @ [0.0, 0.0, 1.0]
    assert axis[2] < 0 and axis[0] > 0
    np.testing.assert_allclose(axis, [np.cos(0.1), 0.0, -np.sin(0.1)], atol=1e-12)
    Rr = tr.level_mounting_rotation(roll=0.2)
    np.testing.assert_allclose(Rr @ [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], atol=1e-12)
    R2 = tr.level_mounting_rotation(0.05, -0.03)
    np.testing.assert_allclose(R2.T @ R2, np.eye(3), atol=1e-12)
    assert np.linalg.det(R2) == pytest.approx(1.0)


def test_T_vehicle_camera_puts_the_origin_on_the_road_below_the_camera():
    T = tr.T_vehicle_camera(tr.level_mounting_rotation(), H)
    np.testing.assert_allclose(T[:3, 3], [0.0, 0.0, H])
    # a road point 10 m ahead of a level camera is (0, h, 10) in the camera (y down)
    np.testing.assert_allclose(T @ [0.0, H, 10.0, 1.0], [10.0, 0.0, 0.0, 1.0])
    with pytest.raises(ConfigError):
        tr.T_vehicle_camera(np.eye(3) * 2.0, H)
    with pytest.raises(ConfigError):
        tr.T_vehicle_camera(np.diag([1.0, 1.0, -1.0]), H)  # reflection
    with pytest.raises(ConfigError):
        tr.T_vehicle_camera(np.eye(3), -1.0)


def test_kitti_right_turn_is_negative_yaw():
    # level camera: 1 m forward along z_cam, then +0.1 rad about y_cam (down): a right turn
    T_w_c = np.zeros((2, 3, 4))
    T_w_c[0, :, :3] = np.eye(3)
    T_w_c[1, :, :3] = _Ry(0.1)
    T_w_c[1, :, 3] = [0.0, 0.0, 1.0]
    m = tr.kitti_to_vehicle_motions(T_w_c, tr.T_vehicle_camera(tr.level_mounting_rotation(), H))
    np.testing.assert_allclose(m, [[1.0, 0.0, -0.1]], atol=1e-12)
    # lateral: moving along +x_cam (right) is -y in the vehicle frame
    T_w_c[1, :, :3] = np.eye(3)
    T_w_c[1, :, 3] = [0.5, 0.0, 0.0]
    m = tr.kitti_to_vehicle_motions(T_w_c, tr.T_vehicle_camera(tr.level_mounting_rotation(), H))
    np.testing.assert_allclose(m, [[0.0, -0.5, 0.0]], atol=1e-12)


@pytest.mark.parametrize("pitch,roll", [(0.0, 0.0), (0.03, -0.01), (-0.2, 0.05)])
def test_vehicle_to_kitti_to_vehicle_round_trip(pitch, roll):
    rng = np.random.default_rng(3)
    poses = tr.compose_motions(_random_motions(rng, 200))
    T_vc = tr.T_vehicle_camera(tr.level_mounting_rotation(pitch, roll), H)
    T_c0_ck = tr.vehicle_to_kitti(poses, T_vc)
    assert T_c0_ck.shape == (201, 3, 4)
    np.testing.assert_array_equal(T_c0_ck[0], np.eye(4)[:3])  # exactly identity
    np.testing.assert_allclose(tr.kitti_to_vehicle_poses(T_c0_ck, T_vc), poses, atol=1e-9)
    np.testing.assert_allclose(
        tr.kitti_to_vehicle_motions(T_c0_ck, T_vc), tr.relative_motions(poses), atol=1e-9
    )
    # (N, 4, 4) input gives the same motions
    np.testing.assert_allclose(
        tr.kitti_to_vehicle_motions(tr.to_homogeneous(T_c0_ck), T_vc),
        tr.kitti_to_vehicle_motions(T_c0_ck, T_vc),
        atol=0,
    )


def test_kitti_to_vehicle_to_kitti_round_trip_with_pitched_camera():
    rng = np.random.default_rng(4)
    T_vc = tr.T_vehicle_camera(tr.level_mounting_rotation(0.04, 0.01), H)
    # planar vehicle motion seen by the pitched camera, in a world frame that is not camera 0
    T_w_c = tr.to_homogeneous(tr.vehicle_to_kitti(tr.compose_motions(_random_motions(rng, 120)), T_vc))
    T_world_c0 = np.eye(4)
    T_world_c0[:3, :3] = _Ry(0.7)
    T_world_c0[:3, 3] = [5.0, -1.0, 2.0]
    T_w_c = T_world_c0 @ T_w_c
    back = tr.vehicle_to_kitti(tr.kitti_to_vehicle_poses(T_w_c, T_vc), T_vc)
    expected = tr.invert_se3(T_w_c[0]) @ T_w_c  # relative to camera 0
    np.testing.assert_allclose(back, expected[:, :3], atol=1e-9)


def test_ignoring_the_pitch_breaks_planarity():
    # the same planar drive seen by a pitched camera, converted as if the camera were level
    rng = np.random.default_rng(5)
    poses = tr.compose_motions(_random_motions(rng, 100))
    T_vc_pitched = tr.T_vehicle_camera(tr.level_mounting_rotation(0.05), H)
    T_c = tr.vehicle_to_kitti(poses, T_vc_pitched)
    wrong = tr.kitti_to_vehicle_poses(T_c, tr.T_vehicle_camera(tr.level_mounting_rotation(), H))
    path = np.sum(np.hypot(*np.diff(poses[:, :2], axis=0).T))
    # forward motion gets scaled by cos(pitch) and part of it goes into z: metres of error
    assert np.max(np.hypot(*(wrong[:, :2] - poses[:, :2]).T)) > 1e-3 * path


@pytest.mark.kitti
def test_kitti_sequence_00_turns_right(kitti_root):
    T = read_kitti_poses(kitti_root / "poses" / "00.txt")[:160]
    T_vc = tr.T_vehicle_camera(tr.level_mounting_rotation(), H)
    poses = tr.kitti_to_vehicle_poses(T, T_vc)
    motions = tr.kitti_to_vehicle_motions(T, T_vc)
    # data README: one 86 degree turn in frames 0-159; KITTI turns right there (negative yaw)
    assert np.degrees(poses[-1, 2]) == pytest.approx(-86.0, abs=2.0)
    assert np.sum(np.hypot(motions[:, 0], motions[:, 1])) == pytest.approx(117.0, abs=1.5)
    assert np.all(motions[:, 0] > 0)  # driving forward all along
    # composing the projected motions stays close to projecting the poses (the road is nearly flat)
    np.testing.assert_allclose(tr.compose_motions(motions), poses, atol=0.1)


def test_leaky_sum_forgets_a_bias_and_follows_short_changes():
    from egoga import trajectory as tr

    rng = np.random.default_rng(5)
    c = rng.normal(0.0, 1e-3, 200)
    d = np.full(200, 1.0)
    np.testing.assert_array_equal(tr.leaky_sum(c, d, 0.0), c)  # no leak: the changes themselves
    # a constant bias b per metre-long step settles at b / lambda instead of growing as b k
    b, lam = 2e-4, 0.01
    total = np.cumsum(tr.leaky_sum(np.full(2000, b), np.full(2000, 1.0), lam))
    assert total[-1] == pytest.approx(b / lam, rel=1e-6) and total.max() <= b / lam * (1 + 1e-9)
    # over a short stretch it follows the changes: 10 m of a 0.001 /m leak keeps 99 % of a step
    out = tr.leaky_sum(np.r_[0.05, np.zeros(9)], np.full(10, 1.0), 0.001)
    assert np.sum(out) == pytest.approx(0.05 * 0.999 ** 9, rel=1e-12)
    # a standing vehicle leaks nothing; a step longer than 1 / lambda removes the sum at most
    np.testing.assert_array_equal(np.cumsum(tr.leaky_sum([0.1, 0.0, 0.0], [1.0, 0.0, 0.0], 0.5)), 0.1)
    assert np.cumsum(tr.leaky_sum([0.1, 0.0], [1.0, 50.0], 0.5))[-1] == pytest.approx(0.0, abs=1e-15)
    for bad in (-1e-3, 1.5, float("nan")):
        with pytest.raises(ConfigError, match="leak_per_m"):
            tr.leaky_sum(c, d, bad)
    with pytest.raises(ConfigError, match="one distance per change"):
        tr.leaky_sum(c, d[:5], 0.001)


def test_lift_with_a_roll_leak_keeps_a_biased_roll_off_the_climb():
    """A flat road driven in circles (1 m steps, yaw 0.02 rad each: a 50 m radius) with a roll bias of
    1e-4 rad per step: summed as measured, the bank grows to 0.2 rad over 2000 m and the circles climb
    and dive by 9.8 m; with a 0.01 /m leak the bank settles at b / lambda = 0.01 rad and the height
    spans 0.72 m (0.001 /m: 0.086 rad and 4.4 m after 2000 m, still growing towards 0.1). The planar
    path is the same either way."""
    from egoga import trajectory as tr

    n = 2000
    m = np.tile([1.0, 0.0, 0.02], (n, 1))
    T_vc = tr.T_vehicle_camera(tr.level_mounting_rotation(0.02), 1.65)
    dr = np.full(n, 1e-4)

    def height(leak):
        T = tr.to_homogeneous(tr.lift_to_kitti(m, np.zeros(n), dr, T_vc, roll_leak_per_m=leak))
        V = T_vc @ T @ tr.invert_se3(T_vc)
        return V[:, 2, 3], V[:, :2, 3]

    z0, xy0 = height(0.0)
    z1, xy1 = height(0.01)
    assert np.ptp(z0) > 5.0  # a 0.2 rad bank at the end: a 50 m circle rises and falls by metres
    assert np.ptp(z1) < 0.25 * np.ptp(z0)
    np.testing.assert_allclose(tr.lift_to_kitti(m, np.zeros(n), dr, T_vc, roll_leak_per_m=0.0),
                               tr.lift_to_kitti(m, np.zeros(n), dr, T_vc))  # 0 is the plain sum
    assert np.abs(xy1 - xy0).max() < 0.05 * np.abs(xy0).max()


def test_lift_to_kitti_flat_equals_planar_and_climbs_with_pitch():
    from egoga import trajectory as tr

    rng = np.random.default_rng(3)
    m = np.column_stack([rng.uniform(0.5, 1.5, 12), rng.uniform(-0.05, 0.05, 12), rng.uniform(-0.03, 0.03, 12)])
    T_vc = tr.T_vehicle_camera(tr.level_mounting_rotation(0.02), 1.65)
    flat = tr.lift_to_kitti(m, np.zeros(12), np.zeros(12), T_vc)
    np.testing.assert_allclose(flat, tr.vehicle_to_kitti(tr.compose_motions(m), T_vc), atol=1e-12)
    np.testing.assert_array_equal(flat[0], np.eye(4)[:3])
    # Straight on at 1 m per frame with the nose 0.01 rad up per frame (negative pitch is up): after
    # k frames the vehicle is pitched up by 0.01 k and has climbed sum_j sin(0.01 j) metres.
    straight = np.tile([1.0, 0.0, 0.0], (10, 1))
    T = tr.to_homogeneous(tr.lift_to_kitti(straight, np.full(10, -0.01), np.zeros(10), T_vc))
    V = T_vc @ T @ tr.invert_se3(T_vc)  # back to the vehicle frame of frame 0
    climb = np.concatenate([[0.0], np.cumsum(np.sin(0.01 * np.arange(10)))])
    np.testing.assert_allclose(V[:, 2, 3], climb, atol=1e-12)
    np.testing.assert_allclose(np.arctan2(-V[:, 2, 0], V[:, 0, 0]), -0.01 * np.arange(11), atol=1e-12)  # Ry angle
    with pytest.raises(ConfigError):
        tr.lift_to_kitti(straight, np.zeros(9), np.zeros(10), T_vc)


def _split(R: np.ndarray) -> np.ndarray:
    return np.array([np.arctan2(R[1, 0], R[0, 0]), np.arcsin(-R[2, 0]), np.arctan2(R[2, 1], R[2, 2])])


def _Rv(th, p, r) -> np.ndarray:
    cz, sz, cx, sx = np.cos(th), np.sin(th), np.cos(r), np.sin(r)
    Rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]])
    return Rz @ _Ry(p) @ Rx


def test_align_axes_is_the_rotations_conjugate_by_the_pitch():
    """Ry(a) R Ry(a)^T split again, against an independent matrix build; to first order the roll gains
    a * dtheta; -a undoes a; 0 copies."""
    rng = np.random.default_rng(5)
    th, p, r = rng.normal(0, 0.05, 40), rng.normal(0, 0.003, 40), rng.normal(0, 0.003, 40)
    a = -0.0075
    t2, p2, r2 = tr.align_axes(th, p, r, a)
    for k in range(40):
        np.testing.assert_allclose([t2[k], p2[k], r2[k]], _split(_Ry(a) @ _Rv(th[k], p[k], r[k]) @ _Ry(a).T),
                                   atol=1e-14)
    np.testing.assert_allclose(r2 - r, a * th, atol=abs(a) * 0.003 * 3 + 5e-5)  # second order: a*|p| and th^2
    np.testing.assert_allclose(p2, p, atol=5e-5)
    back = tr.align_axes(t2, p2, r2, -a)
    np.testing.assert_allclose(np.stack(back), np.stack([th, p, r]), atol=1e-14)
    same = tr.align_axes(th, p, r, 0.0)
    np.testing.assert_array_equal(np.stack(same), np.stack([th, p, r]))
    assert same[0] is not th
    for bad in (float("nan"), 0.2, -1.0):
        with pytest.raises(ConfigError, match="axes_pitch"):
            tr.align_axes(th, p, r, bad)
    with pytest.raises(ConfigError, match="as many pitch and roll"):
        tr.align_axes(th, p[:3], r, a)


def test_lift_in_the_ground_truths_axes_takes_the_tilt_out_of_the_turns():
    """A flat 50 m circle (1 m steps, 0.02 rad each) seen by a camera whose axes are pitched 0.0075 rad
    against the mounting: the image's rotations, split in the mounting's axes, roll by 0.0075 * dtheta
    every step, so the lifted circle banks by 0.14 rad over 3 laps and climbs by metres. Written with
    axes_pitch = -0.0075 (the ground truth's axes against the image's) the lift is the flat circle
    again, to 1e-9 m; translations are untouched."""
    n = 940
    m = np.tile([1.0, 0.0, 0.02], (n, 1))
    T_vc = tr.T_vehicle_camera(tr.level_mounting_rotation(0.02), 1.65)
    tilt = 0.0075
    img = np.array([_split(_Ry(tilt) @ _Rv(0.02, 0.0, 0.0) @ _Ry(tilt).T)] * n)
    mi = m.copy()
    mi[:, 2] = img[:, 0]
    flat = tr.to_homogeneous(tr.lift_to_kitti(m, np.zeros(n), np.zeros(n), T_vc))
    raw = tr.to_homogeneous(tr.lift_to_kitti(mi, img[:, 1], img[:, 2], T_vc))
    fixed = tr.to_homogeneous(tr.lift_to_kitti(mi, img[:, 1], img[:, 2], T_vc, axes_pitch=-tilt))

    def z(T):
        return (T_vc @ T @ tr.invert_se3(T_vc))[:, 2, 3]

    assert np.ptp(z(raw)) > 5.0
    np.testing.assert_allclose(fixed, flat, atol=1e-9)
    np.testing.assert_array_equal(tr.lift_to_kitti(mi, img[:, 1], img[:, 2], T_vc, axes_pitch=0.0),
                                  tr.lift_to_kitti(mi, img[:, 1], img[:, 2], T_vc))


def test_align_axes_per_step_leaves_the_zero_steps_exact():
    rng = np.random.default_rng(6)
    th, p, r = rng.normal(0, 0.05, 10), rng.normal(0, 0.003, 10), rng.normal(0, 0.003, 10)
    a = np.where(np.arange(10) % 3 == 0, 0.0, -0.0075)
    t2, p2, r2 = tr.align_axes(th, p, r, a)
    t1, p1, r1 = tr.align_axes(th, p, r, -0.0075)
    on = a != 0
    np.testing.assert_array_equal(np.stack([t2, p2, r2])[:, ~on], np.stack([th, p, r])[:, ~on])
    np.testing.assert_allclose(np.stack([t2, p2, r2])[:, on], np.stack([t1, p1, r1])[:, on], atol=1e-15)
    for bad in (np.zeros(3), np.full(10, 0.2), "x"):
        with pytest.raises(ConfigError, match="axes_pitch"):
            tr.align_axes(th, p, r, bad)


def test_kitti_to_vehicle_rotations_give_back_the_lifted_changes():
    """Camera poses lifted from yaw, pitch and roll changes (no leak) split back into the same changes,
    through a pitched mounting; rotation_angles inverts Rz Ry Rx."""
    rng = np.random.default_rng(8)
    n = 30
    m = np.column_stack([rng.uniform(0.5, 1.5, n), rng.normal(0, 0.02, n), rng.normal(0, 0.03, n)])
    dp, dr = rng.normal(0, 0.004, n), rng.normal(0, 0.004, n)
    T_vc = tr.T_vehicle_camera(tr.level_mounting_rotation(0.0187), 1.68)
    T = tr.lift_to_kitti(m, dp, dr, T_vc)
    np.testing.assert_allclose(tr.kitti_to_vehicle_rotations(T, T_vc), np.column_stack([m[:, 2], dp, dr]),
                               atol=1e-12)
    np.testing.assert_allclose(tr.rotation_angles(_Rv(0.3, -0.02, 0.01)), [0.3, -0.02, 0.01], atol=1e-15)
    with pytest.raises(ConfigError):
        tr.kitti_to_vehicle_rotations(np.zeros((3, 4)), T_vc)
