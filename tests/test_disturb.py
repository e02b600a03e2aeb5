"""Disturbances (egoga.disturb): each does to the frames what it claims, deterministically from the seed and
the frame index; the pipeline applies them through the config's ``disturb`` section and records them in
the resolved config; the robustness experiment writes its table whole.

Frames come from the synthetic sequence at a quarter of its resolution (155 x 47) without sensor noise,
so that every change is the disturbance's own.
"""

from __future__ import annotations

import json
from dataclasses import replace

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from egoga import config as config_mod
from egoga import disturb
from egoga.cli import app
from egoga.datasets import SyntheticDataset
from egoga.datasets.base import Dataset, Frame
from egoga.datasets.synthetic import DEFAULT_CAMERA
from egoga.disturb import DisturbedDataset
from egoga.errors import ConfigError
from egoga.pipeline import OdometryPipeline

D = DEFAULT_CAMERA
SMALL = replace(D, width=155, height_px=47, fx=D.fx / 4, fy=D.fy / 4, cx=D.cx / 4, cy=D.cy / 4)
FRAMES = 12
#: A lighter search for the runs that check plumbing, not accuracy (one core: ~4x faster than the defaults).
LIGHT = {"device": "cpu", "bev": {"res": 0.2}, "ga": {"population": 16, "max_iter": 10}}


@pytest.fixture(scope="module")
def clean():
    return SyntheticDataset(frames=FRAMES, camera=SMALL, noise=0.0, supersample=1)


@pytest.fixture(scope="module")
def lut_file(tmp_path_factory, clean):
    """The synthetic sequence's own default LUT, built once (k-means) and passed to every run as a file."""
    path = tmp_path_factory.mktemp("lut") / "lut.csv"
    OdometryPipeline(clean, config_mod.load_config(None, {"device": "cpu"})).build_lut().save(path)
    return str(path)


def _grad_energy(img: np.ndarray) -> float:
    a = img.astype(np.float32)
    gx, gy = cv2.Sobel(a, cv2.CV_32F, 1, 0), cv2.Sobel(a, cv2.CV_32F, 0, 1)
    return float(np.mean(gx * gx + gy * gy))


# -- the config switch ----------------------------------------------------------------------------

def test_defaults_are_off_and_the_pipeline_leaves_the_dataset_alone(clean):
    cfg = config_mod.load_config(None, {"device": "cpu"})
    assert cfg["disturb"] == disturb.DEFAULTS and not disturb.is_active(cfg["disturb"])
    assert not disturb.is_active(dict(disturb.DEFAULTS, seed=5))  # a seed alone switches nothing on
    assert OdometryPipeline(clean, cfg).dataset is clean


