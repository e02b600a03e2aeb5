"""Plain Python values out of numpy's: what a config or a calibration holds is written as JSON and handed
to the C++ structs, which take Python's int, float and bool."""

from __future__ import annotations

from typing import Any

import numpy as np


def plain(value: Any) -> Any:
    """``value`` with every numpy scalar the Python int, float or bool it holds (``np.bool_`` a bool, which
    a number field refuses as it does True) and every numpy array a list of them, through lists, tuples
    (kept tuples) and dicts (copied). A float narrower than 64 bits reads as the shortest decimal that
    rounds to it: ``np.float32(0.02)`` is 0.02, not 0.019999999552965164."""
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [plain(v) for v in value]
    if isinstance(value, tuple):
        return tuple(plain(v) for v in value)
    if isinstance(value, np.ndarray):
        return plain(value.tolist())  # 0-d: the scalar
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(str(value)) if value.dtype.itemsize < 8 else float(value)
    if isinstance(value, np.str_):
        return str(value)
    return value
