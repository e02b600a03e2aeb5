"""CUDA backend: CPU/GPU parity (runs where a CUDA device is usable) and device selection errors."""

from __future__ import annotations

import numpy as np
import pytest

import egoga
from egoga import _core
from egoga import config as config_mod
from egoga.datasets.synthetic import SyntheticDataset
from egoga.errors import BackendError, ConfigError
from egoga.pipeline import OdometryPipeline

gpu = pytest.mark.skipif(not egoga.has_cuda(), reason="no usable CUDA device")


def _odometry(device: str, frames: int = 10, odometry: dict | None = None, **ga):
    ds = SyntheticDataset(frames=frames, seed=3)
    over = {"device": device, **({"ga": ga} if ga else {}), **({"odometry": odometry} if odometry else {})}
    cfg = config_mod.load_config(None, over)
    pipe = OdometryPipeline(ds, cfg)
    return ds, pipe, pipe.make_odometry()


@pytest.mark.skipif(egoga.has_cuda(), reason="a CUDA device is usable here")
def test_cuda_request_without_device_raises_typed_error():
    with pytest.raises(BackendError, match="cuda"):
        _odometry("cuda")


@pytest.mark.skipif(egoga.has_cuda(), reason="a CUDA device is usable here")
def test_auto_falls_back_to_cpu_with_a_warning():
    with pytest.warns(RuntimeWarning, match="CPU"):
        _, _, odo = _odometry("auto")
    assert odo.device == "cpu"


@gpu
def test_auto_picks_cuda():
    _, _, odo = _odometry("auto")
    assert odo.device.startswith("cuda")


@pytest.mark.parametrize("bad", ["cuda:", "cuda:-1", "cuda:x", "cuda:1:2", "gpu", "CUDA", ["cuda"], 0])
def test_a_device_setting_is_auto_cpu_cuda_or_a_cuda_ordinal(bad):
    assert config_mod.parse_device("cuda:3") == ("cuda", 3) and config_mod.parse_device("cuda") == ("cuda", -1)
    with pytest.raises(ConfigError, match="cuda:N"):
        config_mod.load_config(None, {"device": bad})
    oc = config_mod.core_config(config_mod.load_config(None, {"device": "cuda:2"}), SyntheticDataset(frames=2).camera)
    assert oc.device == _core.Device.cuda and oc.cuda_device == 2
    oc.device = _core.Device.cpu  # an ordinal with the CPU backend is a contradiction, not a silent CPU run
    with pytest.raises(ConfigError, match="cuda_device"):
        oc.check()


def test_auto_resolves_to_a_setting_a_rerun_can_take():
    """robustness reran its disturbed runs on the clean run's device, written as the backend's name: on a card
    "cuda:NVIDIA ..." is no setting, and every run after the clean one stopped with an AttributeError."""
    assert config_mod.resolved_device("auto", "cuda:NVIDIA H100 80GB HBM3") == "cuda"
    assert config_mod.resolved_device("auto", "cpu") == "cpu"
    assert config_mod.resolved_device("cuda:1", "cuda:NVIDIA H100 80GB HBM3") == "cuda:1"


@pytest.mark.skipif(egoga.has_cuda(), reason="a CUDA device is usable here")
@pytest.mark.filterwarnings("ignore:the LUT is built from egoga's built-in road motions")
def test_a_named_cuda_device_without_one_raises_naming_it():
    from egoga.estimator import Estimator

    with pytest.raises(BackendError, match="device='cuda:1' requested"):
        _odometry("cuda:1")
    with pytest.raises(BackendError, match="device='cuda:0' requested"):  # the stream's estimator takes it too
        Estimator(SyntheticDataset(frames=2).camera, config={"device": "cuda:0"})