@pytest.mark.parametrize("section, message", [
    ({"noise_sigma": -1.0}, r"disturb\.noise_sigma must be a number in \[0, 255\]"),
    ({"noise_sigma": "loud"}, r"disturb\.noise_sigma must be a number"),
    ({"blur_px": float("inf")}, r"disturb\.blur_px must be a number"),
    ({"occluder_fraction": 0.6}, r"disturb\.occluder_fraction must be a number in \[0, 0\.5\]"),
    ({"gain_jitter": 1.0}, r"disturb\.gain_jitter must be a number in \[0, 0\.9\]"),
    ({"offset_jitter": True}, r"disturb\.offset_jitter must be a number"),
    ({"drop_every": 1}, r"disturb\.drop_every must be 0 \(off\) or >= 2"),
    ({"drop_every": 2.5}, r"disturb\.drop_every must be an integer"),
    ({"speedup": 1}, r"disturb\.speedup must be 0 \(off\) or >= 2"),
    ({"speedup": -2}, r"disturb\.speedup must be 0 \(off\) or >= 2"),
    ({"speedup": True}, r"disturb\.speedup must be an integer"),
    ({"washout_every": 1}, r"disturb\.washout_every must be 0 \(off\) or >= 2"),
    ({"washout_every": 3.0}, r"disturb\.washout_every must be an integer"),
    ({"washout_every": 4, "washout_frames": 4}, r"disturb\.washout_frames must be in \[1, washout_every\)"),
    ({"washout_every": 4, "washout_frames": 0}, r"disturb\.washout_frames must be in \[1, washout_every\)"),
    ({"washout_frames": 8}, r"disturb\.washout_frames is set \(8\) but disturb\.washout_every is 0"),
    ({"washout_sky": 0.3}, r"disturb\.washout_sky is set \(0\.3\) but disturb\.washout_every is 0"),
    ({"washout_noise": 3}, r"disturb\.washout_noise is set \(3\) but disturb\.washout_every is 0"),
    ({"bonnet_rows": -2}, r"disturb\.bonnet_rows must be >= 0"),
    ({"bonnet_rows": 2.5}, r"disturb\.bonnet_rows must be an integer"),
    ({"washout_every": 4, "washout_noise": -1.0}, r"disturb\.washout_noise must be a number in \[0, 40\]"),
    ({"washout_every": 4, "washout_sky": 1.0}, r"disturb\.washout_sky must be a number in \[0, 0\.9\]"),
    ({"washout_every": 4, "washout_frames": True}, r"disturb\.washout_frames must be an integer"),
    ({"washout_every": 4, "washout_frames": 2.5}, r"disturb\.washout_frames must be an integer"),
    ({"seed": -3}, r"disturb\.seed must be >= 0"),
    ({"noise": 3}, r"override\.disturb: unknown key 'noise'"),
])
def test_bad_disturb_value_is_a_config_error(section, message):
    with pytest.raises(ConfigError, match=message):
        config_mod.load_config(None, {"disturb": section})


# -- one test per disturbance: its effect on the frames -------------------------------------------

@pytest.mark.parametrize("sigma", [4.0, 12.0])
def test_noise_has_the_requested_std(clean, sigma):
    d = DisturbedDataset(clean, {"noise_sigma": sigma, "seed": 1})
    diffs = []
    for i in (2, 3):
        a, b = clean[i].image.astype(float), d[i].image.astype(float)
        keep = (a > 5 * sigma) & (a < 255 - 5 * sigma)  # no clipping within 5 sigma
        diffs.append((b - a)[keep])
    e = np.concatenate(diffs)
    assert e.size > 8000
    # rounding adds 1/12 grey level^2; the std of n samples is known to ~1/sqrt(2n) = 0.7 %: 3 % is > 4 sigma
    assert np.std(e) == pytest.approx(np.sqrt(sigma**2 + 1 / 12), rel=0.03)
    assert abs(np.mean(e)) < 4 * sigma / np.sqrt(e.size) + 0.05  # zero mean
    n2, n3 = (d[i].image.astype(float) - clean[i].image.astype(float) for i in (2, 3))
    assert abs(np.corrcoef(n2.ravel(), n3.ravel())[0, 1]) < 0.05  # a fresh draw per frame


def test_blur_is_radial_from_the_focus_of_expansion_and_grows_with_length(clean):
    img = clean[4].image
    energies = [_grad_energy(img)] + [_grad_energy(DisturbedDataset(clean, {"blur_px": L})[4].image)
                                      for L in (2.0, 6.0, 16.0)]
    assert all(a > b for a, b in zip(energies, energies[1:])), energies  # longer blur, fewer gradients
    assert energies[-1] < 0.7 * energies[0]
    d = DisturbedDataset(clean, {"blur_px": 16.0})
    foe, direction = d.focus_of_expansion()
    assert direction is None
    # the FOE of a camera pitched 0.02 rad down: the principal point's column, fy * tan(0.02) above cy
    assert foe == pytest.approx([SMALL.cx, SMALL.cy - SMALL.fy * np.tan(0.02)], abs=1e-6)
    out = d[4].image.astype(float)
    change = np.abs(out - img.astype(float))
    u, v = np.meshgrid(np.arange(SMALL.width), np.arange(SMALL.height_px))
    r = np.hypot(u - foe[0], v - foe[1])
    assert change[r < 4].mean() < 0.25 * change[r > 60].mean()  # no smear at the FOE, most far from it
    assert abs(out.mean() - img.mean()) < 1.5  # an average: brightness kept (up to the reflected border)


