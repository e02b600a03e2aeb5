"""The shared host-device operators against direct numpy references (eq. 7, 9-13, Philox)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from egoga import _core, trajectory
from egoga import config as config_mod
from egoga.datasets.synthetic import DEFAULT_CAMERA
from egoga.errors import ConfigError, FrameError


def test_philox_known_answers():
    # Random123's known-answer vectors for philox4x32-10.
    assert _core.philox4x32_10(0, 0, 0, 0, 0, 0) == (0x6627E8D5, 0xE169C58D, 0xBC57AC4C, 0x9B00DBD8)
    f = 0xFFFFFFFF
    assert _core.philox4x32_10(f, f, f, f, f, f) == (0x408F276D, 0x41C83B0E, 0xA20BC7C6, 0x6D5451FD)
    pi = (0x243F6A88, 0x85A308D3, 0x13198A2E, 0x03707344, 0xA4093822, 0x299F31D0)
    assert _core.philox4x32_10(*pi) == (0xD16CFE09, 0x94FDCCEB, 0x5001E420, 0x24126EA1)


@pytest.mark.parametrize("a", [0.0, 1e-6, -0.03, 0.2, 1.0, -2.5, 3.1, 10.0, -100.0])
def test_portable_sincos_matches_libm(a):
    s, c = _core.portable_sincos(a)
    assert s == pytest.approx(math.sin(a), abs=2e-14)
    assert c == pytest.approx(math.cos(a), abs=2e-14)


def _two_frame_odometry(rng, mode="project", clamp=0.0, supersample=1):
    cam = _core.CameraConfig()
    cam.width, cam.height_px = 160, 90
    cam.fx = cam.fy = 100.0
    cam.cx, cam.cy = 80.0, 30.0
    cam.height, cam.pitch = 1.5, 0.05
    cfg = _core.OdometryConfig()
    cfg.camera = cam
    bev = _core.BevConfig()
    bev.res, bev.x_min, bev.x_max, bev.y_min, bev.y_max = 0.2, 3.0, 12.0, -4.0, 4.0
    bev.supersample = supersample
    bev.mode = getattr(_core.BevMode, mode)
    cfg.bev = bev
    cfg.ga.residual_clamp = clamp
    cfg.device = _core.Device.cpu
    odo = _core.Odometry(cfg, np.zeros((0, 3), np.float32))
    # Smooth random images (so bilinear sampling has something to interpolate).
    imgs = []
    for _ in range(2):
        small = rng.uniform(0, 255, (12, 20))
        big = np.kron(small, np.ones((8, 8)))[:90, :160]
        imgs.append(np.ascontiguousarray(np.clip(big + rng.normal(0, 10, big.shape), 0, 255).astype(np.uint8)))
    odo.load_frame(imgs[0], 0)
    odo.load_frame(imgs[1], 1)
    return odo, cam, bev


def _attitude(roll, pitch):
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    return Rx @ Ry


def _ground_hit(px, py, R, h):
    """Road point met by the ray from the camera (0, 0, h) along R (p - C), for road points p."""
    v = np.stack([px, py, np.full_like(px, -h)])
    w = np.tensordot(R, v, axes=1)
    t = -h / w[2]
    return t * w[0], t * w[1]


def _reference_warp(r, c, res, x_max, y_max, motion, h):
    """Eq. 9 by explicit ray geometry: source cell (r', c') in BEV k+1 of reference cells (r, c)."""
    m = [float(v) for v in motion] + [0.0] * (7 - len(motion))
    dx, dy, dth, pitch, dpitch, roll, droll = m
    x = x_max - (r + 0.5) * res
    y = y_max - (c + 0.5) * res
    if h > 0:  # frame k's attitude error: the nominal cell shows the true road point p
        x, y = _ground_hit(x, y, _attitude(roll, pitch), h)
    # q = R(dth)^T (p - t): the reference point in frame k+1.
    qx = math.cos(dth) * (x - dx) + math.sin(dth) * (y - dy)
    qy = -math.sin(dth) * (x - dx) + math.cos(dth) * (y - dy)
    if h > 0:  # where frame k+1's camera, with its attitude error, put q on its nominal BEV
        qx, qy = _ground_hit(qx, qy, _attitude(roll + droll, pitch + dpitch).T, h)
    return (x_max - qx) / res - 0.5, (y_max - qy) / res - 0.5


def _reference_cost(bev1, bev2, grid, motion, clamp=np.inf, camera_height=0.0):
    """Eq. 9-10 directly: pull every valid reference cell through the motion, bilinear sample, MSE."""
    rows, cols = grid["rows"], grid["cols"]
    res, x_max, y_max = float(grid["res"]), float(grid["x_max"]), float(grid["y_max"])
    r, c = np.divmod(grid["cells"].astype(np.int64), cols)
    rs, cs = _reference_warp(r, c, res, x_max, y_max, motion, camera_height)
    r0 = np.floor(rs).astype(np.int64)
    c0 = np.floor(cs).astype(np.int64)
    ok = (rs >= 0) & (cs >= 0) & (r0 < rows - 1) & (c0 < cols - 1)
    ok[ok] &= grid["valid4"][r0[ok], c0[ok]] > 0
    fr, fc = rs - r0, cs - c0
    r0, c0, fr, fc = r0[ok], c0[ok], fr[ok], fc[ok]
    b = bev2.astype(np.float64)
    top = b[r0, c0] + fc * (b[r0, c0 + 1] - b[r0, c0])
    bot = b[r0 + 1, c0] + fc * (b[r0 + 1, c0 + 1] - b[r0 + 1, c0])
    v = top + fr * (bot - top)
    d2 = (bev1[r[ok], c[ok]].astype(np.float64) - v) ** 2
    d2 = np.minimum(d2, clamp)
    return d2.mean(), int(ok.sum())


@pytest.mark.parametrize("clamp", [0.0, 30.0])
def test_warp_and_masked_mse_match_numpy(clamp):
    rng = np.random.default_rng(1)
    odo, cam, bev = _two_frame_odometry(rng, clamp=clamp)
    grid = _core.build_bev_map(cam, bev)
    b1, b2 = odo.bev(0), odo.bev(1)
    cands = np.column_stack([rng.uniform(-1, 2, 40), rng.uniform(-0.5, 0.5, 40), rng.uniform(-0.1, 0.1, 40)])
    cands = cands.astype(np.float32)
    cost, overlap = odo.evaluate(0, 1, cands)
    for m, c, n in zip(cands, cost, overlap):
        ref, n_ref = _reference_cost(b1, b2, grid, m, clamp=clamp * clamp if clamp > 0 else np.inf)
        # Cells exactly on a sampling boundary may fall either side in float32 vs float64: allow a
        # handful, and 1e-3 relative for float32 interpolation plus the 1/256 fixed-point rounding.
        assert abs(int(n) - n_ref) <= 3
        assert c == pytest.approx(ref, rel=2e-3, abs=0.05)


def _plane_candidates(rng, n):
    return np.column_stack([rng.uniform(-1, 2, n), rng.uniform(-0.5, 0.5, n), rng.uniform(-0.1, 0.1, n)]
                           + [rng.uniform(-0.01, 0.01, n) for _ in range(4)]).astype(np.float32)


def test_plane_genes_warp_is_the_ray_geometry():
    """The eq. 9 homography with attitude errors equals the explicit ray construction."""
    rng = np.random.default_rng(11)
    odo, cam, bev = _two_frame_odometry(rng)
    cfg = _core.OdometryConfig()
    cfg.camera, cfg.bev = cam, bev
    grid = _core.build_bev_map(cam, bev)
    r, c = np.divmod(grid["cells"].astype(np.int64), grid["cols"])
    for m in _plane_candidates(rng, 20):
        h = np.array(_core.warp_coeffs(cfg, tuple(m.tolist())), np.float64)
        d = h[6] * r + h[7] * c + 1.0
        rs, cs = (h[0] * r + h[1] * c + h[2]) / d, (h[3] * r + h[4] * c + h[5]) / d
        rr, cr = _reference_warp(r, c, float(grid["res"]), float(grid["x_max"]), float(grid["y_max"]), m, cam.height)
        # Float32 coefficients of cell coordinates up to ~60: 1e-3 cell is 0.2 mm on this grid.
        np.testing.assert_allclose(rs, rr, atol=1e-3)
        np.testing.assert_allclose(cs, cr, atol=1e-3)
    # Without attitude errors the warp is the paper's rigid eq. 9 (no projective row).
    h = _core.warp_coeffs(cfg, (0.5, 0.1, 0.02))
    assert h[6] == 0.0 and h[7] == 0.0
    assert h[0] == pytest.approx(math.cos(0.02), abs=1e-7) and h[1] == pytest.approx(math.sin(0.02), abs=1e-7)


def test_plane_genes_cost_matches_numpy():
    rng = np.random.default_rng(12)
    odo, cam, bev = _two_frame_odometry(rng, clamp=30.0)
    grid = _core.build_bev_map(cam, bev)
    b1, b2 = odo.bev(0), odo.bev(1)
    cands = _plane_candidates(rng, 30)
    cost, overlap = odo.evaluate(0, 1, cands)
    for m, c, n in zip(cands, cost, overlap):
        ref, n_ref = _reference_cost(b1, b2, grid, m, clamp=900.0, camera_height=cam.height)
        assert abs(int(n) - n_ref) <= 3
        assert c == pytest.approx(ref, rel=2e-3, abs=0.05)
    # In image mode (a camera looking down at a floor) the attitude genes do not move the warp.
    odo_img, cam_i, bev_i = _two_frame_odometry(rng, mode="image")
    planar = cands.copy()
    planar[:, 3:] = 0.0
    np.testing.assert_array_equal(odo_img.evaluate(0, 1, cands)[0], odo_img.evaluate(0, 1, planar)[0])


def test_identity_motion_on_identical_frames_costs_zero():
    rng = np.random.default_rng(2)
    odo, *_ = _two_frame_odometry(rng)
    cost, overlap = odo.evaluate(0, 0, np.zeros((1, 3), np.float32))
    assert cost[0] == 0.0
    # Cells on the edge of the valid region have no valid bilinear neighbourhood: most, not all.
    assert 0.8 * odo.n_cells < overlap[0] <= odo.n_cells


def test_minimum_overlap_rule_rejects_far_candidates():
    rng = np.random.default_rng(3)
    odo, *_ = _two_frame_odometry(rng)
    cost, overlap = odo.evaluate(0, 1, np.array([[50.0, 0, 0], [0.1, 0, 0]], np.float32))
    assert overlap[0] == 0 and cost[0] == _core.INVALID_COST
    assert cost[1] < _core.INVALID_COST


@pytest.mark.parametrize("dx", [1e9, 3e9, 1e12, -1e12, np.inf, -np.inf, np.nan])
def test_a_candidate_beyond_int_range_is_outside_the_grid(dx):
    """A warped cell beyond int's range is a miss, not an index: the bounds are tested on the floats
    (converting such a float has no defined value; the host's INT_MIN once read outside the map and
    scored a candidate 1e9 m away at cost 0 over the whole grid)."""
    rng = np.random.default_rng(3)
    odo, *_ = _two_frame_odometry(rng)
    cands = np.array([[dx, 0, 0], [0, dx, 0], [dx, dx, 0], [0.1, 0, 0]], np.float32)
    cost, overlap = odo.evaluate(0, 1, cands)
    assert overlap[:3].tolist() == [0, 0, 0]
    assert (cost[:3] == _core.INVALID_COST).all()
    assert cost[3] < _core.INVALID_COST  # a near candidate in the same call is scored


@pytest.mark.parametrize("gene", [2, 3, 4, 5, 6])  # dtheta, pitch, dpitch, roll, droll
@pytest.mark.parametrize("angle", [1e7, -1e20, 3e38, np.inf, np.nan])
def test_a_candidate_with_an_angle_out_of_range_is_a_miss(gene, angle):
    """No arbitrary angle from an angle gene that cannot be reduced to [-pi, pi] (and, past ~6e19 rad,
    no undefined integer step in portable_sincos): the candidate samples nothing."""
    rng = np.random.default_rng(3)
    odo, *_ = _two_frame_odometry(rng)
    cand = np.zeros((2, 7), np.float32)
    cand[:, 0] = 0.1
    cand[0, gene] = angle
    cost, overlap = odo.evaluate(0, 1, cand)
    assert overlap[0] == 0 and cost[0] == _core.INVALID_COST
    assert cost[1] < _core.INVALID_COST


@pytest.mark.parametrize("prior", [(1e9, 0.0, 0.0), (0.0, 3e38, 0.0), (0.3, 0.0, 1e20), (np.nan, 0.0, 0.0)])
def test_a_search_from_an_absurd_prior_returns_a_scored_motion(prior):
    """A prior kilometres off, or with an angle beyond reduction, seeds candidates that miss the grid;
    the LUT's seeds still find a scored motion on the grid (the old host build crashed here)."""
    rng = np.random.default_rng(3)
    odo, *_ = _two_frame_odometry(rng)
    r = odo.search(0, 1, prior, 5)
    assert r["overlap"] > 0 and r["cost"] < _core.INVALID_COST
    assert all(math.isfinite(v) and abs(v) < 10.0 for v in r["genes"])