@gpu
def test_a_cuda_device_by_ordinal_runs_there_and_an_absent_one_is_named():
    """device = "cuda:N" runs the search on card N (its results the current card's, bit for bit); a card that is
    not visible stops with the count, on device=auto too (a card named and absent is no reason for the CPU)."""
    n = egoga.cuda_device_count()
    ds, _, base = _odometry("cuda")
    assert base.cuda_device == 0
    runs = {}
    for k in range(min(n, 2)):
        _, pipe, odo = _odometry(f"cuda:{k}")
        assert odo.cuda_device == k and odo.device.startswith("cuda")
        runs[k] = [odo.register_frame(ds[i].image, ds.timestamps[i]).pose for i in range(len(ds))]
    ref = [base.register_frame(ds[i].image, ds.timestamps[i]).pose for i in range(len(ds))]
    for poses in runs.values():
        assert poses == ref
    with pytest.raises(BackendError, match=f"device='cuda:{n}' requested, but CUDA device {n} is not visible: {n} "):
        _odometry(f"cuda:{n}")
    oc = config_mod.core_config(config_mod.load_config(None, {"device": "auto"}), ds.camera)
    oc.cuda_device = n
    with pytest.raises(BackendError, match=f"CUDA device {n} is not visible"):
        _core.Odometry(oc, np.zeros((0, 3), np.float32))


@gpu
def test_a_robustness_run_on_auto_reruns_on_the_card(tmp_path):
    """The disturbed runs take the clean run's device as a setting (they stopped after the clean run on a card)."""
    from egoga.experiments import robustness

    cfg = config_mod.load_config(None, {"bev": {"res": 0.2}, "ga": {"population": 16, "max_iter": 10}})
    res = robustness.run_robustness_experiment(max_frames=8, levels={"noise": (10,)}, device="auto", config=cfg)
    assert len(res.rows) == 2 and {r["summary"]["device"][:5] for r in res.summary["runs"]} == {"cuda:"}


def _candidates(seed: int, n: int) -> np.ndarray:
    """(n, 7) random car motions with attitude genes."""
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(0.5, 1.5, n), rng.uniform(-0.2, 0.2, n), rng.uniform(-0.05, 0.05, n)]
                           + [rng.uniform(-0.01, 0.01, n) for _ in range(4)]).astype(np.float32)


@gpu
def test_bev_and_costs_bit_identical():
    ds, _, cpu = _odometry("cpu")
    _, _, gpu_ = _odometry("cuda")
    cands = _candidates(0, 64)
    cands[:16, 3:] = 0.0  # rigid warps (no attitude genes) and homographies
    for k in (0, 5):
        for odo in (cpu, gpu_):
            odo.load_frame(ds[k].image, 0)
            odo.load_frame(ds[k + 1].image, 1)
        np.testing.assert_array_equal(cpu.bev(0), gpu_.bev(0))
        np.testing.assert_array_equal(cpu.bev(1), gpu_.bev(1))
        c_cpu, n_cpu = cpu.evaluate(0, 1, cands)
        c_gpu, n_gpu = gpu_.evaluate(0, 1, cands)
        np.testing.assert_array_equal(n_cpu, n_gpu)
        np.testing.assert_array_equal(c_cpu, c_gpu)


@gpu
def test_candidates_off_the_grid_cost_alike():
    """Candidates beyond int's range, with an angle beyond reduction, or whose warp crosses frame
    k+1's horizon: the host and the device decide every such sample on the floats, alike."""
    ds, _, cpu = _odometry("cpu")
    _, _, gpu_ = _odometry("cuda")
    rng = np.random.default_rng(5)
    wild = np.column_stack([rng.uniform(-3, 3, 48) for _ in range(3)] + [rng.uniform(-1.5, 1.5, 48) for _ in range(4)])
    far = np.zeros((12, 7))
    far[:, 0] = 0.5
    far[np.arange(12), np.arange(12) % 7] = [1e9, 3e9, 1e20, -1e12, np.inf, np.nan, 3e38, 1e7, -1e9, np.inf, 1e12, 2e9]
    cands = np.vstack([wild, far]).astype(np.float32)
    for odo in (cpu, gpu_):
        odo.load_frame(ds[2].image, 0)
        odo.load_frame(ds[3].image, 1)
    c_cpu, n_cpu = cpu.evaluate(0, 1, cands)
    c_gpu, n_gpu = gpu_.evaluate(0, 1, cands)
    np.testing.assert_array_equal(n_cpu, n_gpu)
    np.testing.assert_array_equal(c_cpu, c_gpu)
    assert (n_cpu[48:] == 0).all()


