"""Datasets: the registry, the folder and KITTI readers, the synthetic renderer."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from egoga import config as config_mod
from egoga.calibration import kitti_height
from egoga.datasets import DATASETS, FolderDataset, KittiDataset, SyntheticDataset, open_dataset
from egoga.datasets.kitti import estimate_pitch
from egoga.errors import CalibrationError, ConfigError, DataError, FrameError, PosesError

W, H = 160, 64


def _texture(seed: int, w: int = W, h: int = H) -> np.ndarray:
    rng = np.random.default_rng(seed)
    small = Image.fromarray(rng.integers(0, 256, (h // 4, w // 4), dtype=np.uint8))
    return np.asarray(small.resize((w, h), Image.BILINEAR))


def _folder(tmp_path: Path, n: int = 4, calib: str | None = "K: 150 0 80 0 150 20 0 0 1\n") -> Path:
    root = tmp_path / "log"
    root.mkdir()
    for i in range(n):
        Image.fromarray(_texture(i)).save(root / f"img_{i:03d}.png")
    if calib is not None:
        (root / "calib.txt").write_text(calib)
    return root


# -- registry ------------------------------------------------------------------------------------

def test_registry():
    assert set(DATASETS) == {"kitti", "folder", "synthetic", "indoor", "replay"}
    assert DATASETS["kitti"] is KittiDataset and DATASETS["folder"] is FolderDataset
    ds = open_dataset("synthetic", frames=3)
    assert isinstance(ds, SyntheticDataset) and len(ds) == 3


def test_unknown_dataset_is_a_config_error():
    with pytest.raises(ConfigError, match="unknown dataset 'euroc'.*folder, indoor, kitti, replay, synthetic"):
        open_dataset("euroc")


def test_a_misspelt_dataset_option_is_a_config_error():
    """open_dataset("kitti", ..., max_frame=5) raised a raw TypeError: the option is named, with the dataset's own."""
    with pytest.raises(ConfigError, match=r"dataset 'kitti' has no option 'max_frame' \(did you mean 'max_frames'\?\); "
                                          r"its options: camera, check_pitch, height, max_frames, pitch$"):
        open_dataset("kitti", root="/nonexistent", sequence="06", max_frame=5)
    with pytest.raises(ConfigError, match=r"dataset 'synthetic' has no option 'colour'; its options: .*body_pitch"):
        open_dataset("synthetic", colour=True)
    assert len(open_dataset("synthetic", frames=3)) == 3  # a known option still passes


# -- folder --------------------------------------------------------------------------------------

def test_folder_with_k_and_options(tmp_path):
    root = _folder(tmp_path, calib="# a user's camera\nK: 150 0 80.5 0 151 20.25 0 0 1\n"
                                   "camera_height: 0.8\npitch: 0.05\nroll: -0.01\nbev_mode: image\n"
                                   "floor_res: 0.002\n")
    ds = open_dataset("folder", root=root)
    assert ds.name == "folder" and ds.sequence == "log" and len(ds) == 4
    c = ds.camera
    assert (c.width, c.height_px) == (W, H)
    assert (c.fx, c.fy, c.cx, c.cy) == (150, 151, 80.5, 20.25)
    assert (c.height, c.pitch, c.roll, c.bev_mode, c.floor_res) == (0.8, 0.05, -0.01, "image", 0.002)
    # no times.txt: index / fps, default 10 Hz
    np.testing.assert_allclose(ds.timestamps, [0.0, 0.1, 0.2, 0.3])
    f = ds[2]
    assert f.image.dtype == np.uint8 and f.image.shape == (H, W)
    assert np.array_equal(f.image, _texture(2))  # lossless PNG, frames in name order
    assert f.path.endswith("img_002.png") and f.timestamp == pytest.approx(0.2)
    assert ds.gt_T_world_cam is None
    assert c.lever_arm is None and c.crab_angle == 0.0  # the vehicle unknown: dy is searched


def test_folder_calib_gives_the_vehicles_lateral_kinematics(tmp_path):
    root = _folder(tmp_path, calib="K: 150 0 80 0 150 20 0 0 1\nlever_arm: 1.3\ncrab_angle: -0.002\n")
    ds = open_dataset("folder", root=root)
    assert (ds.camera.lever_arm, ds.camera.crab_angle) == (1.3, -0.002)
    assert ds.lateral_source == str(root / "calib.txt")
    cfg = config_mod.load_config(None, {})
    assert config_mod.lateral_model(cfg, ds.camera) == (True, 1.3, -0.002)
    for bad in ("lever_arm: 11\n", "lever_arm: 1\ncrab_angle: 0.3\n", "lever_arm: 1 2\n",
                "crab_angle: 0.001\n"):  # a crab angle alone would run the model with a lever arm of 0
        (root / "calib.txt").write_text("K: 150 0 80 0 150 20 0 0 1\n" + bad)
        with pytest.raises(CalibrationError, match="lever_arm|crab_angle"):
            open_dataset("folder", root=root)


def test_folder_calib_names_the_vehicles_own_rows(tmp_path):
    """vehicle_rows: in a folder's calib.txt is the camera's (a bonnet in view); a fraction, a negative count or
    more rows than the image holds is the calibration file's error."""
    root = _folder(tmp_path, calib="K: 150 0 80 0 150 20 0 0 1\nvehicle_rows: 6\n")
    assert open_dataset("folder", root=root).camera.vehicle_rows == 6
    (root / "calib.txt").write_text("K: 150 0 80 0 150 20 0 0 1\n")
    assert open_dataset("folder", root=root).camera.vehicle_rows == 0
    for bad in ("2.5", "-1", str(H - 1), "3 4"):
        (root / "calib.txt").write_text(f"K: 150 0 80 0 150 20 0 0 1\nvehicle_rows: {bad}\n")
        with pytest.raises(CalibrationError, match="vehicle_rows"):
            open_dataset("folder", root=root)


