"""JSON output shared by the command-line modules."""

from __future__ import annotations

import numpy as np


def json_default(o):
    """``json.dumps`` fallback: numpy scalars and arrays as Python values, anything else as str."""
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)
