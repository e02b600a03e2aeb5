"""Typed errors of egoga. The C++ core's exceptions arrive as these classes too.

The CLI turns any :class:`EgogaError` into one line on stderr and a non-zero exit code; library
code only raises.
"""

from __future__ import annotations


class EgogaError(Exception):
    """Base class of every error egoga reports."""


class ConfigError(EgogaError, ValueError):
    """An option is missing, out of range or inconsistent."""


class DataError(EgogaError):
    """An input file or folder is missing, unreadable or malformed.

    ``path`` names the file (or folder) at fault.
    """

    def __init__(self, path, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class FrameError(DataError):
    """A frame is missing, unreadable or of another size than the camera's."""

    def __init__(self, path, problem: str | None = None):
        if problem is None:  # raised by the core with a message only
            path, problem = "<frame>", str(path)
        super().__init__(path, problem)


class CalibrationError(DataError):
    """A calibration file is missing or malformed, or its intrinsics are unusable."""


class PosesError(DataError):
    """A ground-truth pose or timestamp file is missing, malformed or too short."""


class BackendError(EgogaError, RuntimeError):
    """A compute backend failed or is unavailable (CUDA errors carry the CUDA message)."""


class UsageError(EgogaError, RuntimeError):
    """An object used against its contract: one estimator (``_core.Odometry``) entered from two threads
    at once. Use one estimator per thread, per camera stream."""