def test_a_config_that_names_the_vehicles_pixels_after_the_frames_pitch_reads_it_again(tmp_path):
    """A folder without pitch: reads its camera's pitch from its frames where it opens, before a config applies.
    Under a curved bonnet 40 rows high on the built-in road no pair's corners move enough, so the folder alone
    takes a level camera. A config's camera.scene_mask (or vehicle_rows) the calibration does not hold now has the
    run read the pitch again past those pixels, warned with both readings: the very pitch the folder reads with
    the mask in its calib.txt, to the bit (the same frames, the same mask): 0.0172 rad for the truth's 0.02
    (measured; the clean frames read 0.0215, the level camera is 0.02 off), within 0.004 (0.0168 by the bonnet's
    band of rows). A bonnet the config paints (disturb.bonnet_rows) is read on the run's own frames: the same
    pitch again, and so do the comparison's baselines. A config's pitch, or the calibration's own mask, reads nothing
    again; a dataset that cannot read its frames' pitch again is warned, naming calib.txt's keys, and a frame that no
    longer decodes keeps the dataset's pitch (warned), where it had ended the read as too little motion: a level
    camera."""
    import cv2

    from egoga import config as config_mod
    from egoga.baselines import BASELINES
    from egoga.datasets.synthetic import DEFAULT_CAMERA as c
    from egoga.disturb import DisturbedDataset, check_spec
    from egoga.pipeline import OdometryPipeline

    bonnet = {"bonnet_rows": 40, "bonnet_curve": 0.5}
    clean_root, root = _road_folder(tmp_path, "", n=61), tmp_path / "bonnet"
    root.mkdir()
    with pytest.warns(UserWarning, match=r"has no pitch: line: the frames' own direction"):
        painted = DisturbedDataset(FolderDataset(root=clean_root), check_spec(bonnet))
    for i in range(61):
        Image.fromarray(painted[i].image).save(root / f"{i:04d}.png")
    cv2.imwrite(str(tmp_path / "mask.png"), painted.bonnet_scene((c.height_px, c.width)))
    calib = f"K: {c.fx} 0 {c.cx} 0 {c.fy} {c.cy} 0 0 1\ncamera_height: 1.65\n"
    (root / "calib.txt").write_text(calib)
    (root / "times.txt").write_text((clean_root / "times.txt").read_text())
    with pytest.warns(UserWarning, match=r"too few of the first frames move to measure it from: a level camera"):
        ds = FolderDataset(root=root)
    assert ds.camera.pitch == 0.0 and ds.pitch_source.startswith("level camera")
    mask = {"scene_mask": str(tmp_path / "mask.png")}
    with pytest.warns(UserWarning, match=r"taken again from the frames past the config's camera\.scene_mask: 0\.0\d+ "
                                         r"rad \(the frames' direction of travel \(60 pairs\), read past the config's "
                                         r"camera\.scene_mask; 0\.0000 with the vehicle's pixels"):
        p = OdometryPipeline(ds, {"device": "cpu", "camera": mask})
    assert p.camera.pitch == pytest.approx(0.02, abs=0.004) and p.dataset_camera.pitch == p.camera.pitch
    assert p.pitch_source.startswith("the frames' direction of travel") and "camera.scene_mask" in p.pitch_source
    assert p.attitude_summary([])["pitch_from"] == p.pitch_source and ds.camera.pitch == 0.0  # the dataset's own
    with pytest.warns(UserWarning, match=r"taken again from the frames past the config's camera\.scene_mask"):
        ecc = BASELINES["ecc_bev"](ds, config_mod.load_config(None, {"device": "cpu", "camera": mask}))
    assert ecc.camera.pitch == p.camera.pitch and ecc.pitch_source == p.pitch_source  # the comparison's frames too
    (root / "calib.txt").write_text(calib + "scene_mask: ../mask.png\n")
    with pytest.warns(UserWarning, match=r"has no pitch: line: the frames' own direction"):
        assert FolderDataset(root=root).camera.pitch == p.camera.pitch
    with pytest.warns(UserWarning, match=r"taken again from the frames past the config's camera\.scene_mask"):
        clean = FolderDataset(root=clean_root)
        q = OdometryPipeline(clean, {"device": "cpu", "camera": mask, "disturb": bonnet})
    assert q.camera.pitch == p.camera.pitch

    class Broken(FolderDataset):  # the clean folder, whose 11th frame stops decoding once it has opened
        broken = False

        def _image(self, index):
            if self.broken and index == 10:
                raise FrameError(self.files[index], "truncated")
            return super()._image(index)

    with pytest.warns(UserWarning, match=r"has no pitch: line"):
        broken = Broken(root=clean_root)
    broken.broken = True
    with pytest.warns(UserWarning, match=r"could not be taken again .*truncated; it is kept as the dataset read it"):
        kept = OdometryPipeline(broken, {"device": "cpu", "camera": mask, "disturb": bonnet})
    assert kept.camera.pitch == broken.camera.pitch > 0.015 and kept.pitch_source == broken.pitch_source  # not level
    with pytest.warns(UserWarning, match=r"taken again from the frames past the config's camera\.vehicle_rows: "):
        rows = OdometryPipeline(ds, {"device": "cpu", "camera": {"vehicle_rows": 40}})
    assert rows.camera.pitch == pytest.approx(0.02, abs=0.004)

    def read_again(dataset, over) -> bool:
        import warnings

        with warnings.catch_warnings(record=True) as seen:
            warnings.simplefilter("always")
            OdometryPipeline(dataset, {"device": "cpu", "camera": over})
        return any("taken again" in str(w.message) or "before the config" in str(w.message) for w in seen)

    assert not read_again(ds, {**mask, "pitch": 0.02}) and not read_again(ds, {"vehicle_rows": None})
    with pytest.warns(UserWarning, match=r"has no pitch: line"):
        assert not read_again(FolderDataset(root=root), mask)  # the calibration's own mask
    (tmp_path / "still").mkdir()
    with pytest.warns(UserWarning, match=r"too few of the first frames move"):
        still = FolderDataset(root=_folder(tmp_path / "still", n=3))
    level = OdometryPipeline(still, {"device": "cpu", "camera": {"vehicle_rows": 6}})  # still level: no word
    assert level.camera.pitch == 0.0 and level.pitch_source.startswith("level camera (no pitch: given, too little")
    assert level.pitch_source.endswith("read past the config's camera.vehicle_rows")
    other = open_dataset("synthetic", frames=3)
    other.pitch_source = "the frames' direction of travel (30 pairs)"  # a dataset without pitch_seen
    with pytest.warns(UserWarning, match=r"read from the frames before the config's camera\.vehicle_rows .*calib\.txt"):
        OdometryPipeline(other, {"device": "cpu", "camera": {"vehicle_rows": 6}})


