"""ProblemSpec (issue 30): one description of a problem for every entry point; its key is the
benchmark's cache key, its build the one path to a Problem."""

from __future__ import annotations

import numpy as np
import pytest

import forward
from polnlos_opt.bench import benchmark_from_dict, expand, load_benchmark
from polnlos_opt.problem.assemble import make_problem
from polnlos_opt.problem.spec import ProblemSpec
from polnlos_opt.solvers.weight_search import WeightSearch

#: the default benchmark's problem and LTM keys as recorded by every results.csv before
#: ProblemSpec (main at 1e07a19): a cache built then is found now
DEFAULT_KEYS = {"14ae6dd5fb0d87fd", "24b0d20605125af9", "4a6e3e727409c127", "52c4565d9ce3db31",
                "5fa7353744a2d7d2", "656f9978fb6dd25e", "6d94b2cf302b767f", "720cd46ff61877f5",
                "8de62e4107da41ba", "a73f6591d6fa34cc", "aa4d1303c30ee15b", "ab5f4a65a153840a",
                "afc6c7c03eda8750", "b0b28d37a8012486", "c26a1f8c66c37690", "c5f7cd0eaa8a39b8"}
DEFAULT_LTM_KEYS = {"10a40455683e0ce2", "19b24b1d641c9bfb", "1c0f2ea83995da1a",
                    "56d29fe2128b8d73", "6f7256867b3900b4", "c18bdb6c95118d33",
                    "f6df87aacdc3228b", "fe80da428a729846"}


def test_the_default_benchmarks_keys_are_unchanged():
    problems, _ = expand(load_benchmark("default"))
    assert set(problems) == DEFAULT_KEYS
    assert {p.ltm_key for p in problems.values()} == DEFAULT_LTM_KEYS
    assert all(p.spec.key() == k for k, p in problems.items())


def test_build_is_make_problem_and_equal_specs_share_a_key():
    spec = ProblemSpec("tiny", model="linear", noise=0.01, seed=3, weight=1e-5)
    p = spec.build()
    q = make_problem(forward.load_scene("tiny"), "linear", noise=0.01, seed=3, lam=1e-5)
    assert np.array_equal(p.A, q.A) and np.array_equal(p.y, q.y) and p.lam == q.lam
    assert p.meta["regulariser"] == "tikhonov" and p.meta["weight_rule"] == "number"
    # the same problem however the scene and defaults are spelled: one key
    same = ProblemSpec(forward.load_scene("tiny"), model="linear", noise=0.01, seed=3,
                       weight=1e-5, camera_noise=True)
    assert same.key() == spec.key() and spec.replace(seed=4).key() != spec.key()
    # a seed that changes nothing (no noise, no camera, dense) is not part of the key
    quiet = ProblemSpec("tiny", camera_noise=False, weight=1e-5)
    assert quiet.key() == quiet.replace(seed=7).key()
    assert ProblemSpec.from_dict(same.to_dict()).key() == same.key()


def test_a_rule_needs_the_search_and_a_bad_field_is_named():
    spec = ProblemSpec("tiny", model="intensity", noise=0.01, weight="l-curve",
                       weight_grid=(1e-6, 1e-4, 3))
    with pytest.raises(ValueError, match="search"):
        spec.build()
    p = spec.build(search=WeightSearch)
    assert p.meta["weight_rule"] == "l-curve" and p.meta["weight_rule_curve"]["solves"] == 3
    for bad, field in (({"noise": -1}, "noise"), ({"seed": 1.5}, "seed"),
                       ({"regulariser": "l1"}, "regulariser"), ({"data": "x"}, "data"),
                       ({"weight": "best"}, "weight"), ({"lam": 1e-7}, "lam"),
                       ({"weight_grid": (1e-3, 1e-5, 4)}, "weight_grid")):
        with pytest.raises(ValueError, match=field):
            ProblemSpec("tiny", **bad)


def test_a_benchmark_scene_takes_a_grid():
    bench = benchmark_from_dict({
        "name": "g", "backends": ["admm"],
        "grid": {"scenes": [{"scene": "tiny", "label": "tiny-4", "grid": 4}], "models": ["linear"],
                 "images": ["smiley"], "black_levels": [0.0], "noise_levels": [0.01],
                 "lams": [1e-4], "constraints": ["exact"], "seeds": [0]}})
    (ps,) = expand(bench)[0].values()
    scene = ps.spec.resolved_scene
    assert (scene.monitor.rows, scene.camera.patches) == (4, (6, 6))
    assert ps.scene_hash == scene.content_hash() and ps.spec.grid == 4
    assert ps.spec.build().n == 4 * 4 * 3