def test_blur_of_a_downward_camera_is_linear_along_the_travel(clean):
    down = replace(SMALL, bev_mode="image", pitch=np.pi / 2)

    class Down(Dataset):
        name, sequence, camera, timestamps = "down", "d", down, np.zeros(1)

        def __getitem__(self, i):
            return clean[i]

    d = DisturbedDataset(Down(), {"blur_px": 8.0})
    foe, direction = d.focus_of_expansion()
    assert foe is None and np.linalg.norm(direction) == pytest.approx(1.0)
    # a bright dot smears into a segment of ~8 px along the direction of travel
    dot = np.zeros((47, 155), np.float32)
    dot[23, 77] = 255.0
    s = d.blur(dot)
    ys, xs = np.nonzero(s > 1.0)
    ext = np.hypot(xs - 77, ys - 23).max()
    assert 3.5 <= ext <= 5.0  # +-L/2 from the centre (bilinear taps add < 1 px)
    along = np.abs((xs - 77) * direction[1] - (ys - 23) * direction[0])
    assert along.max() < 1.0  # the samples lie on one line


@pytest.mark.parametrize("fraction", [0.1, 0.3])
def test_occluders_cover_the_fraction_and_move(clean, fraction):
    d = DisturbedDataset(clean, {"occluder_fraction": fraction, "seed": 2})
    n = SMALL.width * SMALL.height_px
    masks = []
    for i in range(6):
        layer = d.occluder_layer(i)
        m = ~np.isnan(layer)
        masks.append(m)
        # Each rectangle's rows are whole, its width rounded to the nearest column: at most half a column
        # of its rows off its third of the area, so the three together at most half a column of the
        # frame's 47 rows off (0.0032 of the frame; measured 0.00007). One rectangle missing is a third
        # of the fraction (0.033 at 0.1). They never overlap and wrap whole: the count is theirs exactly.
        assert m.mean() == pytest.approx(fraction, abs=0.5 * SMALL.height_px / n)
        assert m.sum() == sum(oc["rows"] * oc["cols"] for oc in d._occluders)
        img, ref = d[i].image, clean[i].image
        np.testing.assert_array_equal(img[~m], ref[~m])  # untouched outside
        np.testing.assert_array_equal(img[m], layer[m].astype(np.uint8))  # occluder levels inside
        assert set(np.unique(layer[m])) == {20.0, 235.0}  # dark and bright
    assert all((a != b).any() for a, b in zip(masks, masks[1:]))  # they move from frame to frame
    assert not (masks[0] & masks[5]).all()


def test_gain_and_offset_are_applied_per_frame(clean):
    d = DisturbedDataset(clean, {"gain_jitter": 0.2, "offset_jitter": 15.0, "seed": 3})
    params = [d.photometric(i) for i in range(FRAMES)]
    for g, o in params:
        assert 0.8 <= g <= 1.2 and -15.0 <= o <= 15.0
    assert len({p for p in params}) == FRAMES  # a new gain and offset in every frame
    assert np.ptp([g for g, _ in params]) > 0.2 and np.ptp([o for _, o in params]) > 15.0
    for i in (0, 1, 7):
        g, o = params[i]
        expected = np.clip(np.rint(clean[i].image.astype(np.float32) * np.float32(g) + np.float32(o)), 0, 255)
        np.testing.assert_array_equal(d[i].image, expected.astype(np.uint8))
    # offset alone: a uniform shift (exact wherever no clipping)
    d = DisturbedDataset(clean, {"offset_jitter": 10.0})
    _, o = d.photometric(5)
    diff = d[5].image.astype(int) - clean[5].image.astype(int)
    assert np.all(diff[(clean[5].image > 20) & (clean[5].image < 235)] == round(o))