def test_a_kitti_logs_pitch_is_checked_again_past_a_configs_vehicle_pixels(tmp_path):
    """KITTI takes its camera's pitch from the other sequences' poses and checks it against the sequence's own
    frames, which overrule it on another rig (sequence 03). Under a curved bonnet 40 rows high no pair's corners
    move enough, so the check passes the pitch of another rig (0.05 rad here, for the frames' 0.02). A config's
    camera.scene_mask has the check made again past the bonnet: the frames overrule it (0.0172, as the folder's
    read, warned). With the poses' pitch of the same rig (0.02) the check passes it again, with no word."""
    import warnings

    import cv2

    from egoga.datasets.synthetic import DEFAULT_CAMERA as c
    from egoga.disturb import DisturbedDataset, check_spec
    from egoga.pipeline import OdometryPipeline

    road = SyntheticDataset(frames=61, seed=3)
    painted = DisturbedDataset(road, check_spec({"bonnet_rows": 40, "bonnet_curve": 0.5}))
    seq = tmp_path / "sequences" / "05"
    (seq / "image_0").mkdir(parents=True)
    for i in range(61):
        Image.fromarray(painted[i].image).save(seq / "image_0" / f"{i:06d}.png")
    (seq / "calib.txt").write_text(f"P0: {c.fx} 0 {c.cx} 0 0 {c.fy} {c.cy} 0 0 0 1 0\n")
    cv2.imwrite(str(tmp_path / "mask.png"), painted.bonnet_scene((c.height_px, c.width)))
    mask = {"device": "cpu", "camera": {"scene_mask": str(tmp_path / "mask.png")}}
    (tmp_path / "poses").mkdir()
    for rig in (0.05, 0.02):
        _pose_file(tmp_path / "poses" / "01.txt", rig)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # no times.txt, no pose file of its own
            ds = KittiDataset(root=tmp_path, sequence="05", height=1.65)
        assert ds.camera.pitch == pytest.approx(rig) and ds.pitch_source == "other sequences' poses"  # passed
        with warnings.catch_warnings(record=True) as seen:
            warnings.simplefilter("always")
            p = OdometryPipeline(ds, mask)
        told = [str(w.message) for w in seen if "taken again" in str(w.message)]
        if rig == 0.05:
            assert p.camera.pitch == pytest.approx(0.02, abs=0.004) and len(told) == 1, told
            assert p.pitch_source.startswith("the frames' direction of travel (60 pairs; the other sequences' poses")
        else:
            assert p.camera.pitch == ds.camera.pitch and not told, told
            assert p.pitch_source == "other sequences' poses, read past the config's camera.scene_mask"


def test_folder_defaults_fps_and_max_frames(tmp_path):
    root = _folder(tmp_path, n=5)
    ds = FolderDataset(root=root, fps=4.0, max_frames=3)
    assert len(ds) == 3 and len(ds.files) == 3
    np.testing.assert_allclose(ds.timestamps, [0.0, 0.25, 0.5])
    c = ds.camera
    assert (c.height, c.pitch, c.roll, c.bev_mode) == (1.65, 0.0, 0.0, "project")  # documented defaults


def test_folder_times_and_poses(tmp_path):
    root = _folder(tmp_path, n=3)
    (root / "times.txt").write_text("10.0\n10.05\n10.2\n")  # one line per image (longer: tests/test_user_logs.py)
    (root / "poses.txt").write_text("".join(f"1 0 0 0 0 1 0 0 0 0 1 {0.5 * i}\n" for i in range(3)))
    ds = FolderDataset(root=root)
    np.testing.assert_allclose(ds.timestamps, [10.0, 10.05, 10.2])
    assert ds.gt_T_world_cam.shape == (3, 3, 4)
    np.testing.assert_allclose(ds.gt_T_world_cam[:, 2, 3], [0.0, 0.5, 1.0])


def test_folder_colour_frames_become_grey(tmp_path):
    root = _folder(tmp_path, n=2)
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[..., 1] = 200  # pure green: ITU-R 601 luma 0.587 * 200 = 117
    Image.fromarray(rgb).save(root / "img_001.png")
    img = FolderDataset(root=root)[1].image
    assert img.shape == (H, W) and img.dtype == np.uint8
    assert abs(int(img[0, 0]) - 117) <= 1  # PIL's integer luma rounds


def test_folder_frames_sort_by_their_numbers(tmp_path):
    """Unpadded names (frame_2, frame_10) keep their frame order: sorted as text, frame_10 would come
    before frame_2 and be paired with frame_2's line of times.txt and poses.txt."""
    root = tmp_path / "log"
    root.mkdir()
    for i in (1, 2, 9, 10, 11):
        Image.fromarray(_texture(i)).save(root / f"frame_{i}.png")
    (root / "calib.txt").write_text("K: 150 0 80 0 150 20 0 0 1\n")
    ds = FolderDataset(root=root)
    assert [p.name for p in ds.files] == ["frame_1.png", "frame_2.png", "frame_9.png", "frame_10.png", "frame_11.png"]
    np.testing.assert_array_equal(ds[3].image, _texture(10))


