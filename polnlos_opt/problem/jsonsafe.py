"""JSON-ready values, the one policy of every JSON file and line the tool writes (light: no
scipy, so the command line can import it at start)."""

from __future__ import annotations

import math

import numpy as np


def json_safe(obj):
    """``obj`` with numpy values as Python values and non-finite floats as None (recursively
    through dicts, lists and tuples; keys as str): the record's status says why a number is
    missing."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


__all__ = ["json_safe"]