def test_washed_out_frames_are_white_where_the_period_says_and_nowhere_else(clean):
    """washout_every = 5, washout_frames = 2: source frames 3, 4, 8, 9 are uniform white (255) whatever else is
    on (noise here), every other frame is the noise alone, frame 0 never; with a speedup the rule is on the
    source index. It alone switches the disturbances on; washout_frames alone does not."""
    d = DisturbedDataset(clean, {"washout_every": 5, "washout_frames": 2, "noise_sigma": 4.0, "seed": 1})
    noisy = DisturbedDataset(clean, {"noise_sigma": 4.0, "seed": 1})
    white = [i for i in range(FRAMES) if (d[i].image == 255).all()]
    assert white == [3, 4, 8, 9]
    for i in set(range(FRAMES)) - set(white):
        np.testing.assert_array_equal(d[i].image, noisy[i].image)
    fast = DisturbedDataset(clean, {"washout_every": 5, "washout_frames": 2, "speedup": 2})  # sources 0 2 4 6 8 10
    assert [int(fast.source_index[i]) for i in range(len(fast)) if (fast[i].image == 255).all()] == [4, 8]
    assert disturb.is_active({"washout_every": 5}) and not disturb.is_active({"washout_frames": 2})
    # washout_sky: a washed-out frame keeps its top rows as the source shows them, the rest white
    sky = DisturbedDataset(clean, {"washout_every": 5, "washout_frames": 2, "washout_sky": 0.25})
    rows = int(round(0.25 * clean[3].image.shape[0]))
    for i in range(FRAMES):
        if i in white:
            np.testing.assert_array_equal(sky[i].image[:rows], clean[i].image[:rows])
            assert (sky[i].image[rows:] == 255).all() and not (sky[i].image == 255).all()
        else:
            np.testing.assert_array_equal(sky[i].image, clean[i].image)
    # washout_noise: 255 - 3 sigma plus that noise, seeded, under the sky's rows
    spec = {"washout_every": 5, "washout_frames": 2, "washout_noise": 3.0, "washout_sky": 0.25}
    noisy = DisturbedDataset(clean, spec)
    im = noisy[3].image
    np.testing.assert_array_equal(im[:rows], clean[3].image[:rows])
    assert abs(im[rows:].mean() - 246) < 0.2 and abs(im[rows:].std() - 3) < 0.2
    np.testing.assert_array_equal(noisy[3].image, im)  # the same draw again
    assert not np.array_equal(noisy[4].image[rows:], im[rows:])


def test_a_bonnet_is_the_same_in_every_frame_and_nowhere_else(clean):
    """bonnet_rows = 12: the bottom 12 rows of every frame are one surface (seeded: another seed, another
    surface), the rest of each frame the source's."""
    d = DisturbedDataset(clean, {"bonnet_rows": 12})
    first = d[0].image[-12:]
    assert 30 < first.mean() < 90 and first.std() > 10
    for i in range(FRAMES):
        np.testing.assert_array_equal(d[i].image[-12:], first)
        np.testing.assert_array_equal(d[i].image[:-12], clean[i].image[:-12])
    assert not np.array_equal(DisturbedDataset(clean, {"bonnet_rows": 12, "seed": 1})[0].image[-12:], first)