@gpu
@pytest.mark.parametrize("ref", ["shared", "global"])
@pytest.mark.parametrize("population", [16, 64, 256])
def test_search_parity(population, ref, monkeypatch):
    """Same frames, seed and settings: the same motions, generations and costs (bit for bit: the shared
    host-device operators round alike and every reduction is an integer sum). With `ref` "global" the
    blocks keep their reference cells in global memory, as where shared memory cannot hold them
    (EGOGA_CUDA_REF_GLOBAL=1): the same sums in whatever memory their operands lie."""
    if ref == "global":
        monkeypatch.setenv("EGOGA_CUDA_REF_GLOBAL", "1")
    ds, _, cpu = _odometry("cpu", frames=12, population=population, prior_seeds=min(8, population))
    _, _, gpu_ = _odometry("cuda", frames=12, population=population, prior_seeds=min(8, population))
    for i in range(len(ds)):
        f = ds[i]
        a = cpu.register_frame(f.image, f.timestamp)
        b = gpu_.register_frame(f.image, f.timestamp)
        assert a.generations == b.generations
        assert a.evaluations == b.evaluations
        assert a.flags == b.flags
        np.testing.assert_allclose(a.motion[:2], b.motion[:2], atol=1e-4, rtol=0)
        np.testing.assert_allclose(a.motion[2], b.motion[2], atol=1e-5, rtol=0)
        assert a.motion == b.motion  # exact, by construction
        assert a.genes == b.genes and a.pitch == b.pitch and a.dpitch == b.dpitch
        assert a.cost == b.cost


@gpu
def test_cuda_pipeline_runs_end_to_end(tmp_path):
    ds = SyntheticDataset(frames=20, seed=1)
    # The rendered road is exactly planar under a fixed mounting: the paper's three genes (the default
    # attitude genes add ~2 cm of search noise there; tests/test_synthetic.py measures both).
    planar = {"plane_seed_sigma": [0.0] * 4, "plane_mutation_sigma": [0.0] * 4}
    cfg = config_mod.load_config(None, {"device": "cuda", "ga": planar})
    r = OdometryPipeline(ds, cfg, out_dir=tmp_path).run()
    assert r.device.startswith("cuda")
    assert r.summary["per_frame_error"]["dx_mean_abs_m"] < 0.01
    assert (tmp_path / "summary.json").is_file()


@gpu
def test_too_large_population_is_a_typed_error():
    cfg = config_mod.load_config(None, {"device": "cuda"})
    ds = SyntheticDataset(frames=3)
    oc = config_mod.core_config(cfg, ds.camera)
    oc.ga.population = 2048
    with pytest.raises(egoga.errors.ConfigError):
        _core.Odometry(oc, np.zeros((0, 3), np.float32))


def _frames(n=12, seed=3):
    ds = SyntheticDataset(frames=n, seed=seed)
    fr = [ds[i] for i in range(n)]
    return [f.image for f in fr], [f.timestamp for f in fr]


def test_batched_frames_match_single_frames_cpu():
    images, ts = _frames()
    _, _, a = _odometry("cpu")
    _, _, b = _odometry("cpu")
    single = [a.register_frame(i, t) for i, t in zip(images, ts)]
    batch = b.register_frames(images, ts)
    assert [r.motion for r in single] == [r.motion for r in batch]
    assert [r.pose for r in single] == [r.pose for r in batch]
    assert [r.texture_std for r in single] == [r.texture_std for r in batch]


def test_batched_frames_reject_a_wrong_sized_frame_before_any_work():
    images, ts = _frames(4)
    _, _, odo = _odometry("cpu")
    images[2] = np.zeros((10, 10), np.uint8)
    with pytest.raises(egoga.errors.FrameError, match="frame 2 of the batch"):
        odo.register_frames(images, ts)
    assert odo.frames == 0


@gpu
@pytest.mark.parametrize("black", [[7], [6, 7, 8]], ids=["one_black", "three_black"])
@pytest.mark.parametrize("normalize", [False, True], ids=["raw", "normalized"])
def test_batched_frames_parity_with_prefetch(normalize, black):
    """The CUDA batch path (next frame uploaded during the search) gives the CPU's results exactly,
    including one or three textureless frames in the middle of the batch; with normalize_intensity the
    uploads come from the core's normalised copies."""
    ds = SyntheticDataset(frames=14, seed=5, black_frames=black)
    images = [ds[i].image for i in range(14)]
    if normalize:  # per-frame gain and offset, which the normalisation takes out
        images = [np.clip(np.rint(im * (1.0 + 0.15 * (-1) ** i) + 5 * i), 0, 255).astype(np.uint8)
                  for i, im in enumerate(images)]
    ts = [ds[i].timestamp for i in range(14)]
    odo = {"normalize_intensity": normalize}
    _, _, cpu = _odometry("cpu", odometry=odo)
    _, _, gpu_ = _odometry("cuda", odometry=odo)
    a = [cpu.register_frame(i, t) for i, t in zip(images, ts)]
    b = gpu_.register_frames(images, ts)
    for x, y in zip(a, b):
        assert x.motion == y.motion and x.pose == y.pose and x.flags == y.flags and x.cost == y.cost
    assert all(b[k].flags & _core.FLAG_TEXTURELESS for k in black + [black[-1] + 1])


