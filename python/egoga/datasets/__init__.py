"""Datasets, registered by name. A dataset is a length plus ``__getitem__`` with optional ground truth."""

from __future__ import annotations

import difflib
import inspect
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
    """Open dataset ``name`` (one of :data:`DATASETS`) with its constructor's keyword ``options``; one it
    does not take is a ConfigError naming it and listing those it takes."""
    try:
        factory = DATASETS[name]
    except KeyError:
        raise ConfigError(f"unknown dataset {name!r}; choose one of {', '.join(sorted(DATASETS))}") from None
    params = inspect.signature(factory).parameters
    if not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        known = sorted(k for k, p in params.items() if k not in ("root", "sequence")
                       and p.kind in (inspect.Parameter.KEYWORD_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD))
        for key in options:
            if key not in known:
                close = difflib.get_close_matches(key, known, n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise ConfigError(f"dataset {name!r} has no option {key!r}{hint}; its options: {', '.join(known)}")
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