def _gray16(seed: int, top: int) -> np.ndarray:
    """A 16-bit frame: the texture scaled to 0..top."""
    return (_texture(seed).astype(np.uint32) * top // 255).astype(np.uint16)


def test_16_bit_frames_share_one_scale(tmp_path):
    """16-bit frames are scaled to 8 bits by one depth for the whole sequence, the first frame's
    rounded up to an even depth, or the calibration's bit_depth: a 12-bit sensor's frames keep their
    texture, and a darker frame stays darker (a scale decided per frame made a frame whose maximum was
    under 256 keep its raw values, 256 times brighter than the next)."""
    root = _folder(tmp_path, n=0)
    Image.fromarray(_gray16(0, 4095)).save(root / "img_000.png")   # 12-bit data in a 16-bit PNG
    Image.fromarray(_gray16(1, 200)).save(root / "img_001.png")    # a dark frame: maximum under 256
    Image.fromarray(_gray16(2, 4095)).save(root / "img_002.png")
    ds = FolderDataset(root=root)
    assert ds.bits == 12
    a, dark, b = (ds[i].image for i in range(3))
    np.testing.assert_array_equal(a, (_gray16(0, 4095) >> 4).astype(np.uint8))  # full 8-bit texture
    assert np.abs(a.astype(int) - _texture(0)).max() <= 1  # the 8-bit texture it was made from
    np.testing.assert_array_equal(dark, (_gray16(1, 200) >> 4).astype(np.uint8))  # dark, as it was shot
    assert dark.max() <= 13
    # the calibration's bit_depth overrides, and a frame beyond it is clipped, warned
    (root / "calib.txt").write_text("K: 150 0 80 0 150 20 0 0 1\nbit_depth: 10\n")
    ds10 = FolderDataset(root=root)
    assert ds10.bits == 10
    with pytest.warns(UserWarning, match="exceed 10 bits"):
        img = ds10[0].image
    np.testing.assert_array_equal(img, np.minimum(_gray16(0, 4095) >> 2, 255).astype(np.uint8))
    (root / "calib.txt").write_text("K: 150 0 80 0 150 20 0 0 1\nbit_depth: 7\n")
    with pytest.raises(CalibrationError, match="bit_depth must be one whole number of bits from 8 to 16"):
        FolderDataset(root=root)


def test_16_bit_frames_of_either_byte_order_and_full_range(tmp_path):
    """A big-endian 16-bit TIFF reads like a little-endian PNG (Pillow's convert("L") clipped it to 255),
    and frames that use the whole 16 bits are read as 16-bit. A floating-point image is refused."""
    from egoga.errors import FrameError

    root = _folder(tmp_path, n=0)
    raw = _gray16(0, 65535)
    Image.frombytes("I;16B", (W, H), raw.astype(">u2").tobytes()).save(root / "img_000.tif")
    Image.fromarray(raw).save(root / "img_001.png")
    ds = FolderDataset(root=root)
    assert ds.bits == 16
    np.testing.assert_array_equal(ds[0].image, (raw >> 8).astype(np.uint8))
    np.testing.assert_array_equal(ds[1].image, ds[0].image)
    Image.fromarray(raw.astype(np.float32)).save(root / "img_002.tif")
    with pytest.raises(FrameError, match="floating-point image"):
        FolderDataset(root=root)[2]


def test_folder_bad_bev_mode(tmp_path):
    root = _folder(tmp_path, calib="K: 150 0 80 0 150 20 0 0 1\nbev_mode: topdown\n")
    with pytest.raises(CalibrationError, match="bev_mode") as ei:
        FolderDataset(root=root)
    assert ei.value.path == str(root / "calib.txt")


def test_folder_needs_root():
    with pytest.raises(ConfigError, match="--root"):
        open_dataset("folder")


def test_folder_calib_elsewhere(tmp_path):
    root = _folder(tmp_path, calib=None)
    other = tmp_path / "cam.txt"
    other.write_text("P0: 200 0 79 0 0 200 30 0 0 0 1 0\n")
    ds = FolderDataset(root=root, calib=other)
    assert (ds.camera.fx, ds.camera.cx, ds.camera.cy) == (200, 79, 30)


# -- KITTI ---------------------------------------------------------------------------------------

@pytest.mark.kitti
def test_kitti_06_subset(kitti_root):
    ds = KittiDataset(root=kitti_root, sequence="06")
    assert ds.name == "kitti" and ds.sequence == "06"
    assert len(ds) == 51  # the shared subset holds the first 51 frames
    c = ds.camera
    assert (c.width, c.height_px) == (1226, 370)
    assert c.fx == pytest.approx(707.0912) and c.cy == pytest.approx(183.1104)
    # the effective height calibrated on egoga's runs of the other subsets (never 06's own run)
    assert (c.height, ds.height_source) == kitti_height("06")
    assert 1.65 < c.height < 1.70 and ds.height_source == "egoga's runs on other sequences (00, 01, 07)"
    # pitch from the other sequences' poses (never 06's own): ~1.1 deg down on KITTI
    assert 0.018 <= c.pitch <= 0.020
    assert c.pitch == estimate_pitch(kitti_root / "poses", "06") and ds.pitch_source == "other sequences' poses"
    assert ds.gt_T_world_cam.shape == (51, 3, 4)  # the first 51 of 06's 1101 poses
    np.testing.assert_allclose(ds.gt_T_world_cam[0], np.eye(4)[:3], atol=1e-6)
    assert ds.timestamps.shape == (51,) and np.all(np.diff(ds.timestamps) > 0)
    f = ds[50]
    assert f.image.shape == (370, 1226) and f.image.dtype == np.uint8
    assert f.path.endswith("000050.png")
    assert f.image.std() > 10  # a real, textured road scene


@pytest.mark.kitti
def test_kitti_max_frames_and_lut_source(kitti_root):
    ds = KittiDataset(root=kitti_root, sequence="06", max_frames=7, pitch=0.0)
    assert len(ds) == 7 and ds.gt_T_world_cam.shape == (7, 3, 4) and ds.camera.pitch == 0.0
    src = ds.lut_source(config_mod.T_vehicle_camera(ds.camera))
    assert src is not None and len(src.motions) == len(src.dt) > 1000
    assert src.sources and not any(s.endswith("06.txt") for s in src.sources)  # leave-one-out
    assert np.median(src.motions[:, 0]) > 0.5  # forward driving at ~10 m/s, 10 Hz


def test_kitti_needs_root_and_sequence(tmp_path):
    with pytest.raises(ConfigError, match="--root"):
        KittiDataset(sequence="00")
    with pytest.raises(ConfigError, match="--sequence"):
        KittiDataset(root=tmp_path)
    with pytest.raises(DataError, match="sequence folder not found") as ei:
        KittiDataset(root=tmp_path, sequence="05")
    assert ei.value.path == str(tmp_path / "sequences" / "05")


def _kitti_tree(tmp_path: Path, n: int = 3) -> Path:
    seq = tmp_path / "sequences" / "00"
    (seq / "image_0").mkdir(parents=True)
    for i in range(n):
        Image.fromarray(_texture(i)).save(seq / "image_0" / f"{i:06d}.png")
    (seq / "calib.txt").write_text("P0: 150 0 80 0 0 150 20 0 0 0 1 0\nP1: 150 0 80 -50 0 150 20 0 0 0 1 0\n")
    return seq


def test_kitti_frames_take_their_times_and_poses_by_number(tmp_path):
    """In KITTI the file name is the frame number: with frame 2 missing from the folder, frame 3 keeps
    line 3 of times.txt and of the pose file (by position it took frame 2's), with a warning."""
    seq = _kitti_tree(tmp_path, n=5)
    (seq / "image_0" / "000002.png").unlink()
    (seq / "times.txt").write_text("".join(f"{0.1 * i:.6e}\n" for i in range(6)))
    (tmp_path / "poses").mkdir()
    (tmp_path / "poses" / "00.txt").write_text("".join(f"1 0 0 0 0 1 0 0 0 0 1 {0.7 * i}\n" for i in range(6)))
    with pytest.warns(UserWarning, match=r"1 frame\(s\) missing from the numbering \(the first: 2\)"):
        ds = KittiDataset(root=tmp_path, sequence="00", pitch=0.01, height=1.65)
    assert [p.name for p in ds.files] == ["000000.png", "000001.png", "000003.png", "000004.png"]
    np.testing.assert_array_equal(ds.frame_numbers, [0, 1, 3, 4])
    np.testing.assert_allclose(ds.timestamps, [0.0, 0.1, 0.3, 0.4])
    np.testing.assert_allclose(ds.gt_T_world_cam[:, 2, 3], [0.0, 0.7, 2.1, 2.8])
    assert ds[2].timestamp == pytest.approx(0.3)
    # a times.txt too short for the last frame's number names it
    (seq / "times.txt").write_text("0\n0.1\n0.2\n0.3\n")
    with pytest.warns(UserWarning, match="missing"), pytest.raises(PosesError, match="frames up to number 4"):
        KittiDataset(root=tmp_path, sequence="00", pitch=0.01, height=1.65)
    # two images of one frame number
    (seq / "times.txt").write_text("".join(f"{0.1 * i:.6e}\n" for i in range(6)))
    Image.fromarray(_texture(9)).save(seq / "image_0" / "1.png")
    from egoga.errors import FrameError

    with pytest.raises(FrameError, match="a second image of frame 1"):
        KittiDataset(root=tmp_path, sequence="00", pitch=0.01, height=1.65)


def _turning_poses(n: int) -> np.ndarray:
    """(n, 3, 4) camera-0 poses of a drive along a left arc (1 m and 0.05 rad a frame), KITTI convention."""
    out = np.zeros((n, 3, 4))
    for i in range(n):
        a = 0.05 * i  # a left turn is a negative rotation about the camera's y axis (down)
        R = np.array([[np.cos(a), 0.0, -np.sin(a)], [0.0, 1.0, 0.0], [np.sin(a), 0.0, np.cos(a)]])
        out[i, :, :3] = R
        out[i, :, 3] = [-(1 - np.cos(a)) / 0.05, 0.0, np.sin(a) / 0.05]
    return out


def test_kitti_colour_camera_is_read_and_written_as_camera_0(tmp_path):
    """image_2 (KITTI's left colour camera, P2 = K [I | t] with t = 0.4 m here): the frames are read as
    grey, the camera sits at -t in camera 0, the ground truth is this camera's (C^-1 G C: the rotations
    are camera 0's, the translations differ by the turn's (I - R) t: a camera left of camera 0 drives the
    inner, shorter arc of a left turn), the pipeline maps its poses back
    onto camera 0's file exactly, and the LUT and lateral fit take the other sequences' camera-0 poses
    through the same offset."""
    from egoga import trajectory
    from egoga.datasets.kitti import KittiDataset, estimate_lateral, leave_one_out_lut_source
    from egoga.pipeline import OdometryPipeline

    seq = _kitti_tree(tmp_path, n=4)
    (seq / "image_2").mkdir()
    for i in range(4):
        grey = _texture(i)
        Image.fromarray(np.stack([grey, grey, grey], axis=-1)).save(seq / "image_2" / f"{i:06d}.png")
    # P2 = K [I | t] with t = (0.4, 0.02, 0.01) m: KITTI's colour camera also has small t_y and t_z
    (seq / "calib.txt").write_text("P0: 150 0 80 0 0 150 20 0 0 0 1 0\nP2: 150 0 80 60.8 0 150 20 3.2 0 0 1 0.01\n")
    (tmp_path / "poses").mkdir()
    G = _turning_poses(30)
    for name, poses in (("00", G[:4]), ("01", G)):
        np.savetxt(tmp_path / "poses" / f"{name}.txt", poses.reshape(len(poses), 12))
    ds = KittiDataset(root=tmp_path, sequence="00", camera="image_2", pitch=0.01, height=1.65)
    assert ds[1].image.dtype == np.uint8 and ds[1].image.ndim == 2
    np.testing.assert_array_equal(ds[1].image, _texture(1))
    t = np.array([0.4, 0.02, 0.01])
    np.testing.assert_allclose(ds.T_reference_camera[:3, 3], -t, atol=1e-12)
    np.testing.assert_allclose(ds.gt_T_world_cam[:, :, :3], G[:4, :, :3], atol=1e-12)
    expected = G[:4, :, 3] - np.einsum("nij,j->ni", G[:4, :, :3] - np.eye(3), t)  # C = [I | -t]
    np.testing.assert_allclose(ds.gt_T_world_cam[:, :, 3], expected, atol=1e-12)
    assert np.abs(ds.gt_T_world_cam[3, :, 3] - G[3, :, 3]).max() > 5e-3  # the offset shows in the turn
    pipe = OdometryPipeline(ds, config_mod.load_config(None, {"device": "cpu"}))
    np.testing.assert_allclose(pipe.in_reference_camera(ds.gt_T_world_cam), G[:4], atol=1e-12)
    # the other sequences' camera-0 poses, as this camera's, through this camera's mounting
    T_vc = config_mod.T_vehicle_camera(ds.camera)
    as_this = (np.linalg.inv(ds.T_reference_camera) @ trajectory.to_homogeneous(G) @ ds.T_reference_camera)
    src = ds.lut_source(T_vc)
    np.testing.assert_allclose(src.motions, trajectory.kitti_to_vehicle_motions(as_this, T_vc), atol=1e-12)
    assert np.abs(src.motions - leave_one_out_lut_source(tmp_path, "00", T_vc).motions).max() > 5e-3
    fit = estimate_lateral(tmp_path / "poses", "00", ds.vehicle_from_reference(T_vc))
    assert (ds.camera.lever_arm, ds.camera.crab_angle) == fit[:2]
    # a disturbed run keeps the camera's place: its poses are still written as camera 0's
    disturbed = OdometryPipeline(ds, config_mod.load_config(None, {"device": "cpu", "disturb": {"drop_every": 2}}))
    kept = disturbed.dataset.source_index
    np.testing.assert_allclose(disturbed.in_reference_camera(disturbed.dataset.gt_T_world_cam), G[kept], atol=1e-12)
    # camera 0 of the same tree: no offset, its poses as they are
    ds0 = KittiDataset(root=tmp_path, sequence="00", pitch=0.01, height=1.65)
    assert ds0.T_reference_camera is None
    np.testing.assert_array_equal(ds0.gt_T_world_cam, G[:4])
    # a P0 with a translation of its own: the offsets are taken from it
    (seq / "calib.txt").write_text("P0: 150 0 80 30 0 150 20 0 0 0 1 0\nP2: 150 0 80 90 0 150 20 0 0 0 1 0\n")
    assert KittiDataset(root=tmp_path, sequence="00", pitch=0.01, height=1.65).T_reference_camera is None
    shifted = KittiDataset(root=tmp_path, sequence="00", camera="image_2", pitch=0.01, height=1.65)
    np.testing.assert_allclose(shifted.T_reference_camera[:3, 3], [-0.4, 0.0, 0.0], atol=1e-12)
    # a calibration that cannot place the camera (K alone, or no P2) is refused, not read as camera 0
    for calib in ("K: 150 0 80 0 150 20 0 0 1\n", "P0: 150 0 80 0 0 150 20 0 0 0 1 0\n"):
        (seq / "calib.txt").write_text(calib)
        with pytest.raises(CalibrationError, match="no P2 .* its pose in camera 0"):
            KittiDataset(root=tmp_path, sequence="00", camera="image_2", pitch=0.01, height=1.65)


def test_kitti_without_poses(tmp_path):
    """An unannotated tree (no poses/): no ground truth, 10 Hz times, KITTI's mounting pitch (warned: no
    other sequence to estimate it from; a level camera would scale every forward motion), and no LUT
    (warned)."""
    from egoga.datasets.kitti import KITTI_CRAB_ANGLE, KITTI_LEVER_ARM, KITTI_MOUNTING_PITCH

    _kitti_tree(tmp_path)
    with pytest.warns(UserWarning, match="mounting pitch 0.0187 rad"):
        ds = KittiDataset(root=tmp_path, sequence="00")
    assert len(ds) == 3 and ds.gt_T_world_cam is None
    assert ds.camera.pitch == KITTI_MOUNTING_PITCH and ds.pitch_source == "KITTI mounting default"
    assert (ds.camera.lever_arm, ds.camera.crab_angle) == (KITTI_LEVER_ARM, KITTI_CRAB_ANGLE)
    assert ds.lateral_source == "KITTI fit of 00-10"
    assert (ds.camera.fx, ds.camera.cx) == (150, 80)
    # the height does not need the tree: it comes from the package's records of the other sequences
    assert (ds.camera.height, ds.height_source) == kitti_height("00")
    assert ds.height_source == "egoga's runs on other sequences (01, 06, 07)"
    given = KittiDataset(root=tmp_path, sequence="00", pitch=0.01, height=1.7)  # given: no estimate, no warning
    assert given.camera.pitch == 0.01 and given.pitch_source == "given"
    assert given.camera.height == 1.7 and given.height_source == "given"
    np.testing.assert_allclose(ds.timestamps, [0.0, 0.1, 0.2])
    assert ds.lut_source(config_mod.T_vehicle_camera(ds.camera)) is None  # the pipeline falls back, warned


def _pose_file(path: Path, pitch: float, n: int = 20, step: float = 1.0) -> None:
    """A camera driving straight on a road it looks down at by `pitch`: each step moves it along
    (0, -sin pitch, cos pitch) of its own frame (KITTI camera axes: x right, y down, z forward)."""
    lines = []
    for k in range(n):
        t = k * step * np.array([0.0, -np.sin(pitch), np.cos(pitch)])
        lines.append(" ".join(f"{v:.9f}" for v in np.hstack([np.eye(3), t[:, None]]).ravel()))
    path.write_text("\n".join(lines) + "\n")


def test_estimate_pitch_is_the_other_sequences_direction_of_travel(tmp_path):
    """The median over the other pose files of the direction of travel in the camera frame; the
    sequence's own file never counts; None when no other file (or no step over min_step) is left."""
    poses = tmp_path / "poses"
    poses.mkdir()
    _pose_file(poses / "01.txt", 0.02)
    _pose_file(poses / "02.txt", 0.03, n=41)  # twice the steps of 01: the median is 02's
    _pose_file(poses / "05.txt", -0.5)  # the sequence's own, excluded below
    assert estimate_pitch(poses, "05") == pytest.approx(0.03, abs=1e-9)
    assert estimate_pitch(poses, "02") == pytest.approx(np.median([0.02] * 19 + [-0.5] * 19), abs=1e-9)
    assert estimate_pitch(poses, None) == pytest.approx(0.03, abs=1e-9)  # 40 of 78 steps
    assert estimate_pitch(tmp_path / "none", "01") is None  # no folder
    only = tmp_path / "only"
    only.mkdir()
    _pose_file(only / "01.txt", 0.02)
    assert estimate_pitch(only, "01") is None  # nothing but its own
    _pose_file(only / "03.txt", 0.02, step=0.1)  # every step under min_step (0.5 m): a standing car
    assert estimate_pitch(only, "01") is None


def _car_pose_file(path: Path, lever: float, crab: float, n: int = 60, seed: int = 0,
                   pitch: float = 0.019, dx: np.ndarray | None = None) -> np.ndarray:
    """KITTI camera poses of a car whose rear axle, `lever` metres behind the vehicle origin, drives
    along its axis turned by `crab` (the core's kinematic_dy), weaving through turns of +-3 deg a frame.
    Returns its (n - 1, 3) planar motions; `pitch` is the camera's mounting [rad]; `dx` its forward
    motions (default: drawn from 0.3-1.5 m a frame)."""
    from egoga import _core, trajectory

    rng = np.random.default_rng(seed)
    dx = rng.uniform(0.3, 1.5, n - 1) if dx is None else np.asarray(dx, dtype=float)
    th = np.radians(3.0) * np.sin(np.arange(n - 1) / 5.0)
    dy = np.array([_core.kinematic_dy(a, b, lever, crab) for a, b in zip(dx, th)])
    motions = np.column_stack([dx, dy, th])
    T_vc = trajectory.T_vehicle_camera(trajectory.level_mounting_rotation(pitch), 1.65)
    T = trajectory.vehicle_to_kitti(trajectory.compose_motions(motions), T_vc)
    path.write_text("\n".join(" ".join(f"{v:.12f}" for v in M.ravel()) for M in T) + "\n")
    return motions


def test_lateral_kinematics_are_fitted_on_the_other_sequences_poses(tmp_path):
    """fit_lateral recovers a car's lever arm and crab angle from its poses; estimate_lateral fits the
    other sequences' files only (leave-one-out, as the pitch), and falls back on KITTI's own fit when
    none is left or none holds a turn."""
    from egoga import trajectory
    from egoga.datasets.kitti import KITTI_CRAB_ANGLE, KITTI_LEVER_ARM, estimate_lateral, fit_lateral

    poses = tmp_path / "poses"
    poses.mkdir()
    _car_pose_file(poses / "01.txt", 1.2, 0.003)
    _car_pose_file(poses / "02.txt", 1.2, 0.003, seed=1)
    _car_pose_file(poses / "05.txt", -0.5, -0.01)  # the sequence's own, excluded below
    T_vc = trajectory.T_vehicle_camera(trajectory.level_mounting_rotation(0.019), 1.65)
    lever, crab, src = estimate_lateral(poses, "05", T_vc)
    assert (lever, crab) == (pytest.approx(1.2, abs=1e-6), pytest.approx(0.003, abs=1e-7))
    assert src == "other sequences' poses"
    _car_pose_file(poses / "02.txt", 0.6, 0.003, n=400, seed=1)  # a file rewritten is read again
    # 01's 59 pairs at 1.2 m with 02's 399 at 0.6 m fit 0.6798 m (measured; the file cached before the
    # rewrite would give 1.2 again, 02 alone 0.6): 5 mm is room for the platform's rounding only
    assert estimate_lateral(poses, "05", T_vc)[0] == pytest.approx(0.680, abs=0.005)
    _car_pose_file(poses / "02.txt", 1.2, 0.003, seed=1)
    both = estimate_lateral(poses, None, T_vc)  # all three files: between the two cars
    assert 0.0 < both[0] < 1.2 and -0.01 < both[1] < 0.003
    only = tmp_path / "only"
    only.mkdir()
    _car_pose_file(only / "01.txt", 1.2, 0.003)
    assert estimate_lateral(only, "01", T_vc) == (KITTI_LEVER_ARM, KITTI_CRAB_ANGLE, "KITTI fit of 00-10")
    _pose_file(only / "03.txt", 0.019)  # straight ahead only: nothing pins the lever arm
    assert estimate_lateral(only, "01", T_vc)[2] == "KITTI fit of 00-10"
    assert fit_lateral(np.zeros((5, 3))) is None  # too few pairs that move
    m = np.column_stack([np.ones(30), np.zeros(30), np.zeros(30)])
    assert fit_lateral(m) is None


def test_calibrate_lateral_command(tmp_path):
    """`egoga calibrate lateral POSES...` fits a vehicle's own drives (mounting pitch from their
    direction of travel unless given) and prints the calib.txt and config lines; bad input exits 2."""
    from typer.testing import CliRunner

    from egoga.cli import app

    a, b = tmp_path / "a.txt", tmp_path / "b.txt"
    _car_pose_file(a, 1.2, 0.003)
    _car_pose_file(b, 1.2, 0.003, seed=1)
    runner = CliRunner()
    res = runner.invoke(app, ["calibrate", "lateral", str(a), str(b), "--pitch", "0.019"])
    assert res.exit_code == 0, res.output
    assert "lever_arm: 1.200, crab_angle: 0.00300" in res.stdout and "lever_arm = 1.200" in res.stdout
    res = runner.invoke(app, ["calibrate", "lateral", str(a)])  # the pitch from the poses themselves
    assert res.exit_code == 0 and "mounting pitch" in res.stdout and "lever_arm: 1.200" in res.stdout
    straight = tmp_path / "straight.txt"
    _pose_file(straight, 0.019)
    res = runner.invoke(app, ["calibrate", "lateral", str(straight)])
    assert res.exit_code == 2 and "turns too little" in res.output
    res = runner.invoke(app, ["calibrate", "lateral", str(tmp_path / "missing.txt")])
    assert res.exit_code == 2 and "not found" in res.output


@pytest.mark.kitti
def test_kitti_lateral_kinematics_from_the_other_sequences(kitti_root):
    """On KITTI's ground truth the car's lateral motion follows its turn: leave-one-out lever arms of
    0.85-0.87 m and crab angles of 0.6-1.6 mrad, and KITTI_LEVER_ARM / KITTI_CRAB_ANGLE are the fit of
    all eleven files."""
    from egoga.datasets.kitti import KITTI_CRAB_ANGLE, KITTI_LEVER_ARM, estimate_lateral

    if len(list((kitti_root / "poses").glob("*.txt"))) < 11:
        pytest.skip("needs the poses of 00-10")
    ds = KittiDataset(root=kitti_root, sequence="07", max_frames=3)
    assert ds.lateral_source == "other sequences' poses"
    assert 0.8 < ds.camera.lever_arm < 0.9 and 0.0 < ds.camera.crab_angle < 0.002
    lever, crab, _ = estimate_lateral(kitti_root / "poses", None, config_mod.T_vehicle_camera(ds.camera))
    assert lever == pytest.approx(KITTI_LEVER_ARM, abs=0.002) and crab == pytest.approx(KITTI_CRAB_ANGLE, abs=1e-4)


def test_kitti_bad_other_pose_file_is_still_an_error(tmp_path):
    _kitti_tree(tmp_path)
    (tmp_path / "poses").mkdir()
    (tmp_path / "poses" / "01.txt").write_text("1 0 0 0 0 1 0 0 0 0 1\n")  # 11 numbers
    with pytest.raises(PosesError, match="expected 12 numbers") as ei:  # read for the lateral model first
        KittiDataset(root=tmp_path, sequence="00", pitch=0.0)
    assert ei.value.path == str(tmp_path / "poses" / "01.txt")


# -- synthetic -----------------------------------------------------------------------------------

def test_synthetic_is_deterministic():
    a, b = SyntheticDataset(frames=3), SyntheticDataset(frames=3)
    assert np.array_equal(a[1].image, b[1].image)
    assert not np.array_equal(a[1].image, SyntheticDataset(frames=3, seed=1)[1].image)
    assert not np.array_equal(a[0].image, a[1].image)  # the camera moves
    np.testing.assert_allclose(a.timestamps, [0.0, 0.1, 0.2])
    assert a.gt_vehicle_poses.shape == (3, 3) and np.array_equal(a.gt_vehicle_poses[0], [0, 0, 0])
    assert np.all((a.motions[:, 0] > 0.4) & (a.motions[:, 0] < 1.4))  # 4-14 m/s at 10 Hz


def test_synthetic_options():
    ds = SyntheticDataset(frames=10, max_frames=4, black_frames=[2])
    assert len(ds) == 4
    assert not ds[2].image.any() and ds[1].image.std() > 10
    with pytest.raises(IndexError):
        ds[4]
    with pytest.raises(ConfigError, match="no --root"):
        SyntheticDataset(root="/data")
    with pytest.raises(ConfigError, match="at least 2 frames"):
        SyntheticDataset(frames=1)
    with pytest.raises(ConfigError, match=r"motions must be \(3, 3\)"):  # too few for 4 frames
        SyntheticDataset(frames=4, motions=np.zeros((2, 3)))
    with pytest.raises(ConfigError, match="motions must be"):
        SyntheticDataset(frames=4, motions=np.zeros((3, 2)))
    with pytest.raises(ConfigError, match="timestamps must hold 4"):
        SyntheticDataset(frames=4, timestamps=[0.0, 0.1])
    src = ds.lut_source(np.eye(4))
    assert f"synthetic seed {ds.seed}" not in src.sources and len(src.sources) == 8


# -- replay --------------------------------------------------------------------------------------

def test_replay_drives_the_synthetic_road_along_a_pose_file(tmp_path):
    """The replay's car drives the pose file's planar motions at its timestamps (10 Hz without any);
    the lateral kinematics and the LUT come from the other pose files only; the frames are the
    synthetic road's, deterministic and moving."""
    from egoga.datasets import ReplayDataset

    poses = tmp_path / "poses"
    poses.mkdir()
    _car_pose_file(poses / "01.txt", 1.2, 0.003, pitch=0.02)  # the replay camera's mounting
    own = _car_pose_file(poses / "05.txt", 0.4, -0.002, n=40, seed=1, pitch=0.02)
    ds = open_dataset("replay", tmp_path, "05")
    assert isinstance(ds, ReplayDataset) and len(ds) == 40 and ds.sequence == "05"
    np.testing.assert_allclose(ds.motions, own, atol=1e-9)  # the file holds 12 decimals
    np.testing.assert_allclose(ds.timestamps, np.arange(40) * 0.1)
    assert ds.camera.lever_arm == pytest.approx(1.2, abs=1e-6)  # 01's car, not its own 0.4
    assert ds.camera.crab_angle == pytest.approx(0.003, abs=1e-7)
    assert ds.lateral_source == "other sequences' poses"
    src = ds.lut_source(config_mod.T_vehicle_camera(ds.camera))
    assert [Path(f).name for f in src.sources] == ["01.txt"] and len(src.motions) == 59
    assert np.array_equal(ds[3].image, open_dataset("replay", tmp_path, "05")[3].image)
    assert not np.array_equal(ds[3].image, ds[4].image) and ds[3].image.std() > 10
    assert len(open_dataset("replay", tmp_path, "05", max_frames=7)) == 7
    times = tmp_path / "times"
    times.mkdir()
    stamps = np.cumsum(np.r_[0.0, np.full(39, 0.1)]) + np.r_[np.zeros(20), np.full(20, 0.1)]  # one frame lost
    (times / "05.txt").write_text("".join(f"{t:.6f}\n" for t in stamps))
    np.testing.assert_allclose(open_dataset("replay", tmp_path, "05").timestamps, stamps - stamps[0], atol=1e-9)


def test_replay_alone_and_bad_input(tmp_path):
    """A pose file with no other beside it: KITTI's lateral fit and the synthetic LUT. A missing root,
    sequence or pose file, or timestamps that do not increase, are typed errors."""
    from egoga.datasets.kitti import KITTI_LEVER_ARM

    poses = tmp_path / "poses"
    poses.mkdir()
    _car_pose_file(poses / "05.txt", 0.4, -0.002, n=12)
    ds = open_dataset("replay", tmp_path, "05")
    assert ds.camera.lever_arm == KITTI_LEVER_ARM
    assert all(s.startswith("synthetic seed") for s in ds.lut_source(np.eye(4)).sources)
    with pytest.raises(ConfigError, match="needs --root"):
        open_dataset("replay", None, "05")
    with pytest.raises(ConfigError, match="needs --sequence"):
        open_dataset("replay", tmp_path, None)
    with pytest.raises(DataError, match="pose file not found"):
        open_dataset("replay", tmp_path, "07")
    times = tmp_path / "times"
    times.mkdir()
    (times / "05.txt").write_text("".join(f"{t:.6f}\n" for t in [0.0, 0.1, 0.1] + [0.2 + 0.1 * k for k in range(9)]))
    with pytest.raises(DataError, match="not after the previous one"):  # read_times' check
        open_dataset("replay", tmp_path, "05")


def test_a_replay_runs_through_the_pipeline(tmp_path):
    """30 frames of a replayed drive (8-12 m/s, weaving by +-3 deg a frame): the default estimates
    each pair's forward motion to a few centimetres (the synthetic road's own runs: 2-3 cm), and the
    lateral motion from the other pose file's kinematics."""
    from egoga.pipeline import OdometryPipeline

    poses = tmp_path / "poses"
    poses.mkdir()
    _car_pose_file(poses / "01.txt", 0.9, 0.001, n=120, seed=2)
    _car_pose_file(poses / "05.txt", 0.9, 0.001, n=30, dx=1.0 + 0.2 * np.sin(np.arange(29) / 6.0))
    ds = open_dataset("replay", tmp_path, "05")
    cfg = config_mod.load_config(None, {"device": "cpu"}, base=ds.config_defaults)
    result = OdometryPipeline(ds, cfg, out_dir=tmp_path / "out").run()
    e = result.summary["per_frame_error"]
    assert e["dx_mean_abs_m"] < 0.04 and e["dy_mean_abs_m"] < 0.005, e  # measured 0.017 and 0.0009
    assert (tmp_path / "out" / "05_poses_kitti.txt").is_file()


def _road_folder(tmp_path: Path, extra: str, n: int = 31) -> Path:
    """The synthetic road's first frames (camera pitch 0.02 rad) as a folder, calib.txt = K + `extra`."""
    from egoga.datasets.synthetic import DEFAULT_CAMERA as c

    root = tmp_path / f"road{len(list(tmp_path.iterdir()))}"
    root.mkdir()
    ds = SyntheticDataset(frames=n, seed=3)
    for i in range(n):
        Image.fromarray(ds[i].image).save(root / f"{i:04d}.png")
    (root / "calib.txt").write_text(f"K: {c.fx} 0 {c.cx} 0 {c.fy} {c.cy} 0 0 1\ncamera_height: 1.65\n{extra}")
    (root / "times.txt").write_text("".join(f"{t}\n" for t in ds.timestamps))
    return root


def test_a_road_folder_takes_its_pitch_from_its_frames_and_checks_a_given_one(tmp_path):
    """A road camera's pitch was the calibration's, else 0 (level) with no word; one in degrees or of the
    wrong sign ran on (the synthetic road at 0.35 rad for its 0.02: t_err 104 %). Without ``pitch:`` the
    frames' own direction of travel gives it (0.0211 for 0.02); a given pitch off the frames' by more than
    the KITTI check's 0.012 rad is named in a warning and kept; one that agrees passes quietly."""
    import warnings

    with pytest.warns(UserWarning, match=r"has no pitch: line: the frames' own direction of travel puts the camera at"):
        ds = FolderDataset(root=_road_folder(tmp_path, ""))
    assert ds.camera.pitch == pytest.approx(0.02, abs=0.003) and ds.pitch_source.startswith("the frames' direction")
    with pytest.warns(UserWarning, match=r"pitch 0\.35 rad, but the frames' own direction of travel puts the camera at "
                                         r"0\.02\d+ rad \(-0\.32\d+, 30 pairs\): check it"):
        ds = FolderDataset(root=_road_folder(tmp_path, "pitch: 0.35\n"))
    assert ds.camera.pitch == 0.35
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ds = FolderDataset(root=_road_folder(tmp_path, "pitch: 0.02\n"))
    assert ds.camera.pitch == 0.02 and ds.pitch_source.endswith("calib.txt")
    still = tmp_path / "still"
    still.mkdir()
    with pytest.warns(UserWarning, match=r"too few of the first frames move to measure it from: a level camera"):
        ds = FolderDataset(root=_folder(still, n=3))
    assert ds.camera.pitch == 0.0


def test_a_folder_without_a_camera_height_names_the_one_it_assumes(tmp_path):
    """Every motion scales with the camera's height, which one camera cannot see: 1.65 m taken with no word
    for a log whose calibration leaves it out. It is named in a warning, and in the summary's source."""
    with pytest.warns(UserWarning, match=r"has no camera_height: line: 1\.65 m is assumed, and every motion scales"):
        ds = FolderDataset(root=_folder(tmp_path, n=2))
    assert ds.height_source.startswith("default")
    root = _road_folder(tmp_path, "pitch: 0.02\n")
    assert FolderDataset(root=root).height_source == str(root / "calib.txt")



def test_a_folder_without_times_names_the_interval_it_assumes(tmp_path):
    """Without times.txt the frames are 1 / fps apart, 0.1 s by default, with no word: a 30 Hz log's speeds,
    speed gate and LUT scaling then read three times slow. The interval is named in a warning."""
    with pytest.warns(UserWarning, match=r"has no times\.txt: its frames are taken 0\.1 s apart \(fps 10\)"):
        ds = FolderDataset(root=_folder(tmp_path, n=2))
    np.testing.assert_array_equal(ds.timestamps, [0.0, 0.1])