@gpu
def test_search_parity_on_kitti(kitti_root):
    """Real frames, where the attitude genes move: CPU and GPU searches agree bit for bit."""
    from egoga.datasets import open_dataset

    ds = open_dataset("kitti", root=kitti_root, sequence="07", max_frames=10)
    odos = [OdometryPipeline(ds, config_mod.load_config(None, {"device": d})).make_odometry() for d in ("cpu", "cuda")]
    moved = False
    for i in range(len(ds)):
        f = ds[i]
        a, b = (o.register_frame(f.image, f.timestamp) for o in odos)
        assert a.genes == b.genes and a.cost == b.cost and a.generations == b.generations and a.flags == b.flags
        moved = moved or a.dpitch != 0.0
    assert moved


@gpu
def test_corridor_costs_bit_identical():
    ds, _, cpu = _odometry("cpu")
    _, _, gpu_ = _odometry("cuda")
    cands = _candidates(1, 32)
    for odo in (cpu, gpu_):
        odo.load_frame(ds[2].image, 0)
        odo.load_frame(ds[3].image, 1)
    # the last two: an 11 m turn's sliver kept (Corridor.tight_kappa) and the same turn over the whole grid
    for corridor in ((0.0, 1.5), (0.04, 1.5), (-0.03, 1.0), (0.5, 0.3), (0.09, 1.5, 0.05), (0.09, 1.5),
                     (0.04, 1.5, 0.0, 0.85), (-0.09, 1.5, 0.05, 0.85)):
        c_cpu, n_cpu = cpu.evaluate(0, 1, cands, corridor=corridor)
        c_gpu, n_gpu = gpu_.evaluate(0, 1, cands, corridor=corridor)
        np.testing.assert_array_equal(n_cpu, n_gpu)
        np.testing.assert_array_equal(c_cpu, c_gpu)


@gpu
def test_search_parity_with_locked_rotation_and_corridor():
    """A measured rotation (locked genes) and a curved corridor: the GPU search is the CPU's."""
    ds, _, cpu = _odometry("cpu")
    _, _, gpu_ = _odometry("cuda")
    locks = _core.LOCK_DTHETA | _core.LOCK_DPITCH | _core.LOCK_DROLL
    for odo in (cpu, gpu_):
        odo.load_frame(ds[4].image, 0)
        odo.load_frame(ds[5].image, 1)
    prior = (1.0, 0.0, float(ds.motions[4][2]), 0.001, 0.0005, -0.001, 0.0002)
    for locked, corridor in ((locks, (0.02, 1.5)), (_core.LOCK_DTHETA, None), (0, (0.0, 1.5)),
                            (locks, (-0.09, 1.5, 0.05)), (locks, (-0.09, 1.5, 0.05, 0.85))):
        # the last two: an 11 m turn's sliver kept, on the arc through the origin and on the rear axle's
        a = cpu.search(0, 1, prior, 5, locked=locked, corridor=corridor)
        b = gpu_.search(0, 1, prior, 5, locked=locked, corridor=corridor)
        assert a == b
        if locked & _core.LOCK_DTHETA:
            assert a["genes"][2] == float(np.float32(prior[2]))


@gpu
def test_rotation_prior_parity_on_kitti(kitti_root):
    """The default pipeline on real frames (image rotation kept by the search, corridor on): the CUDA
    run's trajectory is the CPU run's, bit for bit."""
    from egoga.datasets import open_dataset

    ds = open_dataset("kitti", root=kitti_root, sequence="06", max_frames=12)
    runs = [OdometryPipeline(ds, config_mod.load_config(None, {"device": d})).run() for d in ("cpu", "cuda")]
    assert runs[0].summary["rotation_prior_pairs"] >= 10
    np.testing.assert_array_equal(runs[0].poses, runs[1].poses)
    keys = ("dx", "dy", "dtheta", "pitch", "roll", "dpitch", "droll", "cost", "generations", "flags", "rotation")
    assert [[f[k] for k in keys] for f in runs[0].per_frame] == [[f[k] for k in keys] for f in runs[1].per_frame]


