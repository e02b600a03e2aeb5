"""Tests of egoga.lut: the motion lookup table (paper section 3.3, Algorithm 1)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from egoga import lut as lm
from egoga import trajectory as tr
from egoga.errors import ConfigError, DataError, PosesError
from egoga.formats import write_kitti_poses

T_VC = tr.T_vehicle_camera(tr.level_mounting_rotation(0.02), 1.65)


def _driving_motions(rng: np.random.Generator, n: int = 900, n_stationary: int = 60):
    """Forward driving at three speeds with small turns, plus near-stationary jitter in any direction."""
    speed = rng.choice([3.0, 8.0, 14.0], n) + rng.normal(0, 0.5, n)  # m/s
    heading = rng.normal(0.0, 0.04, n)
    dt = rng.uniform(0.098, 0.104, n)
    moving = np.stack([speed * dt * np.cos(heading), speed * dt * np.sin(heading), rng.normal(0, 0.01, n)], 1)
    ang = rng.uniform(-np.pi, np.pi, n_stationary)
    r = rng.uniform(0.0, 0.003, n_stationary)
    still = np.stack([r * np.cos(ang), r * np.sin(ang), rng.normal(0, 1e-4, n_stationary)], 1)
    return np.concatenate([moving, still]), np.concatenate([dt, np.full(n_stationary, 0.1)])


def test_motion_features_are_eq_3_to_5():
    m = np.array([[1.0, 0.0, 0.3], [0.0, 2.0, 0.0], [-1.0, -1.0, 0.0]])
    direction, speed = lm.motion_features(m, [0.1, 0.2, 0.5])
    np.testing.assert_allclose(direction, [0.0, np.pi / 2, -3 * np.pi / 4])
    np.testing.assert_allclose(speed, [10.0, 10.0, np.sqrt(2) / 0.5])


def test_representatives_are_members_and_lie_in_their_own_clusters():
    rng = np.random.default_rng(30)
    motions, dt = _driving_motions(rng)
    cl = lm.cluster_motions(motions, dt, k=16, seed=3)
    # each representative's nearest centre is its own cluster ...
    d2 = np.sum((cl.features[cl.representatives, None, :] - cl.centres[None]) ** 2, axis=2)
    np.testing.assert_array_equal(np.argmin(d2, axis=1), np.arange(16))
    np.testing.assert_array_equal(cl.labels[cl.representatives], np.arange(16))
    # ... and is the member closest to that centre
    for c in range(16):
        members = np.flatnonzero(cl.labels == c)
        dist = np.sum((cl.features[members] - cl.centres[c]) ** 2, axis=1)
        assert cl.representatives[c] == members[np.argmin(dist)]
    lut = lm.build_lut(motions, dt, k=16, seed=3, sources=["synthetic"])
    np.testing.assert_array_equal(lut.motions, motions[cl.representatives].astype(np.float32))
    np.testing.assert_array_equal(lut.dt, dt[cl.representatives])
    assert lut.motions.dtype == np.float32 and lut.motions.shape == (16, 3)
    assert lut.count.sum() == len(motions)
    assert np.all(np.diff(lut.count) <= 0)  # largest cluster first
    direction, speed = lm.motion_features(motions, dt)
    np.testing.assert_allclose(lut.speed, speed[cl.representatives])
    np.testing.assert_allclose(lut.direction, direction[cl.representatives])
    assert lut.k == 16 and lut.alpha == 4 and lut.source == lut.sources == ["synthetic"]


def test_lut_spans_the_speeds_and_is_deterministic():
    rng = np.random.default_rng(31)
    motions, dt = _driving_motions(rng)
    a = lm.build_lut(motions, dt, k=8, seed=5)
    b = lm.build_lut(motions, dt, k=8, seed=5)
    np.testing.assert_array_equal(a.motions, b.motions)
    np.testing.assert_array_equal(a.count, b.count)
    # every speed group (3, 8, 14 m/s) has a representative near it
    for v in (3.0, 8.0, 14.0):
        assert np.min(np.abs(a.speed - v)) < 1.5
    assert lm.build_lut(motions, dt, k=6).alpha is None


def test_stationary_motions_share_one_cluster():
    rng = np.random.default_rng(32)
    motions, dt = _driving_motions(rng, n=900, n_stationary=60)
    lut = lm.build_lut(motions, dt, k=16, seed=0)
    assert np.sum(lut.speed < 0.5) == 1
    assert lut.count[lut.speed < 0.5][0] == 60
    # with the raw direction the random directions of stationary jitter take several clusters
    raw = lm.build_lut(motions, dt, k=16, seed=0, stationary_speed=0.0)
    assert np.sum(raw.speed < 0.5) > 1


def test_k_is_validated():
    motions = np.array([[1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.1, 0.0]])
    assert lm.build_lut(motions, 0.1, k=3).k == 3  # 3 distinct motions
    np.testing.assert_array_equal(np.sort(lm.build_lut(motions, 0.1, k=3).count), [1, 1, 2])
    with pytest.raises(ConfigError, match="exceeds the 3 distinct"):
        lm.build_lut(motions, 0.1, k=4)
    with pytest.raises(ConfigError):
        lm.build_lut(motions, 0.1, k=0)
    with pytest.raises(ConfigError):
        lm.build_lut(motions, [0.1, 0.1, 0.0, 0.1], k=1)  # dt must be positive


def test_save_load_round_trip(tmp_path):
    rng = np.random.default_rng(33)
    motions, dt = _driving_motions(rng, n=300, n_stationary=10)
    lut = lm.build_lut(motions, dt, k=8, seed=1, sources=["/data/poses/00.txt", 'odd, "name".txt'])
    # an entry exactly at rest (a LUT built on poses with a stop: KITTI's leave-one-out LUT holds one)
    # is read back like any other
    lut = dataclasses.replace(lut, motions=np.vstack([np.zeros((1, 3), np.float32), lut.motions[1:]]))
    assert np.all(lut.motions[0] == 0)
    path = tmp_path / "lut.csv"
    lut.save(path)
    text = path.read_text().splitlines()
    assert text[0] == "# egoga lut v1"
    assert "dx,dy,dtheta,direction,speed,dt,count" in text
    back = lm.load_lut(path)
    for name in ("motions", "direction", "speed", "dt", "count"):
        np.testing.assert_array_equal(getattr(back, name), getattr(lut, name), err_msg=name)
    assert back.motions.dtype == np.float32
    assert back.source == lut.source
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lut.csv"]


def test_fractional_weights_give_a_lut_that_saves_and_loads(tmp_path):
    """weights=np.full(200, 0.01) gave counts [0 0 0 ...] (each cluster's summed weight rounded): save wrote
    them and load_lut refused the file (count a positive integer). A count is the motions the cluster stands
    for, at least its representative's 1: file metadata, which neither the search nor the LUT's order reads."""
    rng = np.random.default_rng(35)
    motions, dt = _driving_motions(rng, n=190, n_stationary=10)
    lut = lm.build_lut(motions, dt, 16, weights=np.full(200, 0.01))
    assert lut.count.dtype == np.int64 and np.all(lut.count >= 1) and np.all(np.diff(lut.count) <= 0)
    np.testing.assert_array_equal(lut.motions, lm.build_lut(motions, dt, 16).motions)  # a uniform weight
    lut.save(tmp_path / "lut.csv")
    back = lm.load_lut(tmp_path / "lut.csv")
    for name in ("motions", "direction", "speed", "dt", "count"):
        np.testing.assert_array_equal(getattr(back, name), getattr(lut, name), err_msg=name)
    heavy = lm.build_lut(motions, dt, 16, weights=np.full(200, 2.6))  # 2.6 per motion: rounded over the cluster
    np.testing.assert_array_equal(heavy.count, np.rint(2.6 * lm.build_lut(motions, dt, 16).count))
    w = np.ones(200)
    w[7] = -1.0
    with pytest.raises(ConfigError, match=r"weights\[7\] is -1\.0: each weight must be positive and finite"):
        lm.build_lut(motions, dt, 16, weights=w)
    w[7] = np.nan
    with pytest.raises(ConfigError, match=r"weights\[7\] is nan: each weight must be positive and finite"):
        lm.build_lut(motions, dt, 16, weights=w)
    with pytest.raises(ConfigError, match=r"weights: expected 200 numbers \(one per motion\), got shape \(3,\)"):
        lm.build_lut(motions, dt, 16, weights=[1, 2, 3])


@pytest.mark.parametrize(
    "content,message",
    [
        ("dx,dy,dtheta,direction,speed,dt,count\n1,0,0,0,10,0.1,5\n", "not an egoga LUT"),
        ("# egoga lut v1\ndx,dy,dtheta\n1,0,0\n", "column header"),
        ("# egoga lut v1\ndx,dy,dtheta,direction,speed,dt,count\n1,0,0,0,10,0.1\n", "line 3: expected 7"),
        ("# egoga lut v1\ndx,dy,dtheta,direction,speed,dt,count\n1,0,a,0,10,0.1,5\n", "line 3: not a number"),
        ("# egoga lut v1\ndx,dy,dtheta,direction,speed,dt,count\n1,0,0,0,10,0.1,0\n", "count a positive"),
        ("# egoga lut v1\ndx,dy,dtheta,direction,speed,dt,count\n1,0,nan,0,10,0.1,2\n", "non-finite"),
        ("# egoga lut v1\ndx,dy,dtheta,direction,speed,dt,count\n", "no entries"),
        (
            "# egoga lut v1\n# source: [1]\ndx,dy,dtheta,direction,speed,dt,count\n1,0,0,0,10,0.1,2\n",
            "source",
        ),
    ],
)
def test_load_lut_rejects_malformed_files(tmp_path, content, message):
    path = tmp_path / "bad.csv"
    path.write_text(content)
    with pytest.raises(DataError, match=message) as info:
        lm.load_lut(path)
    assert info.value.path == str(path)


def test_load_lut_missing_file(tmp_path):
    with pytest.raises(DataError, match="not found"):
        lm.load_lut(tmp_path / "none.csv")


def _fake_kitti(root, sequences=("00", "01", "02", "03"), n=60, times_in="times"):
    """A KITTI-like folder with planar synthetic drives; returns {seq: (motions, dt)}."""
    rng = np.random.default_rng(34)
    (root / "poses").mkdir(parents=True)
    truth = {}
    for i, s in enumerate(sequences):
        m = np.stack(
            [rng.uniform(0.5 + i, 1.0 + i, n - 1), rng.normal(0, 0.02, n - 1), rng.normal(0, 0.01, n - 1)], 1
        )
        t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.09, 0.11, n - 1))])
        write_kitti_poses(root / "poses" / f"{s}.txt", tr.vehicle_to_kitti(tr.compose_motions(m), T_VC))
        tdir = root / "times" if times_in == "times" else root / "sequences" / s
        tdir.mkdir(parents=True, exist_ok=True)
        name = f"{s}.txt" if times_in == "times" else "times.txt"
        (tdir / name).write_text("".join(f"{float(v)!r}\n" for v in t))
        truth[s] = (m, np.diff(t))
    (root / "poses" / "README.md").write_text("not a pose file")
    return truth


def test_motions_from_kitti(tmp_path):
    truth = _fake_kitti(tmp_path)
    m, dt = lm.motions_from_kitti(tmp_path / "poses" / "01.txt", tmp_path / "times" / "01.txt", T_VC)
    np.testing.assert_allclose(m, truth["01"][0], atol=1e-9)
    np.testing.assert_allclose(dt, truth["01"][1], atol=1e-12)
    m0, dt0 = lm.motions_from_kitti(tmp_path / "poses" / "01.txt", None, T_VC)
    np.testing.assert_allclose(m0, m)
    np.testing.assert_array_equal(dt0, np.full(len(m), 0.1))
    short = tmp_path / "short_times.txt"
    short.write_text("0\n0.1\n0.2\n")
    with pytest.raises(PosesError, match="3 timestamps"):
        lm.motions_from_kitti(tmp_path / "poses" / "01.txt", short, T_VC)


def test_leave_one_out_sources(tmp_path):
    _fake_kitti(tmp_path)
    poses = tmp_path / "poses"
    names = [p.name for p in lm.leave_one_out_sources(poses, "02")]
    assert names == ["00.txt", "01.txt", "03.txt"]
    assert [p.name for p in lm.leave_one_out_sources(poses, 2)] == names
    assert len(lm.leave_one_out_sources(poses, None)) == 4
    assert len(lm.leave_one_out_sources(poses, "11")) == 4  # a sequence without ground truth
    only = tmp_path / "only"
    only.mkdir()
    (only / "05.txt").write_text("")
    with pytest.raises(PosesError, match="no pose files"):
        lm.leave_one_out_sources(only, "05")
    with pytest.raises(PosesError, match="not found"):
        lm.leave_one_out_sources(tmp_path / "missing", "00")


@pytest.mark.parametrize("times_in", ["times", "sequences"])
def test_build_lut_from_kitti_excludes_the_sequence(tmp_path, times_in):
    truth = _fake_kitti(tmp_path, times_in=times_in)
    lut = lm.build_lut_from_kitti(tmp_path, "03", k=8, T_vehicle_camera=T_VC, seed=2)
    assert [p.split("/")[-1] for p in lut.source] == ["00.txt", "01.txt", "02.txt"]
    assert lut.count.sum() == 3 * 59
    pool = np.concatenate([truth[s][0] for s in ("00", "01", "02")])
    dts = np.concatenate([truth[s][1] for s in ("00", "01", "02")])
    # every entry is one of the training motions (not of sequence 03, which drives faster)
    dist = np.min(np.abs(lut.motions[:, None, :] - pool[None].astype(np.float32)).max(axis=2), axis=1)
    assert np.all(dist < 1e-6)
    assert np.max(lut.speed) < np.max(np.hypot(pool[:, 0], pool[:, 1]) / dts) + 1e-6
    assert np.all(np.isin(lut.dt.round(12), dts.round(12)))


@pytest.mark.kitti
def test_kitti_lut_leaving_out_06(kitti_root):
    T_vc = tr.T_vehicle_camera(tr.level_mounting_rotation(), 1.65)
    lut = lm.build_lut_from_kitti(kitti_root, "06", k=64, T_vehicle_camera=T_vc, seed=0)
    assert lut.k == 64 and lut.alpha == 6
    assert not any(s.endswith("06.txt") for s in lut.source) and len(lut.source) == 10
    assert lut.count.sum() == sum(n - 1 for n in (4541, 1101, 4661, 801, 271, 2761, 1101, 4071, 1591, 1201))
    assert np.all(lut.speed < 30.0) and np.max(lut.speed) > 20.0  # KITTI tops out near 27 m/s
    assert np.sum(lut.speed < 0.5) <= 2  # stopped frames take about one entry
    assert np.all(np.abs(lut.motions[:, 2]) < np.radians(10.0))  # per-frame yaw of a car at 10 Hz


def test_built_in_road_motions():
    """The package's road motions: per KITTI sequence 00-10, 64 cluster means of its ground truth with
    their sizes (a model, not the poses); a sequence's own left out on request, and clustered again by
    weighted k-means like any source."""
    r = lm.road_motions()
    m, dt, w = r.motions, r.dt, r.weight
    assert m.shape == (11 * 64, 3) and dt.shape == w.shape == (len(m),) and np.all(np.isfinite(m))
    assert np.all(w >= 1) and 20000 < w.sum() < 25000  # KITTI 00-10: 23 190 motions
    assert np.allclose(np.median(dt), 0.1, atol=0.005)  # KITTI's 10 Hz
    assert "KITTI 00 01 02 03 04 05 06 07 08 09 10" in r.sources[0]
    assert np.max(np.hypot(m[:, 0], m[:, 1]) / dt) > 20  # motorway speeds are in (sequence 01)
    r6 = lm.road_motions(exclude="06")
    assert len(r6.motions) == 10 * 64 and "06" not in r6.sources[0].split(": ")[1].split()
    np.testing.assert_array_equal(lm.road_motions(exclude=6).motions, r6.motions)  # 6 and "06" alike
    lut = lm.build_lut(r6.motions, r6.dt, 64, sources=r6.sources, weights=r6.weight)
    assert lut.k == 64 and lut.count.sum() == int(r6.weight.sum())  # every motion of the 10 sequences counted
    # weighted k-means: its clusters hold the weighted motions closer than the unweighted clustering's do
    # (the weighted sum of squares k-means minimises, both partitions in the weighted run's features, each
    # cluster about its weighted mean: measured 0.70x)
    weighted = lm.cluster_motions(r6.motions, r6.dt, 64, weights=r6.weight)
    unweighted = lm.cluster_motions(r6.motions, r6.dt, 64)

    def weighted_ss(labels):
        f, w = weighted.features, r6.weight
        return float(sum(np.sum(w[labels == c] * np.sum(
            (f[labels == c] - np.average(f[labels == c], axis=0, weights=w[labels == c])) ** 2, axis=1))
            for c in np.unique(labels)))

    ss_w, ss_u = weighted_ss(weighted.labels), weighted_ss(unweighted.labels)
    assert ss_w < 0.9 * ss_u, (ss_w, ss_u)
    assert np.max(lut.speed) > 20
    with pytest.raises(ConfigError, match="weights"):
        lm.build_lut(r6.motions, r6.dt, 8, weights=-r6.weight)


def _centres(c: lm.MotionClusters) -> np.ndarray:
    """The cluster means in (direction [rad], speed [m/s]), slowest first."""
    raw = c.centres * c.feature_scale + c.feature_mean
    return raw[np.argsort(raw[:, 1])]


def test_weighted_clusters_count_their_weights():
    """k-means sample weights: a motion of weight 3 pulls like three copies of it, in features standardised
    as the copies' are. Straight-ahead motions in three speed groups 10 sigma apart, so that k = 3 has one
    optimum whatever k-means' start: the weighted clusters are the copies' to rounding."""
    rng = np.random.default_rng(4)
    n = 300
    speed = rng.choice([3.0, 8.0, 14.0], n) + rng.normal(0, 0.5, n)
    dt = np.full(n, 0.1)
    motions = np.column_stack([speed * dt, np.zeros(n), rng.normal(0, 0.01, n)])
    w = np.ones(n)
    w[:50] = 3
    many, many_dt = np.concatenate([motions, motions[:50], motions[:50]]), np.concatenate([dt, dt[:50], dt[:50]])
    copies = _centres(lm.cluster_motions(many, many_dt, 3, seed=1))
    # the features a weight standardises are the copies' (a weighted mean and std): measured to 1e-15
    np.testing.assert_allclose(lm.cluster_motions(motions, dt, 3, seed=1, weights=w).features,
                               lm.cluster_motions(many, many_dt, 3, seed=1).features[:n], rtol=0, atol=1e-12)
    weighted = _centres(lm.cluster_motions(motions, dt, 3, seed=1, weights=w))
    unweighted = _centres(lm.cluster_motions(motions, dt, 3, seed=1))
    # measured: the weighted means within 1.8e-15 m/s of the copies' (rounding), the unweighted 6-14 mm/s off
    np.testing.assert_allclose(weighted, copies, rtol=0, atol=1e-9)
    assert np.abs(unweighted - copies)[:, 1].min() > 1e-3, unweighted - copies
    # the LUT: the copies' entries and counts, not the unweighted run's entries
    lut_copies = lm.build_lut(many, many_dt, k=3, seed=1)
    lut = lm.build_lut(motions, dt, k=3, seed=1, weights=w)
    np.testing.assert_array_equal(lut.motions, lut_copies.motions)
    np.testing.assert_array_equal(lut.count, lut_copies.count)
    assert lut.count.sum() == 400
    assert not np.array_equal(lm.build_lut(motions, dt, k=3, seed=1).motions, lut.motions)


def test_write_road_motions_round_trip(tmp_path, monkeypatch):
    """write_road_motions over a pose folder, read back by road_motions (the package's file swapped)."""
    from egoga import config as config_mod
    from egoga.datasets.base import CameraSpec

    poses = tmp_path / "poses"
    poses.mkdir()
    for name, steps in (("00", [1.0, 1.0, 1.0, 2.0, 2.0, 2.0]), ("03", [0.5, 0.5, 0.5, 1.5, 1.5, 1.5])):
        z = np.concatenate([[0.0], np.cumsum(steps)])
        lines = [" ".join(f"{v:.6f}" for v in np.hstack([np.eye(3), [[0.0], [0.0], [zk]]]).ravel()) for zk in z]
        (poses / f"{name}.txt").write_text("\n".join(lines) + "\n")
    out = tmp_path / "bank.npz"
    T_vc = config_mod.T_vehicle_camera(CameraSpec(2, 2, 1, 1, 0, 0, height=1.65, pitch=0.0))
    assert lm.write_road_motions(tmp_path, T_vc, out, clusters=2) == 4  # two clusters per file
    monkeypatch.setattr(lm, "ROAD_MOTIONS", out)
    r = lm.road_motions()
    assert np.allclose(r.dt, 0.1) and "00 03" in r.sources[0] and r.weight.sum() == 12
    order = np.argsort(r.motions[:, 0])  # the clusters' means: 0.5, 1.0, 1.5, 2.0 m forward
    np.testing.assert_allclose(r.motions[order], [[0.5, 0, 0], [1.0, 0, 0], [1.5, 0, 0], [2.0, 0, 0]], atol=1e-6)
    assert len(lm.road_motions(exclude="03").motions) == 2
    (tmp_path / "bad.npz").write_bytes(b"not an npz")
    monkeypatch.setattr(lm, "ROAD_MOTIONS", tmp_path / "bad.npz")
    with pytest.raises(DataError, match="built-in road motions"):
        lm.road_motions()