def test_a_speedup_keeps_every_nth_frame_at_the_sources_interval(clean):
    """speedup = 3: source frames 0, 3, 6, 9 at the source's own frame interval, with their ground truth;
    with drop_every the dropped frames are counted among the kept ones and keep their retimed stamps."""
    d = DisturbedDataset(clean, {"speedup": 3})
    kept = [0, 3, 6, 9]
    assert list(d.source_index) == kept and len(d) == len(kept)
    t = clean.timestamps
    np.testing.assert_allclose(d.timestamps, t[0] + (t[kept] - t[0]) / 3.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.diff(d.timestamps), np.diff(t[[0, 1, 2, 3]]), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(d.gt_vehicle_poses, clean.gt_vehicle_poses[kept])
    for i, k in enumerate(kept):
        np.testing.assert_array_equal(d[i].image, clean[k].image)
        assert d[i].timestamp == d.timestamps[i]
    both = DisturbedDataset(clean, {"speedup": 2, "drop_every": 3})  # sped up: 0 2 4 6 8 10, drop every 3rd
    assert list(both.source_index) == [0, 2, 6, 8]
    np.testing.assert_allclose(both.timestamps, t[0] + (t[[0, 2, 6, 8]] - t[0]) / 2.0, rtol=0, atol=1e-12)
    assert disturb.is_active({"speedup": 2})


def test_dropped_frames_are_reindexed_with_their_own_timestamps_and_ground_truth(clean):
    d = DisturbedDataset(clean, {"drop_every": 3})
    kept = [0, 1, 3, 4, 6, 7, 9, 10]
    assert list(d.source_index) == kept and len(d) == len(kept)
    np.testing.assert_array_equal(d.timestamps, clean.timestamps[kept])
    np.testing.assert_array_equal(d.gt_vehicle_poses, clean.gt_vehicle_poses[kept])
    for i, k in enumerate(kept):
        np.testing.assert_array_equal(d[i].image, clean[k].image)
        assert d[i].timestamp == clean[k].timestamp and d[i].path == clean[k].path
    with pytest.raises(IndexError):
        d[len(kept)]
    # camera ground truth (KITTI-like datasets) is subset alike
    T = np.tile(np.eye(4)[:3], (FRAMES, 1, 1))
    T[:, 2, 3] = np.arange(FRAMES)

    class Cam(Dataset):
        name, sequence, camera, timestamps, gt_T_world_cam = "cam", "c", SMALL, clean.timestamps, T

        def __getitem__(self, i):
            return Frame(clean[i].image, float(self.timestamps[i]))

    dc = DisturbedDataset(Cam(), {"drop_every": 2})
    assert list(dc.source_index) == [0, 2, 4, 6, 8, 10]
    np.testing.assert_array_equal(dc.gt_T_world_cam[:, 2, 3], [0, 2, 4, 6, 8, 10])


def test_same_seed_same_frames_other_seed_other_frames(clean):
    spec = {"noise_sigma": 6.0, "blur_px": 3.0, "occluder_fraction": 0.2, "gain_jitter": 0.1,
            "offset_jitter": 5.0}
    a, b = DisturbedDataset(clean, dict(spec, seed=7)), DisturbedDataset(clean, dict(spec, seed=7))
    c = DisturbedDataset(clean, dict(spec, seed=8))
    for i in (0, 5):
        np.testing.assert_array_equal(a[i].image, b[i].image)
        assert (a[i].image != c[i].image).mean() > 0.5
    # keyed by the source frame index: source frame 4 is disturbed alike whatever frames are dropped
    dropped = DisturbedDataset(clean, dict(spec, seed=7, drop_every=4))
    assert dropped.source_index[3] == 4
    np.testing.assert_array_equal(dropped[3].image, a[4].image)


# -- through the pipeline's config switch ---------------------------------------------------------

@pytest.fixture(scope="module")
def undisturbed(clean, lut_file):
    """The run the disturbed runs are compared with: the same light config, nothing disturbed (the search is
    seeded, so a second clean run repeats every per-frame cost and texture_std exactly)."""
    return OdometryPipeline(clean, config_mod.load_config(None, dict(LIGHT, lut={"path": lut_file}))).run()


@pytest.mark.parametrize("section", [
    {"noise_sigma": 8.0}, {"blur_px": 6.0}, {"occluder_fraction": 0.3}, {"gain_jitter": 0.1},
    {"offset_jitter": 10.0}, {"drop_every": 3}, {"washout_every": 4, "washout_frames": 2},
])
def test_pipeline_applies_the_config_switch_and_records_it(clean, lut_file, undisturbed, tmp_path, section):
    cfg = config_mod.load_config(None, dict(LIGHT, lut={"path": lut_file}, disturb=section))
    pipe = OdometryPipeline(clean, cfg, out_dir=tmp_path / "out")
    assert isinstance(pipe.dataset, DisturbedDataset) and pipe.dataset.base is clean
    r = pipe.run()
    n = len(pipe.dataset)
    assert n == (8 if "drop_every" in section else FRAMES)
    assert r.frames == n and np.all(np.isfinite(r.poses))
    np.testing.assert_array_equal(r.timestamps, pipe.dataset.timestamps)
    assert r.summary["per_frame_error"]["frames"] == n - 1  # evaluated against the kept frames' truth
    assert pipe.dataset.lateral_source == clean.lateral_source  # the wrapped dataset's car
    assert r.summary["lateral"]["from"] == clean.lateral_source
    written = json.loads((tmp_path / "out" / "config.json").read_text())
    assert written["disturb"] == dict(disturb.DEFAULTS, **section)
    # the resolved config feeds back and disturbs the same way
    back = config_mod.load_config(tmp_path / "out" / "config.json")
    assert back["disturb"] == written["disturb"]
    # The frames the estimator saw are the disturbed ones: the core's own per-frame record (the BEV's
    # texture_std after normalisation, the pairs' costs) moves from the undisturbed run's the way each
    # disturbance implies. Fed the source frames instead, the run repeats the undisturbed one exactly.
    ts = np.array([f["texture_std"] for f in r.per_frame])
    cost = np.array([f["cost"] for f in r.per_frame])
    ts0 = np.array([f["texture_std"] for f in undisturbed.per_frame])
    cost0 = np.array([f["cost"] for f in undisturbed.per_frame])
    if "drop_every" not in section and "washout_every" not in section:
        assert not np.array_equal(ts, ts0) and not np.array_equal(cost[1:], cost0[1:])
    if "noise_sigma" in section:  # noise the search cannot align raises the pairs' cost: measured 1.09x on average
        assert cost[1:].mean() > 1.03 * cost0[1:].mean(), (cost, cost0)
    if "blur_px" in section:  # blur takes texture away in every frame: measured 0.88-0.91x
        assert np.all(ts < 0.95 * ts0), ts / ts0
    if "occluder_fraction" in section:  # dark and bright rectangles add contrast in every frame: 1.39-2.75x
        assert np.all(ts > 1.2 * ts0), ts / ts0
    if "gain_jitter" in section:
        # frame 0 sets the normalisation's reference unmapped, so its texture scales by its own gain
        # (1.025; measured 1.0252, the rest is the 8-bit rounding); later frames are mapped onto the reference
        g0, _ = pipe.dataset.photometric(0)
        assert abs(g0 - 1) > 0.01 and ts[0] / ts0[0] == pytest.approx(g0, abs=0.002)
    if "offset_jitter" in section:
        # an offset leaves the contrast alone (up to the clipping at 0 and 255: measured at most 1.1 %
        # off) but shifts the grey levels, which changes the pairs' costs (0.85-1.03x, checked above)
        assert np.allclose(ts, ts0, rtol=0.02), ts / ts0
    if "drop_every" in section:
        # (frame images are those of the source, so only the motions can tell): the pairs across a dropped
        # frame move twice as far as those between neighbours (measured 2.07-2.15 m against 1.01-1.11 m)
        steps = np.diff(pipe.dataset.source_index)
        assert set(steps) == {1, 2}
        assert r.motions[steps == 2, 0].min() > 1.5 * r.motions[steps == 1, 0].max(), (steps, r.motions[:, 0])
    if "washout_every" in section:  # the pairs that touch a white frame measure nothing and carry the speed on
        flags = [f["flags"] for f in r.per_frame]
        assert [k for k, f in enumerate(flags) if "textureless" in f] == [2, 3, 4, 6, 7, 8, 10, 11], flags


# -- the experiment -------------------------------------------------------------------------------

def test_robustness_experiment_through_the_cli(tmp_path, lut_file):
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps(dict(LIGHT, lut={"path": lut_file})))
    out = tmp_path / "rob"
    res = CliRunner().invoke(app, ["experiment", "robustness", "-n", "8", "--levels", "noise=10;drop=2;speedup=2",
                                   "--device", "cpu", "--config", str(cfg), "--out", str(out), "--no-progress"])
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in out.iterdir()) == ["robustness.csv", "robustness.md", "summary.json"]
    s = json.loads((out / "summary.json").read_text())
    assert [(r["disturbance"], r["level"]) for r in s["table"]] == [("clean", None), ("noise", 10.0), ("drop", 2),
                                                                    ("speedup", 2)]
    clean_row, noise_row, drop_row, fast_row = s["table"]
    assert clean_row["ratio_dx"] == 1.0 and clean_row["pairs"] == 7 and drop_row["pairs"] == 3
    assert fast_row["pairs"] == 3 and s["runs"][3]["disturb"]["speedup"] == 2
    assert noise_row["ratio_dx"] == pytest.approx(noise_row["dx_mean_abs_m"] / clean_row["dx_mean_abs_m"])
    # the noise reached the estimator: its run's errors are not the clean run's (seeded search, so a run on
    # the clean frames repeats them exactly; measured 1.11x in dx, 0.84x in dy, 0.80x in dtheta, 1.14x in ATE at
    # 8 frames, so a 2 % band is far inside the smallest change)
    for key in ("dx_mean_abs_m", "dy_mean_abs_m", "dtheta_mean_abs_deg", "ate_rmse_m"):
        assert noise_row[key] != pytest.approx(clean_row[key], rel=0.02), key
    assert noise_row["ratio_dx"] != pytest.approx(1.0, rel=0.02)
    assert s["runs"][1]["disturb"]["noise_sigma"] == 10.0 and s["runs"][2]["disturb"]["drop_every"] == 2
    assert s["runs"][0]["summary"]["device"] == "cpu"
    md = (out / "robustness.md").read_text().splitlines()
    assert len(md) == 2 + 4 and md[2].startswith("| clean | - | 7 |") and md[4].startswith("| drop | 2 | 3 |")
    csv = (out / "robustness.csv").read_text().splitlines()
    assert csv[0].split(",")[:2] == ["disturbance", "level"] and len(csv) == 5