@gpu
def test_lut_scale_parity():
    """LUT seeds scaled for a longer pair (a dropped frame): the GPU search and the batched GPU run are
    the CPU's, bit for bit."""
    ds, pipe, cpu = _odometry("cpu")
    _, _, gpu_ = _odometry("cuda")
    for odo in (cpu, gpu_):
        odo.load_frame(ds[4].image, 0)
        odo.load_frame(ds[6].image, 1)
    prior = (2.0 * float(ds.motions[4][0]), 0.0, 0.0)
    for scale in (0.5, 2.0):
        assert cpu.search(0, 1, prior, 5, lut_scale=scale) == gpu_.search(0, 1, prior, 5, lut_scale=scale)
    # frame 3 dropped: pair 2 -> 4 spans two intervals, and the pipeline's lut_dt scales its seeds
    keep = [0, 1, 2, 4, 5, 6]
    images, ts = [ds[i].image for i in keep], [ds[i].timestamp for i in keep]
    _, _, cpu = _odometry("cpu")
    _, _, gpu_ = _odometry("cuda")
    a = [cpu.register_frame(i, t) for i, t in zip(images, ts)]
    b = gpu_.register_frames(images, ts)
    for x, y in zip(a, b):
        assert x.motion == y.motion and x.pose == y.pose and x.flags == y.flags and x.cost == y.cost


def _single_and_batched_runs(camera, lut, images, ts, rotations):
    """[(single-frame results, batched results)] of the default on the CPU, then on CUDA."""
    runs = []
    for device in ("cpu", "cuda"):
        oc = config_mod.core_config(config_mod.load_config(None, {"device": device}), camera)
        odo = _core.Odometry(oc, lut)
        single = [odo.register_frame(im, t, r) for im, t, r in zip(images, ts, rotations)]
        batched = _core.Odometry(oc, lut).register_frames(images, ts, rotations)
        runs.append((single, batched))
    return runs


@gpu
def test_speed_scan_parity():
    """A first pair out of the LUT's reach (a LUT of slow motions only): the scan along dx and the second
    search run on the CUDA backend as on the CPU, single frames and batched, bit for bit."""
    ds = SyntheticDataset(frames=5)  # ~1.07 m pairs, against the LUT's 0.3 m
    images = [ds[i].image for i in range(len(ds))]
    ts = [0.1 * i for i in range(len(ds))]
    rot = [None] + [(float(ds.motions[i - 1, 2]), 0.0, 0.0) for i in range(1, len(ds))]
    lut = np.array([(dx, 0.0, 0.0) for dx in np.linspace(0.0, 0.3, 7)], np.float32)
    for rotations in (rot, [None] * len(ds)):  # the measured yaw (a scan along dx), none (dx and yaw)
        (cs, cb), (gs, gb) = _single_and_batched_runs(ds.camera, lut, images, ts, rotations)
        assert cs[1].flags & _core.FLAG_SPEED_SCAN
        for x, y in zip(cs, gs):
            assert x.motion == y.motion and x.pose == y.pose and x.flags == y.flags and x.cost == y.cost
        for x, y in zip(cb, gb):
            assert x.motion == y.motion and x.pose == y.pose and x.flags == y.flags and x.cost == y.cost
        for x, y in zip(cs, cb):
            assert x.motion == y.motion and x.flags == y.flags


@gpu
def test_attitude_recheck_parity():
    """A car pulling away under a wrongly measured pitch and roll change: the second search with them
    free runs on the CUDA backend as on the CPU, single frames and batched, bit for bit."""
    pull = np.array([[0.015, 0.0, 0.0], [0.02, 0.0, 0.0], [0.03, 0.0, 0.0], [0.04, 0.0, 0.0]])
    ds = SyntheticDataset(frames=5, motions=pull, timestamps=0.1 * np.arange(5))
    images = [ds[i].image for i in range(len(ds))]
    ts = [0.1 * i for i in range(len(ds))]
    rot = [None] + [(0.0, -0.010, -0.020)] * (len(ds) - 1)
    lut = np.array([(dx, 0.0, 0.0) for dx in np.linspace(0.0, 1.5, 16)], np.float32)
    (cs, cb), (gs, gb) = _single_and_batched_runs(ds.camera, lut, images, ts, rot)
    assert all(x.flags & _core.FLAG_ATTITUDE_FREE for x in cs[1:])
    for x, y in zip(cs + cb, gs + gb):
        assert x.motion == y.motion and x.pose == y.pose and x.flags == y.flags and x.cost == y.cost