def test_cells_beyond_the_warps_horizon_are_not_sampled():
    """A reference cell whose warp denominator is <= 0 maps through frame k+1's horizon (a ray that
    meets no road): its projective image may land inside the grid, but it is never a sample. Absurd
    attitudes put such cells in the grid; the overlap is that of the cells in front of it."""
    rng = np.random.default_rng(3)
    odo, cam, bev = _two_frame_odometry(rng)
    cfg = _core.OdometryConfig()
    cfg.camera, cfg.bev = cam, bev
    grid = _core.build_bev_map(cam, bev)
    rows, cols = grid["rows"], grid["cols"]
    r, c = np.divmod(grid["cells"].astype(np.int64), cols)
    valid4 = grid["valid4"]
    checked = 0
    for _ in range(4000):
        m = np.array(list(rng.uniform(-3, 3, 3)) + list(rng.uniform(-1.5, 1.5, 4)), np.float32)
        h = np.array(_core.warp_coeffs(cfg, tuple(m.tolist())), np.float64)
        d = h[6] * r + h[7] * c + 1.0
        with np.errstate(divide="ignore", invalid="ignore"):
            rs, cs = (h[0] * r + h[1] * c + h[2]) / d, (h[3] * r + h[4] * c + h[5]) / d
        inside = (rs >= 0) & (cs >= 0) & (rs < rows - 1) & (cs < cols - 1)
        behind = inside & (d <= 0)
        if behind.sum() < 20:
            continue
        ok = inside & (d > 0)
        ok[ok] &= valid4[rs[ok].astype(np.int64), cs[ok].astype(np.int64)] > 0
        _, overlap = odo.evaluate(0, 1, m[None, :])
        # Float32 against float64 warps: a few cells on a boundary may fall either side.
        assert abs(int(overlap[0]) - int(ok.sum())) <= 3, (m, int(behind.sum()))
        checked += 1
        if checked == 5:
            break
    assert checked == 5


def test_bev_value_is_tap_mean():
    rng = np.random.default_rng(4)
    odo, cam, bev = _two_frame_odometry(rng, supersample=3)
    grid = _core.build_bev_map(cam, bev)
    assert grid["taps"] == 9
    img = np.ascontiguousarray(rng.integers(0, 256, (90, 160)).astype(np.uint8))
    odo.load_frame(img, 0)
    b = odo.bev(0)
    f = img.astype(np.float64)

    def bilinear(u, v):
        u0 = np.minimum(np.floor(u).astype(int), 158)
        v0 = np.minimum(np.floor(v).astype(int), 88)
        fu, fv = u - u0, v - v0
        top = f[v0, u0] + fu * (f[v0, u0 + 1] - f[v0, u0])
        bot = f[v0 + 1, u0] + fu * (f[v0 + 1, u0 + 1] - f[v0 + 1, u0])
        return top + fv * (bot - top)

    ref = np.mean([bilinear(grid["map_u"][t], grid["map_v"][t]) for t in range(9)], axis=0)
    valid = grid["valid"] > 0
    np.testing.assert_allclose(b[valid], ref[valid], atol=1e-3)
    assert np.all(b[~valid] == 0)


def test_selection_keeps_best_half_with_stable_ties():
    cost = [5.0, 1.0, 3.0, 1.0, 9.0, 0.5, 3.0, 7.0]
    order = _core.selection_order(cost)
    assert order == [5, 1, 3, 2, 6, 0, 7, 4]
    best_half = set(order[:4])
    assert best_half == {5, 1, 3, 2}
    assert max(cost[i] for i in best_half) <= min(cost[i] for i in set(range(8)) - best_half)


def _elite(rng, n=16, plane=False):
    cols = [rng.uniform(0.5, 1.5, n), rng.uniform(-0.1, 0.1, n), rng.uniform(-0.05, 0.05, n)]
    if plane:  # the ground-plane genes (pitch, dpitch, roll, droll)
        cols += [rng.uniform(-0.01, 0.01, n) for _ in range(4)]
    return np.column_stack(cols).astype(np.float32)


def _all_sigmas(cfg, which):
    return np.array(list(getattr(cfg, f"{which}_sigma")) + list(getattr(cfg, f"plane_{which}_sigma")), np.float64)


def test_crossover_averages_two_distinct_parents():
    rng = np.random.default_rng(5)
    cfg = _core.GaConfig()
    cfg.population, cfg.crossover_rate = 32, 1.0
    elite = _elite(rng, plane=True)
    kids = _core.breed(cfg, elite, 3, 7)
    assert kids.shape == (16, 7)
    pair_means = {}
    for a in range(16):
        for b in range(16):
            if a != b:
                pair_means[(a, b)] = (elite[a] + elite[b]) * np.float32(0.5)
    for k in kids:
        assert any(np.array_equal(k, m) for m in pair_means.values()), k


def test_mutation_is_bounded_and_decays():
    rng = np.random.default_rng(6)
    cfg = _core.GaConfig()
    cfg.population, cfg.crossover_rate = 32, 0.0
    cfg.mutation_sigma = (0.05, 0.02, 0.004)
    cfg.plane_mutation_sigma = (0.002, 0.003, 0.002, 0.001)
    cfg.mutation_decay, cfg.mutation_min_scale = 0.5, 0.1
    elite = _elite(rng, plane=True)
    sigma = _all_sigmas(cfg, "mutation")
    for gen, scale in ((1, 1.0), (2, 0.5), (3, 0.25), (10, 0.1)):
        assert _core.mutation_scale(cfg, gen) == pytest.approx(scale)
        offsets = []
        for k in _core.breed(cfg, elite, gen, 11):
            # The parent is the elite member whose offset lies inside the bound.
            inside = [np.all(np.abs(k - e) <= sigma * scale * (1 + 1e-5)) for e in elite]
            assert any(inside), (gen, k)
            j = int(np.argmax(inside))
            offsets.append(np.abs(k - elite[j]) / (sigma * scale))
        # Offsets are uniform in [-1, 1): over 16 children they are not all tiny.
        assert np.max(offsets) > 0.5


def test_mutation_scale_stops_at_its_floor_and_generations_are_checked():
    """mutation_scale multiplied the decay once per generation: generation 2^31 - 1 took minutes with the
    GIL held. It stops at the floor (or where a step changes nothing) with the same floats, and the
    operator bindings take a checked config and a generation in [0, max_iter] only."""
    for decay, floor in ((0.85, 0.05), (0.5, 0.1), (0.99, 0.0), (1.0, 0.05), (0.3, 1.0), (1e-30, 0.0)):
        cfg = _core.GaConfig()
        cfg.max_iter, cfg.mutation_decay, cfg.mutation_min_scale = 2000, decay, floor
        s, d, f = np.float32(1.0), np.float32(decay), np.float32(floor)
        for gen in range(cfg.max_iter + 1):
            expect = f if s < f else s  # the full product, step by step in float32 as the core rounds it
            assert _core.mutation_scale(cfg, gen) == float(expect), (decay, floor, gen)
            if gen >= 1:
                s = np.float32(s * d)
    cfg = _core.GaConfig()
    cfg.population = 8
    elite = _elite(np.random.default_rng(1), n=4)
    for gen in (-1, cfg.max_iter + 1, 2**31 - 1):
        with pytest.raises(ConfigError, match=r"generation must be in \[0, max_iter\] = \[0, 40\]"):
            _core.mutation_scale(cfg, gen)
        with pytest.raises(ConfigError, match=r"generation must be in \[0, max_iter\]"):
            _core.breed(cfg, elite, gen, 0)
    lut = np.zeros((4, 3), np.float32)
    for field, bad, message in (("population", 6, "power of two"), ("prior_seeds", 0, "prior_seeds"),
                                ("mutation_decay", 0.0, "mutation_decay"), ("crossover_rate", 2.0, "crossover_rate")):
        bad_cfg = _core.GaConfig()
        bad_cfg.population = 8
        setattr(bad_cfg, field, bad)
        with pytest.raises(ConfigError, match=message):
            _core.breed(bad_cfg, elite, 1, 0)
        with pytest.raises(ConfigError, match=message):
            _core.seed_population(bad_cfg, lut, (0.0, 0.0, 0.0), 0)
        with pytest.raises(ConfigError, match=message):
            _core.mutation_scale(bad_cfg, 1)


def test_seed_population_eq7():
    rng = np.random.default_rng(7)
    cfg = _core.GaConfig()
    cfg.population, cfg.prior_seeds = 32, 4
    cfg.plane_seed_sigma = (0.008, 0.005, 0.008, 0.002)
    lut = _elite(rng, 10)
    prior = np.float32([1.0, 0.01, 0.002, 0.004, 0.001, -0.003, 0.0005])  # with plane genes
    pop = _core.seed_population(cfg, lut, tuple(prior.tolist()), 5)
    assert pop.shape == (32, 7)
    np.testing.assert_array_equal(pop[0], prior)  # slot 0: the prior itself
    # The last slot: no motion (a stop or a repeated frame), on the prior's attitude.
    np.testing.assert_array_equal(pop[31], np.concatenate([np.zeros(3, np.float32), prior[3:]]))
    sigma = _all_sigmas(cfg, "seed") * (1 + 1e-5)
    assert np.all(np.abs(pop[1:4] - prior) <= sigma)
    for i in range(4, 31):  # LUT motion, the prior's attitude, each perturbed within its bound
        base = np.concatenate([lut[(i - 4) % 10], prior[3:]])
        assert np.all(np.abs(pop[i] - base) <= sigma)
    # Every gene of every perturbed slot (1-30) is perturbed, uniformly in [-sigma, sigma): |u| / sigma
    # averages 0.5 (its standard error over 30 slots: 0.29 / sqrt(30) = 0.05) and its largest is near 1.
    # Measured per gene: means 0.40-0.56 (bounds 0.3-0.7: four standard errors), largest 0.90-0.99.
    bases = np.array([prior] * 3 + [np.concatenate([lut[(i - 4) % 10], prior[3:]]) for i in range(4, 31)])
    u = np.abs(pop[1:31] - bases) / _all_sigmas(cfg, "seed")
    assert np.all((u.mean(axis=0) > 0.3) & (u.mean(axis=0) < 0.7)), u.mean(axis=0)
    assert np.all(u.max(axis=0) > 0.8), u.max(axis=0)
    # Deterministic in (seed, frame); another frame or seed gives other perturbations.
    prior = tuple(prior.tolist())
    np.testing.assert_array_equal(pop, _core.seed_population(cfg, lut, prior, 5))
    assert not np.array_equal(pop, _core.seed_population(cfg, lut, prior, 6))
    cfg.seed = 99
    assert not np.array_equal(pop, _core.seed_population(cfg, lut, prior, 5))


def test_seed_population_scales_the_lut_seeds_only():
    """lut_scale multiplies the LUT seeds' motion (a pair twice the LUT's frame interval is seeded at
    twice its motions); the prior's slots, the zero-motion slot and every perturbation stay the same."""
    rng = np.random.default_rng(9)
    cfg = _core.GaConfig()
    cfg.population, cfg.prior_seeds = 32, 4
    lut = _elite(rng, 10)
    prior = (1.0, 0.01, 0.002, 0.004, 0.001, -0.003, 0.0005)
    one = _core.seed_population(cfg, lut, prior, 5)
    two = _core.seed_population(cfg, lut, prior, 5, lut_scale=2.0)
    np.testing.assert_array_equal(two[:4], one[:4])
    np.testing.assert_array_equal(two[31], one[31])
    np.testing.assert_array_equal(two[:, 3:], one[:, 3:])
    for i in range(4, 31):  # same draw, base motion doubled: the difference is the LUT entry itself
        np.testing.assert_allclose(two[i, :3] - one[i, :3], lut[(i - 4) % 10, :3], rtol=1e-5, atol=1e-6)
    locked = _core.seed_population(cfg, lut, prior, 5, locked=_core.LOCK_DTHETA, lut_scale=2.0)
    assert np.all(locked[:, 2] == np.float32(prior[2]))  # a locked yaw is the prior's, unscaled
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ConfigError, match="lut_scale"):
            _core.seed_population(cfg, lut, prior, 5, lut_scale=bad)


def test_a_dropped_frame_is_seeded_at_its_own_interval():
    """OdometryConfig.lut_dt: the first pair spans two frame intervals (frame 1 lost), starting from a
    zero prior, and the LUT holds one entry, one interval's true motion. Seeded at twice it, the search
    finds the pair's motion; with lut_dt = 0 (the entry as it is) the seeds leave it out of reach, and
    only the scan of a pair with no speed to start from (flag speed_scan) finds it, less exactly."""
    from egoga.datasets import SyntheticDataset

    ds = SyntheticDataset(frames=3, seed=2)
    truth = trajectory.compose_motions(ds.motions)[2]  # frame 0 -> frame 2
    dt = float(ds.timestamps[1] - ds.timestamps[0])
    found, flags = {}, {}
    for lut_dt in (0.0, dt):
        cfg = config_mod.core_config(config_mod.load_config(None, {"device": "cpu", "ga": {"prior_seeds": 1}}),
                                     ds.camera)
        cfg.lut_dt = lut_dt
        odo = _core.Odometry(cfg, np.float32(ds.motions[:1]))
        odo.register_frame(ds[0].image, float(ds.timestamps[0]))
        r = odo.register_frame(ds[2].image, float(ds.timestamps[2]))
        found[lut_dt] = r.motion
        flags[lut_dt] = r.flags
    assert abs(found[dt][0] - truth[0]) < 0.05, (found, truth)
    assert not flags[dt] & _core.FLAG_SPEED_SCAN
    assert flags[0.0] & _core.FLAG_SPEED_SCAN
    assert abs(found[0.0][0] - truth[0]) < 0.15, (found, truth)  # measured 0.075 m (no yaw measured here)
    for bad in (-0.1, float("nan"), float("inf")):
        cfg.lut_dt = bad
        with pytest.raises(ConfigError, match="lut_dt"):
            cfg.check()


