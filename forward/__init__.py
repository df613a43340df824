"""Physics of polarised non-line-of-sight imaging: scene, shader, LTMs and measurements.

Knows nothing of solvers; ``polnlos_opt`` builds on it, never the other way round.
"""

from .ltm import LTM, MODELS, build_ltm, estimate_memory, model_shape, reduction_matrix, true_unknowns
from .scene import Scene, SceneError, builtin_scenes, load_scene, scene_from_dict, validate_scene

__all__ = ["LTM", "MODELS", "Scene", "SceneError", "build_ltm", "builtin_scenes", "estimate_memory",
           "load_scene", "model_shape", "reduction_matrix", "scene_from_dict", "true_unknowns",
           "validate_scene"]
