"""Physics of polarised non-line-of-sight imaging: scene, shader, LTMs and measurements.

Knows nothing of solvers; ``polnlos_opt`` builds on it, never the other way round. Names are
loaded on first use (the LTM kernel compiles with numba), so ``import forward`` is cheap.
"""

from importlib import import_module

#: public name -> submodule that defines it
_EXPORTS = {
    "LTM": "ltm", "build_ltm": "ltm", "estimate_memory": "ltm", "model_shape": "ltm",
    "reduction_matrix": "ltm", "true_unknowns": "ltm",
    "MODELS": "models", "FRAMES": "models",
    "Scene": "scene", "SceneError": "scene", "builtin_scenes": "scene", "load_scene": "scene",
    "scene_from_dict": "scene", "validate_scene": "scene",
    "SimulatedData": "simulate", "simulate_data": "simulate",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'forward' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))
