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
