"""egoga: planar ego-motion (forward, lateral, yaw) by genetic search on a bird's-eye view.

The entry points are here too, each imported on first use (so ``import egoga`` stays light): ``Estimator`` (a
stream, one frame at a time: egoga.estimator), ``CameraSpec`` (a camera: egoga.datasets), ``OdometryPipeline`` (a
whole dataset: egoga.pipeline) and ``open_dataset`` (a dataset by name: egoga.datasets).
"""

from __future__ import annotations

import importlib

from egoga import errors
from egoga._core import built_with_cuda, cuda_device_count, has_cuda

__version__ = "0.1.0"

#: name -> the module that defines it
_LAZY = {"Estimator": "egoga.estimator", "CameraSpec": "egoga.datasets", "OdometryPipeline": "egoga.pipeline",
         "open_dataset": "egoga.datasets"}

__all__ = ["__version__", "built_with_cuda", "cuda_device_count", "errors", "has_cuda", *_LAZY]


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'egoga' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
