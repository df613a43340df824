"""Every built-in scene loads, builds, simulates honest data and reconstructs at tiny size; the
old data path reproduces the old numbers when asked for."""

import numpy as np
import pytest

import forward
from forward.images import make_image
from polnlos_opt import backends
from polnlos_opt.problem.assemble import make_problem

TINY = [n for n in forward.builtin_scenes() if n.endswith("-tiny")] + ["tiny"]


def test_every_full_size_scene_has_a_tiny_twin_and_a_description():
    names = set(forward.builtin_scenes())
    for n in names - set(TINY) - {"thesis"}:
        assert f"{n}-tiny" in names, n
    for n in names:
        assert len(forward.load_scene(n).description) > 40, n


@pytest.mark.parametrize("name", TINY)
def test_tiny_scene_reconstructs(name):
    scene = forward.load_scene(name)
    p = make_problem(scene, noise=1e-3, seed=0, lam=1e-5)
    assert p.meta["data"] == "physics" and p.meta["model_mismatch"] > 0
    res = backends.run(p, "admm", backends.SolverOptions(tol=1e-6, time_limit=30))
    assert res.status == "optimal", res.message
    err = p.relative_error(res.x)
    assert np.isfinite(err) and 0 < err < 1


def test_old_data_path_reproduces_the_old_numbers():
    """Before physics data, y was A x_true plus seeded Gaussian noise of 0.01 * max s0."""
    scene = forward.load_scene("tiny")
    p = make_problem(scene, "linear", noise=0.01, seed=3, camera_noise=False, data="model")
    ltm = forward.build_ltm(scene, "linear")
    mo = scene.monitor
    x = forward.true_unknowns(scene, make_image("smiley", mo.rows, mo.cols), "linear")
    y_clean = ltm.dense() @ x
    rng = np.random.default_rng(3)
    y_old = y_clean + rng.normal(0.0, 0.01 * y_clean[0::3].max(), y_clean.shape)
    np.testing.assert_array_equal(p.y, y_old)