def test_the_constant_velocity_prior_is_scaled_at_most_a_hundred_times():
    """A pair's constant-velocity prior is the last searched motion scaled by the pair's interval over
    the one it was measured over, up to 100 times (kPriorScaleMax): a gap of three or of 50 intervals
    still extrapolates in full, but a clock glitch (two frames 1 us apart) gave a textureless frame 0.1 s
    later a fallback 1e5 times the pair's (5 km), and a gap of 1e300 s (or one whose difference
    overflows to inf) an infinite one, after which the pose stayed NaN."""
    ds, odo = _synthetic_odometry()
    flat = np.full_like(ds[0].image, 128)  # textureless: the pair falls back on the prior

    def fallback_after(times):
        odo.reset()
        for i, t in enumerate(times[:-1]):
            odo.register_frame(ds[i].image, t)
        prior = odo.prior[0]
        r = odo.register_frame(flat, times[-1])
        assert r.flags & _core.FLAG_FALLBACK and r.flags & _core.FLAG_TEXTURELESS
        return r, prior

    for times, scale in (([0.0, 0.1, 0.4], 3.0), ([0.0, 0.1, 5.1], 50.0), ([0.0, 1e-6, 0.1], 100.0)):
        r, prior = fallback_after(times)  # two and 49 frames dropped, a clock glitch
        assert prior > 0.3 and r.motion[0] == pytest.approx(scale * prior, rel=1e-5), times
    for times in ([0.0, 0.1, 1e300], [-1.5e308, -1.4e308, 1.5e308]):  # the last interval overflows to inf
        r, prior = fallback_after(times)
        assert r.motion[0] == pytest.approx(100.0 * prior, rel=1e-6)
        for i, t in enumerate((1.6e308, 1.7e308)):  # and the run goes on from a finite pose
            r = odo.register_frame(ds[i + 2].image, t)
            assert all(math.isfinite(v) for v in r.motion + r.pose), (times, r.motion, r.pose)


def test_ga_search_recovers_a_known_warp():
    """The GA finds a motion applied exactly to a BEV (image mode: the image is the BEV)."""
    rng = np.random.default_rng(8)
    from scipy.ndimage import gaussian_filter, map_coordinates

    img = gaussian_filter(rng.uniform(0, 255, (180, 240)), 3.0)
    img = 128 + (img - img.mean()) * (60 / img.std())
    cam = _core.CameraConfig()
    cam.width, cam.height_px, cam.fx, cam.fy, cam.cx, cam.cy, cam.height = 240, 180, 200.0, 200.0, 120.0, 90.0, 2.0
    cfg = _core.OdometryConfig()
    cfg.camera = cam
    cfg.bev.mode = _core.BevMode.image
    cfg.device = _core.Device.cpu
    cfg.ga.max_iter, cfg.ga.stall_generations = 60, 0
    # A coarse LUT grid (eq. 6) around zero: the search must refine it to the true motion.
    g = np.linspace(-1, 1, 4)
    lut = np.array([(0.2 * a, 0.1 * b, 0.06 * c) for a in g for b in g for c in g], np.float32)
    odo = _core.Odometry(cfg, lut)
    res = cam.height / cam.fx  # metres per pixel on the floor
    true = np.array([0.12, -0.05, 0.03])
    # Frame k+1 sees floor point p at q = R^T (p - t); render it by pulling from frame k.
    rr, cc = np.mgrid[0:180, 0:240].astype(float)
    qx, qy = (cam.cy - rr) * res, (cam.cx - cc) * res  # frame k+1 cell -> vehicle coords in k+1
    c, s = math.cos(true[2]), math.sin(true[2])
    px, py = c * qx - s * qy + true[0], s * qx + c * qy + true[1]
    r_src, c_src = cam.cy - px / res, cam.cx - py / res
    img2 = map_coordinates(img, [r_src, c_src], order=1, mode="nearest")
    odo.load_frame(np.ascontiguousarray(img.astype(np.uint8)), 0)
    odo.load_frame(np.ascontiguousarray(np.clip(img2, 0, 255).astype(np.uint8)), 1)
    r = odo.search(0, 1, (0.0, 0.0, 0.0), 1)
    err = np.abs(np.array(r["motion"]) - true)
    # 1 px = 1 cm here: the GA resolves the warp to a fraction of a pixel and of a milliradian.
    assert err[0] < 3e-3 and err[1] < 3e-3 and err[2] < 1e-3, (r, true)


def test_lut_seed_count_matches_the_seed_population():
    rng = np.random.default_rng(13)
    cfg = _core.GaConfig()
    cfg.population, cfg.prior_seeds = 32, 4
    cfg.seed_sigma = (0.0, 0.0, 0.0)
    cfg.plane_seed_sigma = (0.0, 0.0, 0.0, 0.0)
    for k in (5, 27, 40):
        lut = _elite(rng, k)
        pop = _core.seed_population(cfg, lut, (9.0, 0.0, 0.0), 1)
        used = {tuple(row[:3]) for row in pop} & {tuple(row) for row in lut}
        assert _core.lut_seed_count(cfg, k) == len(used) == min(k, 32 - 4 - 1)


# -- rotation measured outside the search (RotationPrior) and the corridor ---------------------------

ALL_LOCKS = _core.LOCK_DTHETA | _core.LOCK_DPITCH | _core.LOCK_DROLL


