"""Physics of polarised non-line-of-sight imaging: scene, shader, LTMs and measurements.

Knows nothing of solvers; ``polnlos_opt`` builds on it, never the other way round. Names are
loaded on first use (the LTM kernel compiles with numba), so ``import forward`` is cheap.
"""

from .lazy import lazy_getattr

#: public name -> submodule that defines it
_EXPORTS = {
    "LTM": "ltm", "build_ltm": "ltm", "estimate_memory": "ltm", "model_shape": "ltm",
    "true_unknowns": "ltm",
    "MODELS": "models", "FRAMES": "models",
    "Scene": "scene", "SceneError": "scene", "builtin_scenes": "scene_toml", "load_scene": "scene_toml",
    "scene_from_dict": "scene_toml", "validate_scene": "scene",
    "SimulatedData": "simulate", "simulate_data": "simulate",
    "CompressedLTM": "compress", "compress_ltm": "compress",
}

__all__ = sorted(_EXPORTS)


__getattr__ = lazy_getattr(__name__, _EXPORTS)


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))