def _same(a, b):
    return (a.motion == b.motion and a.pose == b.pose and a.flags == b.flags and a.cost == b.cost
            and a.generations == b.generations)


@gpu
def test_a_small_population_configured_after_a_large_one_leaves_it_searching():
    """The GA kernel's shared-memory limit holds for the whole process, not per estimator: one of 64
    candidates configured after one of 1024 lowered it under it, and every later search of the larger
    failed (cudaErrorCooperativeLaunchTooLarge). Built in that order, both search, as on the CPU."""
    ds, _, big = _odometry("cuda", frames=3, population=1024)
    _, _, small = _odometry("cuda", frames=3, population=64)
    _, _, cpu_big = _odometry("cpu", frames=3, population=1024)
    _, _, cpu_small = _odometry("cpu", frames=3, population=64)
    for i in range(len(ds)):
        f = ds[i]
        for gpu_odo, cpu_odo in ((big, cpu_big), (small, cpu_small)):
            assert _same(gpu_odo.register_frame(f.image, f.timestamp), cpu_odo.register_frame(f.image, f.timestamp))


def _floor_config(device, width: int, height: int, population: int):
    """A bare core config of a floor camera in image mode: one BEV cell a pixel, width x height cells."""
    cfg = _core.OdometryConfig()
    cam = cfg.camera
    cam.width, cam.height_px, cam.cx, cam.cy, cam.height = width, height, width / 2.0, height / 2.0, 2.0
    cam.fx = cam.fy = 1000.0
    cfg.camera = cam
    bev = cfg.bev
    bev.mode = _core.BevMode.image
    cfg.bev = bev
    ga = cfg.ga
    ga.population = population
    cfg.ga = ga
    cfg.device = device
    return cfg


