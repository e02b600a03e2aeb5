"""Datasets, registered by name. A dataset is a length plus ``__getitem__`` with optional ground truth."""

from __future__ import annotations

from collections.abc import Callable

from egoga.datasets.base import CameraSpec, Dataset, Frame, LutSource
from egoga.datasets.folder import FolderDataset
from egoga.datasets.indoor import IndoorDataset
from egoga.datasets.kitti import KittiDataset
from egoga.datasets.replay import ReplayDataset
from egoga.datasets.synthetic import SyntheticDataset
from egoga.errors import ConfigError

#: name -> constructor taking (root, sequence, **options)
DATASETS: dict[str, Callable[..., Dataset]] = {
    "kitti": KittiDataset,
    "folder": FolderDataset,
    "synthetic": SyntheticDataset,
    "indoor": IndoorDataset,
    "replay": ReplayDataset,
}


def open_dataset(name: str, root=None, sequence: str | None = None, **options) -> Dataset:
    """Open dataset ``name`` (one of :data:`DATASETS`)."""
    try:
        factory = DATASETS[name]
    except KeyError:
        raise ConfigError(f"unknown dataset {name!r}; choose one of {', '.join(sorted(DATASETS))}") from None
    return factory(root=root, sequence=sequence, **options)


__all__ = [
    "DATASETS",
    "CameraSpec",
    "Dataset",
    "FolderDataset",
    "Frame",
    "IndoorDataset",
    "KittiDataset",
    "LutSource",
    "ReplayDataset",
    "SyntheticDataset",
    "open_dataset",
]
