"""Shared test fixtures."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

#: Default location of the shared KITTI data: ../shared/data/kitti next to the repository.
DEFAULT_KITTI_ROOT = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "kitti"


def kitti_root_path() -> Path:
    """The KITTI data folder: ``$EGOGA_KITTI_ROOT`` if set, else ../shared/data/kitti."""
    env = os.environ.get("EGOGA_KITTI_ROOT")
    return Path(env) if env else DEFAULT_KITTI_ROOT


@pytest.fixture(scope="session")
def kitti_root() -> Path:
    """Root of the KITTI odometry data (poses/, times/, sequences/); skips the test when absent."""
    root = kitti_root_path()
    if not (root / "poses").is_dir():
        pytest.skip(f"KITTI data not found at {root}; set EGOGA_KITTI_ROOT")
    return root


def load_benchmark(name: str):
    """The module benchmarks/<name>.py, for the tests that run a benchmark's functions."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "benchmarks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def block_ahead(ds, whole=None):
    """KITTI 06 (``ds``, or its first frames) with a block of 06's own road texture (from the middle frame of
    ``whole``, default ``ds``) standing in every frame where a car's rear would, 10 m ahead: on the BEV it
    holds still and pulls the search to zero motion, so the pair's road distance from the image (the prior's
    distance, which the speed gate measures the search against) decides each pair's length."""
    from egoga.datasets.base import Dataset, Frame

    whole = ds if whole is None else whole
    rows, cols = slice(190, 291), slice(548, 678)
    block = whole[len(whole) // 2].image[rows, cols].copy()

    class Ahead(Dataset):
        name, sequence, camera = "kitti", "06", ds.camera
        timestamps, gt_T_world_cam = ds.timestamps, ds.gt_T_world_cam

        def __len__(self):
            return len(ds)

        def __getitem__(self, i):
            img = ds[i].image.copy()
            img[rows, cols] = block
            return Frame(image=img, timestamp=float(ds.timestamps[i]))

        def lut_source(self, T_vehicle_camera):
            return ds.lut_source(T_vehicle_camera)

    return Ahead()


def one_line_error(res, *fragments: str) -> str:
    """A CLI result that failed as bad input does: exit code 2 and one line on stderr, ``error: ...``, holding
    each of ``fragments`` (no traceback); returns the line."""
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr  # one line, no traceback
    for f in fragments:
        assert f in lines[0], lines[0]
    return lines[0]