def test_robustness_experiment_washes_out_frames_of_every_period(tmp_path, lut_file):
    """The washout's level is its frames of every robustness.WASHOUT_EVERY (20): at level 4 of 22 frames, source
    frames 16-19 are white, so pairs 16-20 (the five that touch one) are textureless, and the run records both keys."""
    from egoga.experiments import robustness

    cfg = config_mod.load_config(None, dict(LIGHT, lut={"path": lut_file}))
    res = robustness.run_robustness_experiment(max_frames=22, levels={"washout": (4,)}, device="cpu", config=cfg)
    clean_row, row = res.rows
    assert (row["disturbance"], row["level"]) == ("washout", 4) and isinstance(row["level"], int)
    assert res.summary["runs"][1]["disturb"]["washout_every"] == robustness.WASHOUT_EVERY == 20
    assert res.summary["runs"][1]["disturb"]["washout_frames"] == 4
    assert clean_row["textureless"] == 0 and row["textureless"] == 5, row
    with pytest.raises(ConfigError, match="washout takes integers"):
        robustness.run_robustness_experiment(max_frames=22, levels={"washout": (2.5,)}, device="cpu", config=cfg)


def test_robustness_experiment_writes_nothing_on_failure(tmp_path, lut_file, monkeypatch):
    """A failure in a later run leaves the result folder as it was (not even the folder is made)."""
    from egoga.experiments import robustness

    calls = []
    real = OdometryPipeline.run

    def failing(self):
        calls.append(1)
        if len(calls) == 2:
            raise ConfigError("disk on fire")
        return real(self)

    monkeypatch.setattr(OdometryPipeline, "run", failing)
    cfg = config_mod.load_config(None, dict(LIGHT, lut={"path": lut_file}))
    out = tmp_path / "rob"
    with pytest.raises(ConfigError, match="disk on fire"):
        robustness.run_robustness_experiment(out=out, levels={"noise": [5]}, device="cpu", max_frames=4, config=cfg)
    assert not out.exists()
    with pytest.raises(ConfigError, match=r"levels: expected NAME=v1,v2"):
        robustness.parse_levels("hail=3")
    with pytest.raises(ConfigError, match=r"disturb\.occluder_fraction"):  # checked before any run
        robustness.run_robustness_experiment(out=out, levels={"occluders": [0.9]}, device="cpu", config=cfg)