def _floor_frames(width: int, height: int, n: int = 3):
    """Smooth random texture, each frame shifted 3 px right and 2 px down of the last (seeded)."""
    rng = np.random.default_rng(5)
    big = rng.normal(size=(height // 4 + 20, width // 4 + 20))
    big = np.kron(big, np.ones((4, 4)))
    frames = []
    for i in range(n):
        f = big[2 * i: 2 * i + height, 3 * i: 3 * i + width]
        frames.append(np.ascontiguousarray(np.clip(128 + 40 * f, 0, 255).astype(np.uint8)))
    return frames


@gpu
def test_a_grid_past_the_cards_shared_memory_searches_from_global_memory(monkeypatch):
    """A block's share of the reference cells past the card's opt-in shared memory (600 x 400 floor cells over
    4 blocks: 60 000 cells, 720 kB a block) was refused; it is kept in global memory, and the search gives
    the CPU's results. 2000 x 1500 cells (the earlier refusal) now configure on CUDA and on device=auto."""
    monkeypatch.setenv("EGOGA_CUDA_BLOCKS", "4")
    lut = np.zeros((0, 3), np.float32)
    gpu_ = _core.Odometry(_floor_config(_core.Device.cuda, 600, 400, 64), lut)
    cpu = _core.Odometry(_floor_config(_core.Device.cpu, 600, 400, 64), lut)
    assert gpu_.device.startswith("cuda")
    for i, frame in enumerate(_floor_frames(600, 400)):
        a = cpu.register_frame(frame, 0.1 * i)
        b = gpu_.register_frame(frame, 0.1 * i)
        assert _same(a, b) and a.evaluations == b.evaluations
        if i:  # the floor moved 3 px right and 2 px down a frame (2 mm cells): the search finds it
            assert a.generations > 0 and a.flags == 0
            np.testing.assert_allclose(a.motion[:2], (-0.004, -0.006), atol=0.0015)
    monkeypatch.delenv("EGOGA_CUDA_BLOCKS")
    big = _core.Odometry(_floor_config(_core.Device.cuda, 2000, 1500, 1024), lut)
    assert big.device.startswith("cuda")
    auto = _core.Odometry(_floor_config(_core.Device.auto, 2000, 1500, 1024), lut)
    assert auto.device.startswith("cuda") and auto.device_note == ""


@gpu
def test_bev_bit_identical_on_kitti(kitti_root):
    """The CUDA backend uploads only the image rows the valid cells sample (KITTI: the road below the
    horizon), the map's v shifted by the band's first row: the BEV is the CPU's bit for bit."""
    from egoga.datasets import open_dataset

    ds = open_dataset("kitti", root=kitti_root, sequence="07", max_frames=3)
    odos = [OdometryPipeline(ds, config_mod.load_config(None, {"device": d})).make_odometry() for d in ("cpu", "cuda")]
    for slot in range(3):
        stats = [o.load_frame(ds[slot].image, slot) for o in odos]
        assert stats[0] == stats[1]
        np.testing.assert_array_equal(odos[0].bev(slot), odos[1].bev(slot))


@gpu
def test_reset_after_a_batch_and_the_slots_it_leaves():
    """A batch leaves the same BEV slots on both backends (bev() reads them on the search stream, after the
    prefetch), and reset() waits for the backend before a new stream: the next batch is the CPU's again."""
    images, ts = _frames(8)
    _, _, cpu = _odometry("cpu")
    _, _, gpu_ = _odometry("cuda")
    for _ in range(2):
        a, b = cpu.register_frames(images, ts), gpu_.register_frames(images, ts)
        assert all(_same(x, y) for x, y in zip(a, b))
        for slot in range(3):
            np.testing.assert_array_equal(cpu.bev(slot), gpu_.bev(slot))
        cpu.reset()
        gpu_.reset()


@gpu
def test_evaluate_alike_as_its_buffers_grow_and_shrink():
    """evaluate() keeps its device buffers from call to call, grown on demand: a small call after a large
    one (a larger buffer than it needs) and a larger one after it cost alike on both backends."""
    ds, _, cpu = _odometry("cpu")
    _, _, gpu_ = _odometry("cuda")
    for odo in (cpu, gpu_):
        odo.load_frame(ds[2].image, 0)
        odo.load_frame(ds[3].image, 1)
    for seed, n in enumerate((5, 300, 7, 1, 301)):
        cands = _candidates(seed, n)
        c_cpu, n_cpu = cpu.evaluate(0, 1, cands)
        c_gpu, n_gpu = gpu_.evaluate(0, 1, cands)
        np.testing.assert_array_equal(n_cpu, n_gpu)
        np.testing.assert_array_equal(c_cpu, c_gpu)


@gpu
@pytest.mark.parametrize("batched", [False, True], ids=["one_call_a_frame", "batched"])
def test_a_scene_masks_run_is_the_cpus(tmp_path, batched):
    """camera.scene_mask (a curved bonnet and a box, 0 on them): the map and the moments are the host's, so the
    card's BEV and search give the CPU's results to the bit, frame by frame and batched, normalised."""
    import cv2

    ds = SyntheticDataset(frames=12, seed=5)
    h, w = ds.camera.height_px, ds.camera.width
    rr, cc = np.mgrid[0:h, 0:w]
    scene = np.full((h, w), 255, np.uint8)
    scene[rr >= h - 30 + np.rint(18 * ((cc - w / 2) / (w / 2)) ** 2)] = 0
    scene[120:140, 380:460] = 0
    cv2.imwrite(str(tmp_path / "mask.png"), scene)
    images = [np.clip(np.rint(ds[i].image * (1.0 + 0.1 * (-1) ** i)), 0, 255).astype(np.uint8) for i in range(12)]
    ts = [ds[i].timestamp for i in range(12)]
    runs = []
    for device in ("cpu", "cuda"):
        cfg = config_mod.load_config(None, {"device": device, "camera": {"scene_mask": str(tmp_path / "mask.png")},
                                            "odometry": {"normalize_intensity": True}})
        odo = OdometryPipeline(ds, cfg).make_odometry()
        runs.append(odo.register_frames(images, ts) if batched and device == "cuda"
                    else [odo.register_frame(i, t) for i, t in zip(images, ts)])
    for x, y in zip(*runs):
        assert x.motion == y.motion and x.pose == y.pose and x.flags == y.flags and x.cost == y.cost
