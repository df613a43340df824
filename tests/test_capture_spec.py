"""A real capture as a ProblemSpec data path (data "capture"): the same problem as the
periscopy pipeline's, from the spec, ``polnlos solve --capture`` and a benchmark scene entry;
on the small simulated capture of the real format (tests/test_periscopy_cli.py), seconds."""

from __future__ import annotations

import json

import numpy as np
import pytest

import forward
from forward.periscopy import read_capture
from polnlos_opt.bench.entries import BenchmarkError, scene_entry
from polnlos_opt.cli.main import main
from polnlos_opt.problem import ProblemError
from polnlos_opt.problem.capture import capture_problem, capture_system
from polnlos_opt.problem.spec import ProblemSpec

from test_periscopy_cli import capture_file  # noqa: F401 (the fixture)

TINY = "periscopy-chair-tiny"  #: the built-in scene of the small capture's grids


def test_spec_problem_is_the_pipelines_problem(capture_file):  # noqa: F811
    spec = ProblemSpec(scene=TINY, capture=str(capture_file), channel="g",
                       regulariser="tikhonov", weight=1e-3)
    p = spec.build()
    direct = capture_problem(capture_system(read_capture(capture_file),
                                            scene=forward.load_scene(TINY)), 1, lam=1e-3)
    assert (p.m, p.n) == (192, 192) and p.meta["data"] == "capture" and p.meta["channel"] == "g"
    x = np.random.default_rng(0).random(p.n) * p.I_max / 4
    assert p.objective(x) == pytest.approx(direct.objective(x), rel=1e-12)
    assert p.ls_offset > 0 and np.array_equal(p.I_max, direct.I_max)
    assert spec.data_id().startswith("capture/") and spec.data_id().endswith("/g")
    assert spec.key() != spec.replace(channel="r").key()
    own = ProblemSpec(scene=None, capture=str(capture_file), channel="g",
                      regulariser="tikhonov", weight=1e-3)
    assert own.resolved_scene.monitor.rows == 12 and own.build().n == 192


@pytest.mark.parametrize("fields, name", [
    ({"noise": 0.01}, "noise"), ({"camera_noise": True}, "camera_noise"),
    ({"channel": "x"}, "channel"), ({"data": "capture", "capture": None}, "capture"),
])
def test_spec_refuses_what_a_capture_cannot_be(capture_file, fields, name):  # noqa: F811
    with pytest.raises(ProblemError, match=name):
        ProblemSpec(**{"scene": TINY, "capture": str(capture_file), **fields})


def test_a_scene_of_other_grids_is_named(capture_file):  # noqa: F811
    with pytest.raises(ProblemError, match="monitor.rows"):
        ProblemSpec(scene="periscopy-chair", capture=str(capture_file)).build()


def test_solve_inverts_the_capture_verified(capture_file, capsys):  # noqa: F811
    code = main(["solve", "--scene", TINY, "--capture", str(capture_file), "--channel", "b",
                 "--regulariser", "tikhonov", "--weight", "1e-3", "--backend", "admm",
                 "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["verified"] is True, out
    assert out["data"] == "capture" and out["n_unknowns"] == 192


def test_solve_names_a_missing_capture(tmp_path, capsys):
    code = main(["solve", "--scene", TINY, "--capture", str(tmp_path / "none.mat")])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("error:") and "none.mat" in err
    assert err.count("\n") == 1


def test_benchmark_scene_entry_with_a_capture(capture_file, tmp_path):  # noqa: F811
    sc = scene_entry({"scene": TINY, "capture": str(capture_file), "channel": "g"}, 0, tmp_path)
    assert sc.capture == str(capture_file.resolve()) and sc.channel == "g"
    with pytest.raises(BenchmarkError, match="no such file"):
        scene_entry({"scene": TINY, "capture": "none.mat"}, 0, tmp_path)
    with pytest.raises(BenchmarkError, match="channel"):
        scene_entry({"scene": TINY, "capture": str(capture_file), "channel": "x"}, 0, tmp_path)
    with pytest.raises(BenchmarkError, match="only a capture"):
        scene_entry({"scene": TINY, "channel": "g"}, 0, tmp_path)