def test_locked_genes_keep_the_prior_in_seeds_and_children():
    rng = np.random.default_rng(21)
    cfg = _core.GaConfig()
    cfg.plane_seed_sigma = (0.008, 0.005, 0.008, 0.004)
    cfg.plane_mutation_sigma = (0.002, 0.003, 0.002, 0.002)
    prior = (0.9, 0.02, 0.031, 0.004, -0.0021, 0.001, 0.0013)
    lut = _elite(rng, 40)
    f32 = np.float32
    cases = ((ALL_LOCKS, (2, 4, 6)), (_core.LOCK_DTHETA, (2,)), (_core.LOCK_DPITCH | _core.LOCK_DROLL, (4, 6)))
    for locked, cols in cases:
        pop = _core.seed_population(cfg, lut, prior, 3, locked=locked)
        for c in cols:  # every seed, LUT entries and the zero-motion slot included, keeps the prior's
            assert np.all(pop[:, c] == f32(prior[c])), (locked, c)
        free = [c for c in (0, 1, 3, 5) + tuple(k for k in (2, 4, 6) if k not in cols)]
        assert all(np.unique(pop[:, c]).size > 10 for c in free)  # the others still spread
        elite = pop[np.argsort(rng.uniform(size=len(pop)))[: len(pop) // 2]]
        kids = _core.breed(cfg, np.ascontiguousarray(elite), 2, 3, locked=locked)
        for c in cols:
            assert np.all(kids[:, c] == f32(prior[c]))
    # unlocked: the LUT's yaw and the perturbations come back
    pop = _core.seed_population(cfg, lut, prior, 3)
    assert np.unique(pop[:, 2]).size > 10 and pop[-1, 2] == 0.0


def _synthetic_odometry(**ga):
    from egoga import config as config_mod
    from egoga.datasets.synthetic import SyntheticDataset

    ds = SyntheticDataset(frames=4)
    cfg = config_mod.load_config(None, {"device": "cpu", "ga": ga})
    # a coarse grid of car motions for the seeds (the renderer's are 0.4-1.1 m and +-2 deg per frame)
    lut = np.array([(dx, 0.0, th) for dx in np.linspace(0.4, 1.2, 8) for th in np.radians([-2, -1, 0, 1, 2])],
                   np.float32)
    return ds, _core.Odometry(config_mod.core_config(cfg, ds.camera), lut)


def test_register_frame_keeps_a_measured_rotation():
    ds, odo = _synthetic_odometry()
    rot = (0.0123, 0.0011, -0.0007)
    r0 = odo.register_frame(ds[0].image, 0.0, rotation=rot)  # the first frame has no pair: ignored
    assert not r0.flags & _core.FLAG_ROTATION_PRIOR
    r1 = odo.register_frame(ds[1].image, 0.1, rotation=rot)
    assert r1.flags & _core.FLAG_ROTATION_PRIOR
    g = r1.genes
    assert (g[2], g[4], g[6]) == tuple(float(np.float32(v)) for v in rot)
    assert r1.dpitch == float(np.float32(rot[1])) and r1.droll == float(np.float32(rot[2]))
    # NaN: not measured, searched (the yaw comes from the search, the rest is kept)
    r2 = odo.register_frame(ds[2].image, 0.2, rotation=(math.nan, 0.0005, 0.0))
    assert r2.flags & _core.FLAG_ROTATION_PRIOR and r2.genes[4] == float(np.float32(0.0005))
    assert abs(r2.motion[2] - ds.motions[1][2]) < math.radians(0.2)  # searched, near the truth
    r3 = odo.register_frame(ds[3].image, 0.3)
    assert not r3.flags & _core.FLAG_ROTATION_PRIOR


@pytest.mark.parametrize("rot", [(math.inf, 0.0, 0.0), (0.0, 0.6, 0.0), (0.0, 0.0, -0.51), (0.0, 0.0, 0.0, False, 1e3),
                                 (0.0, 0.0, 0.0, False, -math.inf)])
def test_bad_rotation_prior_is_a_config_error(rot):
    ds, odo = _synthetic_odometry()
    odo.register_frame(ds[0].image, 0.0)
    with pytest.raises(ValueError, match="rotation prior"):
        odo.register_frame(ds[1].image, 0.1, rotation=rot)
    with pytest.raises(ValueError, match="rotations must be empty or hold one entry per frame"):
        odo.register_frames([ds[1].image, ds[2].image], [0.1, 0.2], [None])
    with pytest.raises(ValueError, match="rotation prior"):
        odo.register_frames([ds[1].image, ds[2].image], [0.1, 0.2], [None, rot])
    assert odo.frames == 1  # nothing registered by the refused calls


@pytest.mark.parametrize("bad", ["nan", "same", "earlier"])
def test_a_timestamp_not_after_the_last_is_a_frame_error(bad):
    """A frame's timestamp must be finite and later than the previous frame's: a repeated or earlier
    one gave the pair dt <= 0, which skipped the speed gate and the acceleration fit, and a NaN one
    disabled the gate for the next pair, with no flag. The refused call registers nothing."""
    from egoga.errors import FrameError

    ds, odo = _synthetic_odometry()
    odo.register_frame(ds[0].image, 0.0)
    odo.register_frame(ds[1].image, 0.1)
    t = {"nan": math.nan, "same": 0.1, "earlier": 0.05}[bad]
    with pytest.raises(FrameError, match="not finite" if bad == "nan" else "not later than the previous frame's"):
        odo.register_frame(ds[2].image, t)
    with pytest.raises(FrameError, match="frame 1 of the batch: timestamp"):
        odo.register_frames([ds[2].image, ds[3].image], [0.2, 0.2 if bad != "nan" else math.nan])
    with pytest.raises(FrameError, match="frame 0 of the batch: timestamp"):
        odo.register_frames([ds[2].image], [t])
    assert odo.frames == 2
    assert odo.register_frame(ds[2].image, 0.2).index == 2  # a good one still goes on


def test_one_estimator_is_used_from_one_thread_at_a_time():
    """register_frame releases the GIL: a second thread entering the same estimator meanwhile gets a
    UsageError, rather than interleaving its frames into the first thread's trajectory, and the first
    thread's run is unchanged (the same as alone)."""
    import threading

    from egoga.datasets import SyntheticDataset
    from egoga.errors import FrameError, UsageError

    ds = SyntheticDataset(frames=40)
    cfg = config_mod.core_config(config_mod.load_config(None, {"device": "cpu"}), ds.camera)
    images, times = [ds[i].image for i in range(len(ds))], list(ds.timestamps)
    alone = _core.Odometry(cfg, np.zeros((0, 3), np.float32)).register_frames(images, times)
    odo = _core.Odometry(cfg, np.zeros((0, 3), np.float32))
    started, out = threading.Event(), {}

    def run():
        started.set()
        while "rs" not in out:
            try:
                out["rs"] = odo.register_frames(images, times)
            except UsageError:  # the main thread's probe held it just then (it registers nothing): again
                pass

    th = threading.Thread(target=run)
    th.start()
    started.wait()
    refused, alive = 0, False
    wrong_size = np.zeros((4, 4), np.uint8)  # refused (FrameError) after the estimator is taken: registers nothing
    while th.is_alive():
        try:
            odo.register_frame(wrong_size, 100.0)
        except UsageError:
            refused += 1
            alive = th.is_alive()
            break
        except FrameError:
            pass  # the first thread is not inside yet
    th.join()
    assert refused == 1 and alive  # refused while the first thread was inside (40 searches: seconds)
    assert [r.motion for r in out["rs"]] == [r.motion for r in alone]
    assert odo.frames == len(ds)


def test_the_stream_state_is_read_under_the_estimators_hold():
    """pose, prior and frames read the stream's state: from another thread while register_frames runs
    (the GIL released) they raced with its writes (a torn pose). They take the hold every call takes, so
    meanwhile they raise UsageError; before and after they read as always."""
    import threading

    from egoga.datasets import SyntheticDataset
    from egoga.errors import UsageError

    ds = SyntheticDataset(frames=40)
    cfg = config_mod.core_config(config_mod.load_config(None, {"device": "cpu"}), ds.camera)
    images, times = [ds[i].image for i in range(len(ds))], list(ds.timestamps)
    odo = _core.Odometry(cfg, np.zeros((0, 3), np.float32))
    assert odo.frames == 0 and odo.pose == (0.0, 0.0, 0.0)
    out = {}

    def run():
        while "rs" not in out:
            try:
                out["rs"] = odo.register_frames(images, times)
            except UsageError:  # a read below held it just then (it registers nothing): again
                pass

    th = threading.Thread(target=run)
    th.start()
    refused = set()
    while th.is_alive() and len(refused) < 3:
        for name in ("pose", "prior", "frames"):
            try:
                getattr(odo, name)
            except UsageError:
                if th.is_alive():
                    refused.add(name)
    th.join()
    assert refused == {"pose", "prior", "frames"}
    assert odo.frames == len(ds) and odo.pose == out["rs"][-1].pose


def test_an_image_too_coarse_for_the_bev_is_refused_or_warned():
    """BEV cells a pixel: the built-in road camera 0.66. At 18 x 5 px it is 635, nearly every cell
    interpolated between the same pixels (pairs read 4.35 m for 0.56 m at confidence 0.9): the estimator
    refuses it, naming a cell size that would do. At 124 x 37 px, 15 (pairs 9-33 % long): the pipeline
    warns, naming one (0.20 m); at 0.25 m it neither warns nor refuses."""
    import warnings
    from dataclasses import replace

    from egoga.datasets import SyntheticDataset
    from egoga.pipeline import OdometryPipeline

    def scaled(k, w, h):
        return replace(base, width=w, height_px=h, fx=base.fx * k, fy=base.fy * k, cx=base.cx * k, cy=base.cy * k)

    base = SyntheticDataset(frames=2).camera
    cfg = config_mod.load_config(None, {"device": "cpu"})
    full = _core.Odometry(config_mod.core_config(cfg, base), np.zeros((0, 3), np.float32))
    assert full.cells_per_pixel == pytest.approx(0.66, abs=0.02)
    tiny = config_mod.core_config(cfg, scaled(0.03, 18, 5))
    with pytest.raises(ConfigError, match=r"too coarse for the BEV grid: .* cells a pixel, more than 64\): set "
                                          r"bev.res to at least 1\.\d* m"):
        _core.Odometry(tiny, np.zeros((0, 3), np.float32))
    small = scaled(0.2, 124, 37)
    with pytest.warns(RuntimeWarning, match=r"coarse for the BEV grid: 15\.\d cells a pixel .* bev.res = 0\.20 m"):
        OdometryPipeline(SyntheticDataset(frames=2, camera=small), cfg).make_odometry()
    coarse = config_mod.load_config(None, {"device": "cpu", "bev": {"res": 0.25}})
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        assert OdometryPipeline(SyntheticDataset(frames=2, camera=small), coarse).make_odometry().n_cells > 0


def _grid_config(cam, bev):
    """An OdometryConfig of that camera and BEV, and its BEV map (build_bev_map)."""
    cfg = _core.OdometryConfig()
    cfg.camera, cfg.bev = cam, bev
    return cfg, _core.build_bev_map(cam, bev)


def _reference_in_corridor(grid, kappa, half_width, lever=0.0):
    """The circle of radius 1/|kappa| through the origin whose centre lies `lever` behind it (beside a
    rear axle that does not slide sideways): centre (-lever, sign(kappa) sqrt(1/kappa^2 - lever^2))."""
    r, c = np.divmod(grid["cells"].astype(np.int64), grid["cols"])
    x = float(grid["x_max"]) - (r + 0.5) * float(grid["res"])
    y = float(grid["y_max"]) - (c + 0.5) * float(grid["res"])
    if abs(kappa) <= 1e-4:
        d = y
    else:
        rc = 1.0 / kappa
        yc = math.copysign(math.sqrt(max(rc * rc - lever * lever, 0.0)), rc)
        d = np.hypot(x + lever, y - yc) - abs(rc)
    return np.abs(d) <= half_width


@pytest.mark.parametrize("kappa,lever", [(0.0, 0.0), (0.03, 0.0), (-0.05, 0.0), (0.0, 0.85), (0.03, 0.85),
                                         (-0.05, 0.85), (0.04, -0.6)])
def test_corridor_cells_and_cost_match_numpy(kappa, lever):
    rng = np.random.default_rng(22)
    odo, cam, bev = _two_frame_odometry(rng, clamp=30.0)
    cfg = _core.OdometryConfig()
    cfg.camera, cfg.bev = cam, bev
    grid = _core.build_bev_map(cam, bev)
    inside = _core.in_corridor(cfg, kappa, 1.5, lever).astype(bool)
    ref_inside = _reference_in_corridor(grid, kappa, 1.5, lever)
    assert (inside != ref_inside).sum() <= 2  # cells exactly on the edge (float32 inputs)
    assert 0.25 * inside.size < inside.sum() < 0.6 * inside.size
    b1, b2 = odo.bev(0), odo.bev(1)
    sub = dict(grid, cells=grid["cells"][inside])
    for m in _plane_candidates(rng, 12):
        (c,), (n,) = odo.evaluate(0, 1, m[None], corridor=(kappa, 1.5, 0.0, lever))
        ref, n_ref = _reference_cost(b1, b2, sub, m, clamp=900.0, camera_height=cam.height)
        assert abs(int(n) - n_ref) <= 3
        assert c == pytest.approx(ref, rel=2e-3, abs=0.05)


def test_the_lever_turns_the_corridor_into_the_bend():
    """Corridor::lever: with the turn's centre beside a rear axle 0.85 m behind the origin, the arc
    through the origin bends into the turn (its heading turned by about lever * kappa), so its cells
    lie further towards the turn's side, and the same for a right turn; straight ahead nothing moves.
    A lever outside [-10, 10] m is refused."""
    rng = np.random.default_rng(25)
    cfg, grid = _grid_config(*_two_frame_odometry(rng)[1:])
    y = float(grid["y_max"]) - (grid["cells"].astype(np.int64) % grid["cols"] + 0.5) * float(grid["res"])
    for kappa in (0.05, -0.05):
        plain = _core.in_corridor(cfg, kappa, 1.5).astype(bool)
        lever = _core.in_corridor(cfg, kappa, 1.5, 0.85).astype(bool)
        shift = np.sign(kappa) * (y[lever].mean() - y[plain].mean())
        # the heading turned by lever * kappa = 0.04 rad moves the arc 0.2-0.4 m over the 5-9 m where it
        # crosses the grid (0.20 m on the mean of its cells, which the grid's edge clips); 0 without it
        assert shift > 0.12, (kappa, shift)
    np.testing.assert_array_equal(_core.in_corridor(cfg, 0.0, 1.5), _core.in_corridor(cfg, 0.0, 1.5, 0.85))
    with pytest.raises(ValueError, match="lever"):
        _core.in_corridor(cfg, 0.05, 1.5, 11.0)
    with pytest.raises(ValueError, match="lever"):
        _two_frame_odometry(rng)[0].evaluate(0, 1, _plane_candidates(rng, 2), corridor=(0.05, 1.5, 0.0, math.nan))


def test_a_corridor_that_leaves_the_grid_is_switched_off():
    rng = np.random.default_rng(23)
    odo, cam, bev = _two_frame_odometry(rng)
    cands = _plane_candidates(rng, 8)
    full = odo.evaluate(0, 1, cands)
    tight = odo.evaluate(0, 1, cands, corridor=(0.5, 0.3))  # a 2 m radius turn: a sliver of the grid
    np.testing.assert_array_equal(full[0], tight[0])
    np.testing.assert_array_equal(full[1], tight[1])
    off = odo.evaluate(0, 1, cands, corridor=(0.0, 0.0))
    np.testing.assert_array_equal(full[0], off[0])


def test_a_tight_turn_keeps_its_corridor():
    """Corridor.tight_kappa: a turn at least that sharp keeps the corridor that leaves the grid (the cost
    over the sliver's cells, as numpy has it), down to 3 % of the cells; a wider bend, a turn below its
    tight_kappa, or a sliver under 3 % takes the whole grid."""
    rng = np.random.default_rng(24)
    odo, cam, bev = _two_frame_odometry(rng, clamp=30.0)
    cfg = _core.OdometryConfig()
    cfg.camera, cfg.bev = cam, bev
    grid = _core.build_bev_map(cam, bev)
    share = {k: _core.in_corridor(cfg, k, 1.5).astype(bool).mean() for k in np.linspace(0.02, 2.0, 200)}
    kappa = min((k for k, v in share.items() if 0.05 < v < 0.2), default=None)
    thin = min((k for k, v in share.items() if 0.0 < v < 0.03), default=None)
    assert kappa is not None and thin is not None, share
    inside = _reference_in_corridor(grid, kappa, 1.5)
    cands = _plane_candidates(rng, 8)
    full = odo.evaluate(0, 1, cands)
    kept = odo.evaluate(0, 1, cands, corridor=(kappa, 1.5, 0.5 * kappa))
    sub = dict(grid, cells=grid["cells"][inside])
    b1, b2 = odo.bev(0), odo.bev(1)
    for m, c, n in zip(cands, *kept):
        ref, n_ref = _reference_cost(b1, b2, sub, m, clamp=900.0, camera_height=cam.height)
        assert abs(int(n) - n_ref) <= 3
        assert c == pytest.approx(ref, rel=2e-3, abs=0.05)
    assert np.all(kept[1] < 0.25 * full[1])  # the sliver, not the grid
    for corridor in ((kappa, 1.5), (kappa, 1.5, 0.0), (kappa, 1.5, 1.5 * kappa), (-kappa, 1.5, 1.5 * kappa),
                     (thin, 1.5, 0.5 * thin)):
        other = odo.evaluate(0, 1, cands, corridor=corridor)
        np.testing.assert_array_equal(full[0], other[0])
        np.testing.assert_array_equal(full[1], other[1])
    mirrored = odo.evaluate(0, 1, cands, corridor=(-kappa, 1.5, 0.5 * kappa))  # a turn the other way
    assert np.all(mirrored[1] < 0.25 * full[1])
    with pytest.raises(ValueError, match="tight_kappa"):
        odo.evaluate(0, 1, cands, corridor=(kappa, 1.5, -1.0))


def test_frame_results_report_the_corridor_they_followed():
    """FrameResult.corridor_kappa (frames.csv): the curvature of the corridor the pair's cost was asked to
    follow, the prior's turn over its forward motion (constant velocity here: the previous search's
    dtheta / dx); 0 on the first frame and without a corridor. The prior's dx is one search's: a junction
    turn's curvature, and with it whether its sliver or the whole grid is scored, follows that search's
    noise (docs/PERFORMANCE.md, "The corridor's curvature")."""
    from egoga.datasets.synthetic import SyntheticDataset

    ds = SyntheticDataset(frames=10, seed=5)
    ds.motions[:, 0] *= 2.0 * (1.0 + 0.2 * (-1.0) ** np.arange(len(ds.motions)))  # 0.5 / 1.0 m a pair in turn
    ds.gt_vehicle_poses = trajectory.compose_motions(ds.motions)
    oc = config_mod.core_config(config_mod.load_config(None, {"device": "cpu"}), ds.camera)
    oc.accel_scale = 0.0  # the output's dx is the search's
    assert oc.ga.corridor_half_width > 0.0
    lut = np.array([(d, 0.0, 0.0) for d in np.linspace(0.0, 2.4, 25)], np.float32)
    odo = _core.Odometry(oc, lut)
    rs = [odo.register_frame(ds[i].image, float(ds.timestamps[i])) for i in range(len(ds))]
    assert all(not r.flags & (_core.FLAG_FALLBACK | _core.FLAG_IMPLAUSIBLE) for r in rs[1:]), [r.flags for r in rs]
    assert rs[0].corridor_kappa == 0.0 and rs[1].corridor_kappa == 0.0  # no prior motion yet
    for k in range(2, len(rs)):
        dx, dth = np.float32(rs[k - 1].motion[0]), np.float32(rs[k - 1].motion[2])
        assert dx > 0.2
        assert rs[k].corridor_kappa == float(dth / dx), k
    assert max(abs(r.corridor_kappa) for r in rs) > 1e-3  # the synthetic road turns
    oc.ga.corridor_half_width = 0.0
    off = _core.Odometry(oc, lut)
    assert all(off.register_frame(ds[i].image, float(ds.timestamps[i])).corridor_kappa == 0.0 for i in range(4))


# -- photometric normalisation (OdometryConfig.normalize_intensity) --------------------------------

def test_grey_moments_and_map_match_numpy():
    rng = np.random.default_rng(7)
    img = np.clip(rng.normal(90, 30, (47, 155)), 0, 255).astype(np.uint8)
    g = img.astype(np.float64)
    m, s = _core.grey_moments(img)
    assert m == pytest.approx(g.mean(), rel=1e-12) and s == pytest.approx(g.std(), rel=1e-9)
    target = (131.5, 41.0)
    out = _core.map_grey_levels(img, (m, s), target)
    ref = np.clip(np.floor(target[0] + target[1] / s * (g - m) + 0.5), 0, 255).astype(np.uint8)
    np.testing.assert_array_equal(out, ref)
    assert abs(out.mean() - target[0]) < 0.5 and abs(out.std() - target[1]) < 0.5
    # a view whose rows are not adjacent in memory (every other row of a taller array)
    tall = np.zeros((94, 155), np.uint8)
    tall[::2] = img
    assert _core.grey_moments(tall[::2]) == (m, s)
    np.testing.assert_array_equal(_core.map_grey_levels(tall[::2], (m, s), target), out)
    assert _core.grey_moments(np.full((4, 5), 7, np.uint8)) == (7.0, 0.0)
    with pytest.raises(ValueError, match="source standard deviation must be positive"):
        _core.map_grey_levels(img, (m, 0.0), target)


def test_bev_footprint_holds_every_tap():
    """The box normalize_intensity works in: every tap's bilinear neighbourhood, and no more."""
    from egoga import config as config_mod
    from egoga.datasets.synthetic import SyntheticDataset

    cam = config_mod.core_config(config_mod.load_config(None, {}), SyntheticDataset(frames=2).camera)
    for c in (cam.camera,):
        m = _core.build_bev_map(c, cam.bev)
        u0, v0, u1, v1 = _core.bev_footprint(c, cam.bev)
        valid = m["valid"].astype(bool)  # the backends resample valid cells only
        iu = np.minimum(m["map_u"][:, valid].astype(int), c.width - 2)
        iv = np.minimum(m["map_v"][:, valid].astype(int), c.height_px - 2)
        assert (u0, v0, u1, v1) == (iu.min(), iv.min(), iu.max() + 2, iv.max() + 2)
        assert 0 <= u0 < u1 <= c.width and 0 <= v0 < v1 <= c.height_px
        assert (u1 - u0) * (v1 - v0) < c.width * c.height_px  # a forward camera: the sky is never read


def _normalized_odometry(normalize, frames=5):
    from egoga import config as config_mod
    from egoga.datasets.synthetic import SyntheticDataset

    ds = SyntheticDataset(frames=frames)
    cfg = config_mod.load_config(None, {"device": "cpu", "odometry": {"normalize_intensity": normalize}})
    lut = np.array([(dx, 0.0, th) for dx in np.linspace(0.4, 1.2, 8) for th in np.radians([-2, -1, 0, 1, 2])],
                   np.float32)
    return ds, _core.Odometry(config_mod.core_config(cfg, ds.camera), lut)


def _reference_normalized_frames(images, min_std):
    """numpy model of the core's running grey-level reference."""
    out, ref = [], None
    for im in images:
        m, s = _core.grey_moments(im)
        if not (s >= min_std and s > 0):
            out.append(im)
            continue
        if ref is None:
            ref = (m, s)
            out.append(im)
            continue
        g = im.astype(np.float64)
        out.append(np.clip(np.floor(ref[0] + ref[1] / s * (g - m) + 0.5), 0, 255).astype(np.uint8))
        r = _core.GREY_REFERENCE_RATE
        ref = ((1 - r) * ref[0] + r * m, (1 - r) * ref[1] + r * s)
    return out


def test_normalized_run_registers_the_mapped_frames():
    """normalize_intensity = the raw run of the frames mapped onto the running reference (numpy model),
    through both entry points, a textureless frame passing through untouched; reset() forgets it."""
    ds, on = _normalized_odometry(True, frames=6)
    _, off = _normalized_odometry(False, frames=6)
    rng = np.random.default_rng(3)
    gains = 1.0 + 0.2 * rng.uniform(-1, 1, len(ds))
    images = [np.clip(np.rint(ds[i].image * gains[i] + 8 * rng.uniform(-1, 1)), 0, 255).astype(np.uint8)
              for i in range(len(ds))]
    images[3] = np.full_like(images[3], 40)  # textureless: passed as it is, the reference left alone
    t = list(ds.timestamps)
    mapped = _reference_normalized_frames(images, 2.0)
    expect = off.register_frames(mapped, t)
    got = on.register_frames(images, t)
    on.reset()
    single = [on.register_frame(im, ti) for im, ti in zip(images, t)]
    for a, b, c in zip(expect, got, single):
        assert a.motion == b.motion == c.motion and a.cost == b.cost == c.cost and a.flags == b.flags == c.flags
    assert got[3].flags & _core.FLAG_TEXTURELESS and got[4].flags & _core.FLAG_TEXTURELESS
    off.reset()
    raw = off.register_frames(images, t)
    assert any(a.cost != b.cost for a, b in zip(raw[1:], got[1:]))  # the mapping did change the frames


def test_texture_std_is_the_bevs_whatever_the_sky_holds():
    """Odometry.texture_std: the std of the frame's BEV as the step computes it (FrameResult.texture_std,
    raw grey levels), untouched by the rows the BEV does not read; a frame washed out on the road with a
    textured sky reads 0, as the step's own test reads it with normalize_intensity (which maps the frame by
    its whole image's moments) and flags it textureless; it changes nothing; a frame of another size is a
    FrameError."""
    from egoga import config as config_mod

    ds, off = _normalized_odometry(False, frames=3)
    _, on = _normalized_odometry(True, frames=3)
    core = config_mod.core_config(config_mod.load_config(None, {}), ds.camera)
    v0 = _core.bev_footprint(core.camera, core.bev)[1]
    images = [ds[i].image for i in range(3)]
    stds = [off.texture_std(im) for im in images]
    assert off.frames == 0 and min(stds) > 10
    got = off.register_frames(images, list(ds.timestamps))
    assert [r.texture_std for r in got] == stds
    sky = images[1].copy()
    sky[:v0] = np.random.default_rng(0).integers(0, 255, sky[:v0].shape, dtype=np.uint8)
    assert on.texture_std(sky) == stds[1]  # the rows above the footprint are not read
    washed = np.full_like(images[1], 255)
    washed[:v0] = sky[:v0]
    assert _core.grey_moments(washed)[1] > 50 and on.texture_std(washed) == 0.0
    r = on.register_frames([images[0], washed], list(ds.timestamps[:2]))[1]
    assert r.texture_std == 0.0 and r.flags & _core.FLAG_TEXTURELESS
    with pytest.raises(FrameError):
        on.texture_std(images[0][:, :-1])


def test_a_frame_of_noise_alone_is_textureless_whatever_its_normalisation():
    """A washed-out frame with its sensor's noise left (246 +- 3 grey levels): its whole image's std (3) is over
    min_texture_std (2), so normalize_intensity maps it with a gain of about 6 (the reference's std, 18, over
    3), and its BEV's std (1.4 as the camera gave it: the cells average the noise down) would read 8 on the
    mapped frame. The textureless test takes the gain out: the pair is textureless, as Odometry.texture_std says, and
    no search runs on the noise (without the gain taken out it did, and fell back only for its low
    confidence). FrameResult.texture_std is the camera's, the mapped BEV's over the gain."""
    ds, on = _normalized_odometry(True, frames=4)
    _, off = _normalized_odometry(False, frames=4)
    noise = np.clip(np.rint(246 + 3 * np.random.default_rng(1).standard_normal(ds[0].image.shape)), 0, 255)
    noise = noise.astype(np.uint8)
    assert _core.grey_moments(noise)[1] > 2.9 and on.texture_std(noise) < 1.5
    images = [ds[0].image, ds[1].image, noise, ds[3].image]
    for odo in (on, off):
        r = odo.register_frames(images, list(ds.timestamps))
        assert [bool(x.flags & _core.FLAG_TEXTURELESS) for x in r] == [False, False, True, True]
        assert r[2].generations == 0 and r[2].texture_std == pytest.approx(on.texture_std(noise), abs=0.05)
        assert r[1].texture_std == pytest.approx(on.texture_std(images[1]), rel=0.02)


def test_normalized_run_takes_out_a_per_frame_gain():
    """Every other frame at twice the contrast (exact in 8 bits): with normalize_intensity the run is
    as accurate as on the unchanged frames; on raw grey levels every pair is lost."""
    def errors(normalize, frames):
        ds, odo = _normalized_odometry(normalize)
        r = odo.register_frames(frames, list(ds.timestamps))[1:]
        return np.abs(np.array([x.motion for x in r]) - ds.motions).max(axis=0), [x.confidence for x in r]

    ds, _ = _normalized_odometry(True)
    base = [ds[i].image // 2 for i in range(len(ds))]  # 0..127, so 2 g + 1 is exact in 8 bits
    changed = [2 * b + 1 if i % 2 else b for i, b in enumerate(base)]
    clean, _ = errors(True, base)
    norm, conf = errors(True, changed)
    assert np.all(norm[:2] <= clean[:2] + 0.005) and np.degrees(norm[2]) < 0.2, (norm, clean)
    assert min(conf) > 0.5
    raw, raw_conf = errors(False, changed)  # measured: 1.08 m off, confidence 0 (every pair falls back)
    assert raw[0] > 0.5 and max(raw_conf) < 0.25, (raw, raw_conf)


def _slope(t, v):
    """Theil-Sen: the median of the slopes between every two points."""
    t, v = np.asarray(t, float), np.asarray(v, float)
    return float(np.median([(v[j] - v[i]) / (t[j] - t[i]) for i in range(len(t)) for j in range(i + 1, len(t))]))


def test_accel_scale_scales_each_pair_by_the_recent_slope_of_the_searched_speeds():
    """OdometryConfig.accel_scale: a pair's translation times 1 + s * a, a the Theil-Sen slope of
    the searched speeds over accel_window seconds (this pair included; none before 5 pairs). The
    searched speeds, recovered from the output as dx / (1 + s a) / dt, must give back every reported
    a, and a follows the synthetic car's own braking (-0.9 to -1.1 m/s^2): measured mean |error| 0.32
    and mean error -0.09 m/s^2 against the true speeds' slope over the same pairs (up to 0.82 on one
    pair: the searched speeds scatter by about 5 cm/s, and 4-7 of them span 0.3-0.6 s)."""
    from egoga import config as config_mod
    from egoga.datasets.synthetic import SyntheticDataset

    ds = SyntheticDataset(frames=14, seed=4)  # braking at about 1 m/s^2
    cfg = config_mod.load_config(None, {"device": "cpu"})
    oc = config_mod.core_config(cfg, ds.camera)
    assert oc.accel_scale == 0.0  # the synthetic body does not pitch: off unless asked
    oc.accel_scale, s = 0.05, 0.05
    assert oc.accel_window == pytest.approx(0.65)
    lut = np.array([(dx, 0.0, th) for dx in np.linspace(0.4, 1.2, 8) for th in np.radians([-2, -1, 0, 1, 2])],
                   np.float32)
    odo = _core.Odometry(oc, lut)
    rs = [odo.register_frame(ds[i].image, float(ds.timestamps[i])) for i in range(len(ds))]
    assert all(r.flags & _core.FLAG_FALLBACK == 0 for r in rs[1:])
    t = np.array([r.timestamp for r in rs])
    dx = np.array([r.motion[0] for r in rs])
    dy = np.array([r.motion[1] for r in rs])
    acc = np.array([r.accel for r in rs])
    assert np.all(acc[:5] == 0.0)  # the first frame and pairs 1-4: under 5 speeds
    raw = dx / np.clip(1.0 + s * acc, 0.9, 1.1) / 0.1  # the factor's clamp: kAccelScaleMax
    true_v = np.r_[0.0, np.hypot(ds.motions[:, 0], ds.motions[:, 1]) / 0.1]
    true_a = []
    for k in range(5, len(rs)):
        win = [j for j in range(1, k + 1) if t[j] >= t[k] - 0.65 - 1e-9]
        assert len(win) == min(k, 7)
        assert acc[k] == pytest.approx(_slope(t[win], raw[win]), abs=1e-4)
        true_a.append(_slope(t[win], true_v[win]))
    dev = acc[5:] - np.array(true_a)
    assert np.abs(dev).mean() < 0.5 and abs(dev.mean()) < 0.25, dev
    assert np.abs(acc[5:]).max() > 0.3  # the car does accelerate: a real correction
    # output only: the searches themselves are those of a run without it (the prior stays the search's)
    oc.accel_scale = 0.0
    plain = _core.Odometry(oc, lut)
    dx0 = np.array([plain.register_frame(ds[i].image, float(ds.timestamps[i])).motion[0] for i in range(len(ds))])
    np.testing.assert_allclose(raw * 0.1, dx0, rtol=1e-6)
    assert np.abs(dx[5:] / dx0[5:] - 1.0).max() > 0.01
    oc.accel_scale = s
    # dy is scaled alike (the factor is a scale of the translation); the yaw is left alone
    g = [r.genes for r in rs[5:]]
    np.testing.assert_allclose([x[1] for x in g], dy[5:])
    for bad in (0.2, math.nan):
        oc.accel_scale = bad
        with pytest.raises(ValueError, match="accel_scale"):
            oc.check()
    oc.accel_scale, oc.accel_window = 0.01, 0.01
    with pytest.raises(ValueError, match="accel_window"):
        oc.check()


def test_speed_gate_waits_for_its_history_and_keeps_the_prior():
    """OdometryConfig.max_accel on the core alone: a frame repeated within the first
    kSpeedGateHistory searched pairs is taken as the search found it (no reference yet); repeated
    later, its pair is flagged implausible + fallback, its forward motion and turn are the
    constant-velocity prior's bit for bit, and the prior stays that of the last accepted search.
    Out-of-range bounds are refused."""
    from egoga import config as config_mod
    from egoga.datasets.synthetic import SyntheticDataset

    ds = SyntheticDataset(frames=9)
    oc = config_mod.core_config(config_mod.load_config(None, {"device": "cpu"}), ds.camera)
    assert oc.max_accel == config_mod.MAX_ACCEL_ROAD  # a projecting camera's default
    lut = np.array([(dx, 0.0, 0.0) for dx in np.linspace(0.0, 1.2, 13)], np.float32)
    imgs = [ds[i].image for i in range(len(ds))]
    for rep, gated in ((2, False), (6, True)):  # frame rep+1 repeats frame rep; pairs before it: rep
        frames = imgs[:rep + 1] + [imgs[rep]] + imgs[rep + 1:]
        odo = _core.Odometry(oc, lut)
        rs, priors = [], []
        for i, im in enumerate(frames):
            priors.append(odo.prior)
            rs.append(odo.register_frame(im, 0.1 * i))
        r = rs[rep + 1]
        assert bool(r.flags & _core.FLAG_IMPLAUSIBLE) == gated and bool(r.flags & _core.FLAG_FALLBACK) == gated
        if gated:  # dx and the turn are the prior's (dy is the kinematic model's of them, as on every pair)
            assert (r.motion[0], r.motion[2]) == (priors[rep + 1][0], priors[rep + 1][2])
            assert priors[rep + 2] == priors[rep + 1]  # a gated pair leaves the prior alone
        else:
            assert abs(r.motion[0]) < 0.05  # the repeat's own zero motion
        assert not any(x.flags & _core.FLAG_IMPLAUSIBLE for x in rs[:rep + 1])
    assert oc.speed_slack == pytest.approx(config_mod.SPEED_SLACK_CELLS * 0.1)  # 2.5 cells of 0.1 m
    for bad in (-1.0, math.nan, 2000.0):
        oc.max_accel = bad
        with pytest.raises(ValueError, match="max_accel"):
            oc.check()
    oc.max_accel = 10.0
    for bad in (-0.1, math.nan, 200.0):
        oc.speed_slack = bad
        with pytest.raises(ValueError, match="speed_slack"):
            oc.check()


def test_stationary_rotation_prior_takes_the_pair_as_at_rest():
    """A RotationPrior with stationary set (the image showed the camera did not translate) gives the pair
    no translation and the measured rotation whatever the two frames show, flagged stationary and not a
    fallback, also where the search has nothing to go on (a textureless frame); the next prior is at
    rest with the attitude's running mean. At speed the speed gate refuses it (a camera that froze), as
    it refuses a searched stop. A fourth entry other than 0 / 1 is refused."""
    from egoga.datasets.synthetic import SyntheticDataset

    ds = SyntheticDataset(frames=8)
    oc = config_mod.core_config(config_mod.load_config(None, {"device": "cpu"}), ds.camera)
    lut = np.array([(dx, 0.0, 0.0) for dx in np.linspace(0.0, 1.2, 13)], np.float32)
    imgs = [ds[i].image for i in range(len(ds))]
    still = (0.001, 0.0002, -0.0003, True)
    odo = _core.Odometry(oc, lut)
    odo.register_frame(imgs[0], 0.0)
    r = odo.register_frame(imgs[1], 0.1, still)  # the frames are 1 m apart: only the prior says "at rest"
    assert r.motion[0] == 0.0 and r.motion[1] == 0.0  # no kinematic swing either: a car at rest
    assert r.motion[2] == pytest.approx(0.001)
    assert r.dpitch == pytest.approx(0.0002) and r.droll == pytest.approx(-0.0003)
    assert r.flags & _core.FLAG_STATIONARY and not r.flags & _core.FLAG_FALLBACK and r.flags & _core.FLAG_ROTATION_PRIOR
    assert odo.prior[0] == 0.0 and odo.prior[2] == pytest.approx(0.001)
    # without the flag the same pair is searched
    plain = _core.Odometry(oc, lut)
    plain.register_frame(imgs[0], 0.0)
    m = plain.register_frame(imgs[1], 0.1, still[:3])
    assert m.motion[0] == pytest.approx(ds.motions[0, 0], abs=0.1) and not m.flags & _core.FLAG_STATIONARY
    # a textureless frame at rest: stationary, textureless, no fallback
    dark = _core.Odometry(oc, lut)
    dark.register_frame(imgs[0], 0.0)
    r = dark.register_frame(np.zeros_like(imgs[0]), 0.1, still)
    assert r.flags & _core.FLAG_TEXTURELESS and r.flags & _core.FLAG_STATIONARY and not r.flags & _core.FLAG_FALLBACK
    assert r.motion[0] == 0.0
    # at speed: three searched pairs give the gate its speeds, then a stationary pair is a frozen camera
    gated = _core.Odometry(oc, lut)
    for i in range(5):
        prior = gated.prior
        r = gated.register_frame(imgs[i], 0.1 * i, still if i == 4 else None)
    assert r.flags & _core.FLAG_IMPLAUSIBLE and r.flags & _core.FLAG_FALLBACK and r.flags & _core.FLAG_STATIONARY
    assert (r.motion[0], r.motion[2]) == (prior[0], pytest.approx(0.001))  # the constant velocity, the measured yaw
    # with the gate off the same pair is taken at rest
    oc.max_accel = 0.0
    free = _core.Odometry(oc, lut)
    for i in range(5):
        r = free.register_frame(imgs[i], 0.1 * i, still if i == 4 else None)
    assert r.motion[0] == 0.0 and r.flags & _core.FLAG_STATIONARY and not r.flags & _core.FLAG_FALLBACK
    for bad in ((0.0, 0.0, 0.0, 2), (0.0, 0.0, 0.0, 0.5), (0.0, 0.0)):
        with pytest.raises(ValueError, match="rotation prior"):
            free.register_frame(imgs[5], 0.5, bad)


def _road_with_a_block(held, source, scale: float = 2.0):
    """The synthetic road at 1.1 m a pair (seed 3, its motions times `scale`; 0.55 m a pair at scale 1), a block
    of frame `source`'s road texture pasted at the same place (the lower third, middle third of the width) in
    the frames `held`: something that moves with the camera. Returns the dataset, its frames and a LUT
    reaching 1.2 `scale` m."""
    from egoga.datasets.synthetic import SyntheticDataset

    ds = SyntheticDataset(frames=9, seed=3)
    if scale != 1.0:
        ds.motions = ds.motions * scale
        ds.gt_vehicle_poses = trajectory.compose_motions(ds.motions)
    imgs = [ds[i].image.copy() for i in range(len(ds))]
    h, w = imgs[0].shape
    block = (slice(2 * h // 3, h), slice(w // 3, 2 * w // 3))
    for i in held:
        imgs[i][block] = ds[source].image[block]
    return ds, imgs, np.array([(dx, 0.0, 0.0) for dx in np.linspace(0.0, 1.2 * scale, 25)], np.float32)


def _lure_at_pair7(oc, imgs, lut, distance):
    """Pairs 1-6 of `imgs` (_road_with_a_block((6, 7), ...)) through a fresh estimator, none falling back, then
    pair 7 with the measured `distance` (None: no rotation prior). Returns the results of frames 0-6 and pair 7's."""
    odo = _core.Odometry(oc, lut)
    out = [odo.register_frame(imgs[i], 0.1 * i) for i in range(7)]
    assert not any(r.flags & _core.FLAG_FALLBACK for r in out)  # pairs 1-6: the recent speeds
    prior = None if distance is None else (0.0, 0.0, 0.0, False, distance)
    return out, odo.register_frame(imgs[7], 0.7, prior)


def test_speed_gate_takes_the_cost_minimum_near_the_expected_motion():
    """A textured block stands at the same place in frames 6 and 7 of the synthetic road driven at 1.1 m a
    pair (something that moves with the camera, as a car ahead at the same speed does): the search's
    global minimum is the block's, near zero motion. The speed gate refuses it, and the scan of the cost
    along dx within the gate's bound finds the road's own minimum near the expected motion, which the pair
    takes (flag implausible, no fallback). Measured: 1.032 m against the truth's 1.089; without the gate
    -0.042 m. The road's minimum beside the block is shallow: over GA seeds 0-5 the pair read from 0.066 m
    short to 0.003 m long, with ga.plane_leak 0 or 0.03 alike, so the bound is 0.08 m (the lure is 1.1 m
    away)."""
    ds, imgs, lut = _road_with_a_block((6, 7), 2)
    found = {}
    for gate in (config_mod.MAX_ACCEL_ROAD, 0.0):
        oc = config_mod.core_config(config_mod.load_config(None, {"device": "cpu"}), ds.camera)
        oc.max_accel = gate
        odo = _core.Odometry(oc, lut)
        rs = [odo.register_frame(imgs[i], 0.1 * i) for i in range(8)]
        found[gate] = rs[7]
    r = found[config_mod.MAX_ACCEL_ROAD]
    assert r.flags & _core.FLAG_IMPLAUSIBLE and not r.flags & _core.FLAG_FALLBACK, r.flags
    assert abs(r.motion[0] - ds.motions[6][0]) < 0.08, (r.motion, ds.motions[6])
    assert r.evaluations > found[0.0].evaluations  # the scan's evaluations are counted
    assert abs(found[0.0].motion[0]) < 0.2  # the lure the gate kept out


def test_speed_gate_measures_against_a_measured_distance():
    """RotationPrior's fifth entry, the translation's measured length (the image's road points): a search
    that leaves it is refused even before the gate has three speeds of its own, and takes the cost's
    minimum near it or, failing one, the distance itself (as any fallback does); a search that agrees with
    the recent speeds is kept whatever the distance says (the road points have outliers too)."""
    ds, imgs, lut = _road_with_a_block((1, 2), 5)  # from the first pair on: no history to gate with
    oc = config_mod.core_config(config_mod.load_config(None, {"device": "cpu"}), ds.camera)
    truth = [float(np.hypot(*ds.motions[k][:2])) for k in range(len(ds) - 1)]

    def run(dist):
        odo = _core.Odometry(oc, lut)
        out = [odo.register_frame(imgs[0], 0.0)]
        for i in range(1, 8):
            prior = (0.0, 0.0, 0.0, False, dist[i - 1]) if dist is not None else None
            out.append(odo.register_frame(imgs[i], 0.1 * i, prior))
        return out

    plain = run(None)
    assert abs(plain[2].motion[0]) < 0.3  # the lure, taken: no history yet
    # pair 1 holds the block in its second frame: the speed scan's find (confidence 0.45) is not taken
    assert not plain[1].flags & _core.FLAG_SPEED_SCAN
    measured = run(truth)
    r = measured[2]
    assert r.flags & _core.FLAG_IMPLAUSIBLE, r.flags
    assert abs(r.motion[0] - ds.motions[1][0]) < 0.05, (r.motion, ds.motions[1])
    # every pair within a BEV cell, the block's coming and going (low confidence) on the distance too
    assert all(abs(x.motion[0] - m[0]) < 0.1 for x, m in zip(measured[1:], ds.motions)), [x.motion for x in measured]
    assert measured[1].flags & _core.FLAG_LOW_CONFIDENCE and measured[1].motion[0] == pytest.approx(truth[0])
    # an outlier of the distance where the search agrees with the recent speeds: kept
    # (pair 7: pairs 4-6 gave the gate its three speeds)
    wrong = list(truth)
    wrong[6] = 0.4 * truth[6]
    r = run(wrong)[7]
    assert not r.flags & _core.FLAG_IMPLAUSIBLE and abs(r.motion[0] - ds.motions[6][0]) < 0.1, (r.flags, r.motion)
    odo = _core.Odometry(oc, lut)
    odo.register_frame(imgs[0], 0.0)
    for bad in ((0.0, 0.0, 0.0, False, -1000.0), (0.0, 0.0, 0.0, False, math.inf)):  # -1 m: reversing, allowed
        with pytest.raises(ValueError, match="distance"):
            odo.register_frame(imgs[1], 0.1, bad)


def test_a_distance_that_agrees_with_the_recent_speeds_vouches_for_no_lure():
    """The block's lure (about zero motion at pair 7, against 1.09 m) with a slack so wide (0.8 m) that it
    lies inside the tolerance of a measured distance of 0.95 m (0.2 d + 0.8 = 0.99 m) but off the recent
    speeds (1.11-1.13 m, bound 0.9 m). That distance agrees with the recent speeds, so it vouches for
    nothing they did not: the pair is refused and takes the distance, as without one it takes the
    constant velocity. A distance of 0.05 m, itself off the recent speeds (the speed did change), vouches
    for a search near it: kept. (Before, a search inside the distance's tolerance was kept whatever the
    distance: at 3.6 m a pair, 0.2 d is twice the recent speeds' bound, and KITTI 01 at speedup 3 read
    23.8 % with the road distance where it had read 13.9 % without.)"""
    ds, imgs, lut = _road_with_a_block((6, 7), 2)
    oc = config_mod.core_config(config_mod.load_config(None, {"device": "cpu"}), ds.camera)
    oc.speed_slack = 0.8

    def pair7(distance):
        return _lure_at_pair7(oc, imgs, lut, distance)[1]

    gate = _core.FLAG_IMPLAUSIBLE | _core.FLAG_FALLBACK
    plain = pair7(None)
    assert plain.flags & gate == gate, plain.flags
    agrees = pair7(0.95)
    assert agrees.flags & gate == gate and agrees.motion[0] == pytest.approx(0.95), (agrees.flags, agrees.motion)
    vouched = pair7(0.05)
    assert not vouched.flags & gate and abs(vouched.motion[0]) < 0.2, (vouched.flags, vouched.motion)


def test_a_fallback_takes_a_distance_only_where_it_and_the_recent_speeds_hold_each_other():
    """The block's lure at pair 7 (about zero motion against 1.09 m), refused, and no minimum near the expected
    motion: a fallback. With max_accel 50 m/s² the recent speeds' bound (50 dt² + 0.25 = 0.75 m) holds a
    measured distance of 0.6 m, but the recent speeds (1.11-1.13 m) lie outside that distance's own tolerance
    (0.2 d + 0.25 = 0.37 m): an outlier, as the road points give one at a low speed (KITTI 07, 0.155 m for
    0.542 inside a bound of 0.35 m), so the pair keeps the constant velocity instead of taking it (before, it
    took 0.6). A distance of 0.95 m, which each holds, is taken."""
    ds, imgs, lut = _road_with_a_block((6, 7), 2)
    oc = config_mod.core_config(config_mod.load_config(None, {"device": "cpu"}), ds.camera)
    oc.max_accel = 50.0
    gate = _core.FLAG_IMPLAUSIBLE | _core.FLAG_FALLBACK
    out, outlier = _lure_at_pair7(oc, imgs, lut, 0.6)
    last = out[-1]
    assert outlier.flags & gate == gate, outlier.flags
    assert outlier.motion[0] == pytest.approx(last.motion[0]), (outlier.motion, last.motion)  # constant velocity
    assert abs(outlier.motion[0] - ds.motions[6][0]) < 0.1, (outlier.motion, ds.motions[6])
    _, held = _lure_at_pair7(oc, imgs, lut, 0.95)
    assert held.flags & gate == gate and held.motion[0] == pytest.approx(0.95), (held.flags, held.motion)


def test_an_outlier_distance_at_a_low_speed_is_not_taken():
    """The same road at 0.55 m a pair (its own motions, the default gate: a bound of 0.35 m at 10 Hz) and the
    block's lure at pair 7. A measured distance of 0.22 m lies inside the recent speeds' bound, but they lie
    outside its own tolerance (0.2 d + 0.25 = 0.294 m, against a gap of some 0.33 m): it counts for nothing,
    neither for the scan near the expected motion nor for the fallback. The scan looks within the recent
    speeds' bound (here it finds no minimum inside that passes), and the fallback
    keeps the constant velocity, within a few centimetres of the truth. Before, the distance counted: the scan
    looked where its bound and theirs overlap (up to 0.51 m, short of the truth), and the fallback took
    0.22 m."""
    ds, imgs, lut = _road_with_a_block((6, 7), 2, scale=1.0)
    oc = config_mod.core_config(config_mod.load_config(None, {"device": "cpu"}), ds.camera)
    truth = float(ds.motions[6][0])
    out, r = _lure_at_pair7(oc, imgs, lut, 0.22)
    last = out[-1]
    gap = sorted(x.motion[0] for x in out[4:7])[1] - 0.22  # from the recent speeds' median (pairs 4-6)
    assert 0.294 < gap <= 0.35, gap  # inside the recent speeds' bound, outside the distance's
    gate = _core.FLAG_IMPLAUSIBLE | _core.FLAG_FALLBACK
    assert r.flags & gate == gate, r.flags
    assert r.motion[0] == pytest.approx(last.motion[0]) and abs(r.motion[0] - truth) < 0.08, (r.motion, truth)


def _road_with_a_flat_stretch(dx, flat):
    """The synthetic road (seed 3, DEFAULT_CAMERA) driven straight at the forward motions `dx` [m a pair] at
    10 Hz, the frames `flat` replaced by one flat grey (textureless: the pairs that touch them measure
    nothing), and a LUT reaching 1.2 m."""
    from egoga.datasets.synthetic import SyntheticDataset

    ds = SyntheticDataset(frames=len(dx) + 1, seed=3)
    ds.motions = np.c_[dx, np.zeros_like(dx), np.zeros_like(dx)].astype(ds.motions.dtype)
    ds.gt_vehicle_poses = trajectory.compose_motions(ds.motions)
    imgs = [ds[i].image for i in range(len(ds))]
    for i in flat:
        imgs[i] = np.full_like(imgs[0], 128)
    return imgs, np.array([(d, 0.0, 0.0) for d in np.linspace(0.0, 1.2, 25)], np.float32)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_speeds_measured_before_a_stretch_without_one_do_not_refuse_the_speed_after_it(seed):
    """The synthetic road at 0.5 m a pair for six pairs, then a stretch of ten flat grey frames (textureless:
    no speed measured, the constant velocity carried on) over which the car speeds up at 5 m/s² to 1.0 m a
    pair. The first pair searched after the stretch reads 1.0 m, 0.5 m off the recent speeds, which were
    measured 1.2 s earlier. Their bound grows with that time: max_accel dt 1.2 s + speed_slack = 1.45 m at
    10 Hz, and the pair is taken; the recent speeds then start again from it (else the median of the two stale
    ones would refuse the next pair, and it does without the restart). With the bound of consecutive pairs
    (max_accel dt² + speed_slack = 0.35 m), as before, it and the next two were refused and carried the stale
    0.5 m on (0.496 m), 1.5 m short on those three. Each pair after the stretch must lie within half a BEV cell
    (5 cm) of the truth: the road's pairs at these speeds read within 1-2 cm (0.993-1.006 m at GA seed 0)."""
    dx = np.r_[np.full(6, 0.5), np.linspace(0.55, 1.0, 10), np.full(5, 1.0)]
    imgs, lut = _road_with_a_flat_stretch(dx, range(7, 17))
    cfg = config_mod.load_config(None, {"device": "cpu", "ga": {"seed": seed}})
    oc = config_mod.core_config(cfg, DEFAULT_CAMERA)
    assert oc.max_accel == config_mod.MAX_ACCEL_ROAD and oc.speed_slack == pytest.approx(0.25)
    odo = _core.Odometry(oc, lut)
    rs = [odo.register_frame(im, 0.1 * i) for i, im in enumerate(imgs)]
    assert all(r.flags & _core.FLAG_TEXTURELESS for r in rs[7:18])  # pairs 7-17 touch a flat frame
    assert not any(r.flags & _core.FLAG_FALLBACK for r in rs[1:7])
    for k in range(18, 22):  # the pairs after the stretch: searched and taken
        r = rs[k]
        assert not r.flags & (_core.FLAG_IMPLAUSIBLE | _core.FLAG_FALLBACK), (k, r.flags)
        assert abs(r.motion[0] - dx[k - 1]) < 0.05, (k, r.motion, dx[k - 1])


def test_a_short_stretch_without_speeds_still_refuses_a_repeated_frame():
    """The gate's other side after a stretch: the road at 1.1 m a pair, two flat frames (three pairs that
    measure nothing), and the first frame after them repeated. The repeat's pair, 0.4 s after the last pair
    that measured anything, has a bound of 10 * 0.1 * 0.4 + 0.25 = 0.65 m, and its zero motion lies 1.1 m off
    the recent speeds: it is refused (flags implausible and fallback) and keeps the constant velocity, as on a
    road without the stretch. The pair after it moves 1.1 m again and is taken. A guard against widening the bound
    too far (the previous bound, 0.35 m, refuses it too), not a test of the mend."""
    dx = np.full(14, 1.1)
    imgs, lut = _road_with_a_flat_stretch(dx, (7, 8))
    imgs = imgs[:10] + [imgs[9]] + imgs[10:]  # frame 10 repeats frame 9: pair 10 reads zero
    oc = config_mod.core_config(config_mod.load_config(None, {"device": "cpu"}), DEFAULT_CAMERA)
    odo = _core.Odometry(oc, lut)
    rs = [odo.register_frame(im, 0.1 * i) for i, im in enumerate(imgs)]
    assert all(r.flags & _core.FLAG_TEXTURELESS for r in rs[7:10])
    assert not any(r.flags & _core.FLAG_FALLBACK for r in rs[1:7])
    gate = _core.FLAG_IMPLAUSIBLE | _core.FLAG_FALLBACK
    assert rs[10].flags & gate == gate, rs[10].flags
    assert abs(rs[10].motion[0] - 1.1) < 0.05, rs[10].motion  # constant velocity, not the repeat's stop
    assert not rs[11].flags & gate and abs(rs[11].motion[0] - 1.1) < 0.05, (rs[11].flags, rs[11].motion)


def test_kinematic_dy_is_the_arc_of_the_rear_axle():
    """odometry.hpp kinematic_dy against the geometry: the rear axle L behind the origin drives a
    circular arc along its heading (turned by the crab angle), and the origin rides on the body."""
    for dx, th, lever, crab in ((1.0, 0.0, 0.85, 0.0), (1.0, 0.0, 0.85, 0.002), (0.8, 0.05, 0.0, 0.0),
                                (0.8, 0.05, 0.85, 0.0), (0.3, -0.2, 1.7, -0.001), (0.0, 0.1, 1.0, 0.0)):
        # the axle's arc: its chord c points at th / 2; the origin is the axle plus R(th) (L, 0)
        c = (dx + lever * (1.0 - math.cos(th))) / math.cos(th / 2)
        ox = c * math.cos(th / 2) - lever + lever * math.cos(th)
        oy = c * math.sin(th / 2) + lever * math.sin(th)
        assert ox == pytest.approx(dx, abs=1e-12)
        assert _core.kinematic_dy(dx, th, lever, crab) == pytest.approx(oy + crab * dx, abs=1e-12)
    assert _core.kinematic_dy(1.0, 0.0, 0.85) == 0.0  # straight ahead: no lateral motion


def test_nonholonomic_output_takes_the_lateral_motion_from_the_kinematics():
    """OdometryConfig.nonholonomic: each output dy is kinematic_dy of the pair's dx and turn, the
    searches are those of a run without it (output only), and on the synthetic road, whose car drives
    arcs about the vehicle origin (lever arm 0), the lateral error drops to the yaw's share: measured
    mean |error| 0.21 mm against 2.8 mm searched over these 9 pairs (the GA's own turn, 0.016 deg)."""
    from egoga.datasets.synthetic import SyntheticDataset

    ds = SyntheticDataset(frames=10, seed=2)
    cfg = config_mod.load_config(None, {"device": "cpu", "odometry": {"lateral": "search"}})
    oc = config_mod.core_config(cfg, ds.camera)
    assert not oc.nonholonomic
    lut = np.array([(dx, 0.0, th) for dx in np.linspace(0.4, 1.2, 8) for th in np.radians([-2, -1, 0, 1, 2])],
                   np.float32)

    def run(on):
        oc.nonholonomic, oc.lever_arm, oc.crab_angle = on, 0.0, 0.0
        odo = _core.Odometry(oc, lut)
        return [odo.register_frame(ds[i].image, float(ds.timestamps[i])) for i in range(len(ds))][1:]

    searched, kin = run(False), run(True)
    for a, b in zip(searched, kin):
        assert a.genes[0] == b.genes[0] and a.genes[2:] == b.genes[2:] and a.cost == b.cost  # same search
        assert b.motion[1] == pytest.approx(_core.kinematic_dy(b.motion[0], b.motion[2], 0.0, 0.0), abs=1e-7)
    true_dy = ds.motions[:, 1]
    err_s = np.abs(np.array([r.motion[1] for r in searched]) - true_dy)
    err_k = np.abs(np.array([r.motion[1] for r in kin]) - true_dy)
    assert err_k.mean() < 0.5e-3 and err_k.mean() < err_s.mean() / 5, (err_k.mean(), err_s.mean())
    for field, bad in (("lever_arm", 11.0), ("lever_arm", math.nan), ("crab_angle", 0.2)):
        oc.lever_arm, oc.crab_angle = 0.0, 0.0
        setattr(oc, field, bad)
        with pytest.raises(ValueError, match=field):
            oc.check()


def test_a_short_pair_moves_the_attitude_mean_less():
    """GaConfig.plane_motion_ref: a pair of searched translation d < ref weighs plane_smoothing (d/ref)^2
    in the running mean of the attitude that seeds the next search (Odometry.prior); 0 weighs every
    pair alike. The mean then leaks plane_leak of the way back to the mounting (the default 0.03; 0
    leaves it). Out of range is a typed error."""
    from egoga.datasets.synthetic import SyntheticDataset

    assert _core.attitude_weight(0.1, 0.5, 0.25) == pytest.approx(0.025)
    assert _core.attitude_weight(0.1, 0.5, 0.8) == 0.1 and _core.attitude_weight(0.1, 0.0, 0.01) == 0.1
    assert _core.attitude_weight(0.1, 0.5, 0.0) == 0.0
    ds = SyntheticDataset(frames=4, seed=3, body_pitch=0.003)
    lut = np.array([(dx, 0.0, th) for dx in np.linspace(0.4, 1.2, 8) for th in np.radians([-2, -1, 0, 1, 2])],
                   np.float32)
    for ref, leak in ((0.0, 0.0), (5.0, 0.0), (0.0, None)):  # the synthetic car's 0.4-1.4 m pairs: full
        # weight at 0, a share at 5 m; None: the default leak
        ga = {"plane_motion_ref": ref} if leak is None else {"plane_motion_ref": ref, "plane_leak": leak}
        cfg = config_mod.load_config(None, {"device": "cpu", "ga": ga})
        keep = 1.0 - (0.03 if leak is None else leak)
        oc = config_mod.core_config(cfg, ds.camera)
        odo = _core.Odometry(oc, lut)
        odo.register_frame(ds[0].image, 0.0)
        for i in (1, 2, 3):
            before = odo.prior
            r = odo.register_frame(ds[i].image, float(ds.timestamps[i]))
            g = r.genes
            after = odo.prior
            d = math.hypot(after[0], after[1])  # the searched translation (the prior's motion)
            w = 0.1 if ref == 0.0 else 0.1 * (d / ref) ** 2
            assert after[3] == pytest.approx(keep * ((1 - w) * before[3] + w * (g[3] + g[4])), abs=1e-7)
            assert after[5] == pytest.approx(keep * ((1 - w) * before[5] + w * (g[5] + g[6])), abs=1e-7)
            # the motion is the search's own (the output's dy is the synthetic car's kinematics')
            assert (after[0], after[2]) == (g[0], g[2])
    g = _core.GaConfig()
    for bad in (-0.1, 101.0, math.nan):
        g.plane_motion_ref = bad
        with pytest.raises(ValueError, match="plane_motion_ref"):
            g.check()
    g = _core.GaConfig()
    for bad in (-0.01, 1.0, math.nan):
        g.plane_leak = bad
        with pytest.raises(ValueError, match="plane_leak"):
            g.check()


def test_a_pair_with_no_speed_to_start_from_is_scanned_along_dx():
    """The first pair's seeds are a stop (the prior) and the LUT. A LUT of slow motions only (a log
    that starts faster than its LUT's drives went) leaves the synthetic road's ~1 m pairs out of the
    seeds' reach (without the scan, and without the yaw, its pairs read 0.28-0.62 m); the scan along dx
    finds the basin and a second search from it takes the pair (flag speed_scan). Once a speed is
    accepted the prior carries it, and the next pairs are not scanned; a LUT that reaches the speed
    gives no scan at all. Without a measured yaw the scan spans the yaw as well."""
    from egoga.datasets.synthetic import SyntheticDataset

    ds = SyntheticDataset(frames=5)
    oc = config_mod.core_config(config_mod.load_config(None, {"device": "cpu"}), ds.camera)
    imgs = [ds[i].image for i in range(len(ds))]
    truth = ds.motions[:, 0]
    assert truth.min() > 0.8  # the synthetic road's pairs, against the slow LUT's 0.3 m

    def run(lut):  # with the measured yaw, as the pipeline's front end gives it
        odo = _core.Odometry(oc, np.array([(dx, 0.0, 0.0) for dx in lut], np.float32))
        odo.register_frame(imgs[0], 0.0)
        return [odo.register_frame(imgs[i], 0.1 * i, (float(ds.motions[i - 1, 2]), 0.0, 0.0))
                for i in range(1, len(imgs))]

    slow = run(np.linspace(0.0, 0.3, 7))
    assert slow[0].flags & _core.FLAG_SPEED_SCAN and not slow[0].flags & _core.FLAG_FALLBACK
    # the batched call (the next frame resampled ahead of the second search) gives the same pairs
    batched = _core.Odometry(oc, np.array([(dx, 0.0, 0.0) for dx in np.linspace(0.0, 0.3, 7)], np.float32))
    rot = [None] + [(float(ds.motions[i - 1, 2]), 0.0, 0.0) for i in range(1, len(imgs))]
    b = batched.register_frames(imgs, [0.1 * i for i in range(len(imgs))], rot)[1:]
    assert [(x.motion, x.flags, x.cost) for x in b] == [(x.motion, x.flags, x.cost) for x in slow]
    for r, t in zip(slow, truth):  # measured: within 0.015 m, as with the full LUT
        assert r.motion[0] == pytest.approx(t, abs=0.03)
    assert not any(r.flags & _core.FLAG_SPEED_SCAN for r in slow[1:])
    # without the measured yaw the scan spans the yaw too (the pair turns 1.1 deg): measured 1.055 m
    blind = _core.Odometry(oc, np.array([(dx, 0.0, 0.0) for dx in np.linspace(0.0, 0.3, 7)], np.float32))
    blind.register_frame(imgs[0], 0.0)
    r = blind.register_frame(imgs[1], 0.1)
    assert r.flags & _core.FLAG_SPEED_SCAN and r.motion[0] == pytest.approx(truth[0], abs=0.03)
    assert r.motion[2] == pytest.approx(ds.motions[0, 2], abs=0.003)
    full = run(np.linspace(0.0, 1.5, 16))
    assert not any(r.flags & _core.FLAG_SPEED_SCAN for r in full)
    assert slow[0].evaluations > full[0].evaluations  # a second search
    # generations and evaluations count the same searches: P seeds and P/2 children a generation for
    # each search, plus the scan's samples along dx (the yaw is measured: one row of ACQUIRE_SAMPLES) on a
    # first pair, whose scan runs whether or not it finds another basin
    pop, scan = oc.ga.population, _core.ACQUIRE_SAMPLES
    assert scan == 64
    assert full[1].evaluations == pop + full[1].generations * (pop - pop // 2)
    assert full[0].evaluations == pop + full[0].generations * (pop - pop // 2) + scan
    assert slow[0].evaluations == 2 * pop + slow[0].generations * (pop - pop // 2) + scan
    for r, t in zip(full, truth):
        assert r.motion[0] == pytest.approx(t, abs=0.03)


def test_a_measured_attitude_change_the_road_refuses_is_searched_instead():
    """A car pulling away at 1.5-4 cm a pair: the image's essential matrix has almost no baseline to go
    on, and on the replayed KITTI 07 it gave pitch and roll changes of 0.6 and 1.1 deg that were not
    there. Locked, they leave the pair at confidence 0.20-0.28 (one read 17 cm backwards). The pair is
    searched again with them free (flag attitude_free), from the measured yaw: the forward motion lands
    within 0.015 m (a sixth of a BEV cell; with the true attitude measured, within 0.002 m). A measured
    attitude that fits is kept, and nothing is searched twice."""
    from egoga.datasets.synthetic import SyntheticDataset

    pull = np.array([[0.015, 0.0, 0.0], [0.02, 0.0, 0.0], [0.03, 0.0, 0.0], [0.04, 0.0, 0.0]])
    ds = SyntheticDataset(frames=5, motions=pull, timestamps=0.1 * np.arange(5))
    oc = config_mod.core_config(config_mod.load_config(None, {"device": "cpu"}), ds.camera)
    imgs = [ds[i].image for i in range(len(ds))]
    lut = np.array([(dx, 0.0, 0.0) for dx in np.linspace(0.0, 1.5, 16)], np.float32)

    def run(dpitch, droll, batched=False):
        odo = _core.Odometry(oc, lut)
        rot = [None] + [(0.0, dpitch, droll)] * (len(imgs) - 1)
        if batched:
            return odo.register_frames(imgs, [0.1 * i for i in range(len(imgs))], rot)[1:]
        odo.register_frame(imgs[0], 0.0)
        return [odo.register_frame(imgs[i], 0.1 * i, rot[i]) for i in range(1, len(imgs))]

    wrong = run(-0.010, -0.020)
    assert all(r.flags & _core.FLAG_ATTITUDE_FREE for r in wrong)
    for r, t in zip(wrong, pull[:, 0]):
        assert r.motion[0] == pytest.approx(t, abs=0.02) and r.confidence > 0.5
    assert [(x.motion, x.flags, x.cost) for x in run(-0.010, -0.020, batched=True)] == \
        [(x.motion, x.flags, x.cost) for x in wrong]
    right = run(0.0, 0.0)
    assert not any(r.flags & _core.FLAG_ATTITUDE_FREE for r in right)
    for r, t in zip(right, pull[:, 0]):
        assert r.motion[0] == pytest.approx(t, abs=0.005)
    assert wrong[0].evaluations > right[0].evaluations  # the second search
    pop = oc.ga.population  # generations summed over both searches, as the evaluations are (pair 1: no scan)
    assert right[1].evaluations == pop + right[1].generations * (pop - pop // 2)
    assert wrong[1].evaluations == 2 * pop + wrong[1].generations * (pop - pop // 2)


@pytest.mark.parametrize("call", ["search", "evaluate", "load_frame"])
def test_the_diagnostics_let_other_threads_run(call):
    """search, evaluate, load_frame (and bev, the constructor) release the GIL while the core works, as
    register_frame does: a Python thread counts on meanwhile. The worker reads the counter just before the
    call and just after it. The main thread counts only while it holds the GIL and waits (handing the GIL
    over) between counts; with the switch interval at 100 s no thread is made to hand it over, so the
    counter moves during the call only if the call let go of it (the calls held it before: 0 counts)."""
    import sys
    import threading

    rng = np.random.default_rng(4)
    odo, *_ = _two_frame_odometry(rng)
    frame = rng.integers(0, 256, (90, 160), dtype=np.uint8)  # _two_frame_odometry's camera
    work = {
        "search": lambda: odo.search(0, 1, (0.1, 0, 0, 0, 0, 0, 0), 1),
        "evaluate": lambda: odo.evaluate(0, 1, np.tile(np.float32([[0.1, 0, 0]]), (20000, 1))),
        "load_frame": lambda: [odo.load_frame(frame, 2) for _ in range(2000)],
    }[call]
    counter, seen, started, done = [0], [], threading.Event(), threading.Event()

    def worker():
        started.set()
        try:
            before = counter[0]
            work()
            seen.append(counter[0] - before)
        except Exception as e:  # noqa: BLE001  (reported below, not left to hang the main thread)
            seen.append(e)
        finally:
            done.set()

    old = sys.getswitchinterval()
    sys.setswitchinterval(100.0)
    try:
        t = threading.Thread(target=worker)
        t.start()
        started.wait()
        while not done.wait(0.001):  # waits without the GIL; counts with it
            counter[0] += 1
        t.join()
    finally:
        sys.setswitchinterval(old)
    assert isinstance(seen[0], int) and seen[0] > 0, seen


def test_a_measured_distance_is_weighed_into_the_forward_motion_on_the_searchs_scale():
    """odometry.distance_weight: the synthetic road at 0.45-0.95 m a pair, each pair's measured distance 7 %
    long (a bias of the road points' height) with a +-3 % scatter, pair 26's 40 % long (a lost track). The
    distance's scale is the median ratio of the searched motion to the distance over the pairs before that
    had both over 0.5 m (at least 20 of them), so once it holds 20 each such output dx is the search's plus
    0.3 of the way to the distance on that scale; pair 26's lies more than 15 % off and is left out, and
    counts in the scale's median as any other; pairs under 0.5 m neither count nor are weighed. The
    searches are the same as with the weight 0 (the next pair's prior stays the search's), so the outputs
    follow from them exactly."""
    n = 34
    dx = 0.7 + 0.25 * np.sin(np.arange(n) / 3.0)
    imgs, lut = _road_with_a_flat_stretch(dx, [])
    scatter = 0.03 * np.where(np.arange(n) % 3 == 0, 1.0, -0.5)
    dist = dx * 1.07 * (1 + scatter)
    dist[25] = dx[25] * 1.4  # pair 26
    runs = {}
    for w in (0.0, 0.3):
        cfg = config_mod.load_config(None, {"device": "cpu", "odometry": {"distance_weight": w}})
        oc = config_mod.core_config(cfg, DEFAULT_CAMERA)
        assert oc.distance_weight == w
        odo = _core.Odometry(oc, np.array([(d, 0.0, 0.0) for d in np.linspace(0.0, 1.2, 25)], np.float32))
        runs[w] = [odo.register_frame(imgs[0], 0.0)] + [
            odo.register_frame(im, 0.1 * k, (0.0, 0.0, 0.0, False, float(dist[k - 1])))
            for k, im in enumerate(imgs[1:], start=1)]
    base, fused = runs[0.0], runs[0.3]
    assert [r.cost for r in base] == [r.cost for r in fused]  # the same searches
    assert not any(r.flags & (_core.FLAG_FALLBACK | _core.FLAG_IMPLAUSIBLE) for r in base[1:])
    ratios, weighed = [], []
    for k in range(1, n + 1):
        b, f, d = float(base[k].motion[0]), float(fused[k].motion[0]), float(dist[k - 1])
        expect, on = b, False
        if b > 0.5 and d > 0.5:
            if len(ratios) >= 20:
                c = float(np.median(ratios[-100:]))
                if abs(c * d - b) < 0.15 * b:
                    expect, on = b + 0.3 * (c * d - b), True
            ratios.append(b / d)
        if on:
            weighed.append(k)
        assert bool(fused[k].flags & _core.FLAG_DISTANCE_FUSED) == on, k
        assert not base[k].flags & _core.FLAG_DISTANCE_FUSED
        assert f == pytest.approx(expect, rel=1e-6), k
    short = [k for k in range(1, n + 1) if float(base[k].motion[0]) <= 0.5]
    assert len(weighed) >= 5 and 26 not in weighed and short, (weighed, short)  # 27-31 (measured)
    assert not set(short) & set(weighed)
    for bad in (-0.1, 1.5, math.nan):
        with pytest.raises(ConfigError, match="distance_weight"):
            config_mod.load_config(None, {"odometry": {"distance_weight": bad}})


def test_the_scenes_moments_and_coarse_texture_leave_the_vehicles_pixels_out():
    """grey_moments with a scene mask counts the mask's non-zero pixels only (numpy's moments of them, to
    rounding); coarse_texture_std takes only the 4-pixel blocks wholly in the scene: a bottom-rows mask gives
    the crop's value, and a white frame with a textured bonnet reads as without texture under its mask."""
    from egoga.rotation import coarse_texture_std

    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, (64, 96), dtype=np.uint8)
    scene = np.full(img.shape, 255, np.uint8)
    scene[40:, 20:70] = 0
    mean, std = _core.grey_moments(img, scene)
    kept = img[scene != 0].astype(float)
    assert mean == pytest.approx(kept.mean(), abs=1e-9) and std == pytest.approx(kept.std(), abs=1e-9)
    assert _core.grey_moments(img, None) == _core.grey_moments(img)
    with pytest.raises(ConfigError, match="the scene mask must be the frame's size"):
        _core.grey_moments(img, scene[1:])
    rows = np.full(img.shape, 255, np.uint8)
    rows[-10:] = 0
    assert coarse_texture_std(img, rows) == pytest.approx(coarse_texture_std(img[:-10]), rel=1e-6)
    white = np.full(img.shape, 255, np.uint8)
    white[40:, 20:70] = img[40:, 20:70]  # a bonnet's texture on a washed-out frame
    assert coarse_texture_std(white) > 10 and coarse_texture_std(white, scene) == 0.0
