"""egoga: planar ego-motion (forward, lateral, yaw) by genetic search on a bird's-eye view."""

from __future__ import annotations

from egoga import errors
from egoga._core import built_with_cuda, cuda_device_count, has_cuda

__version__ = "0.1.0"

__all__ = ["__version__", "built_with_cuda", "cuda_device_count", "errors", "has_cuda"]
