"""Scene validation, model selection, structure report and the CLI's error behaviour."""

import json
import subprocess
import sys

import numpy as np
import pytest

import forward
from forward.report import structure_report
from forward.select import select_model



def tiny_toml():
    from forward.scene import SCENE_DIR
    return (SCENE_DIR / "tiny.toml").read_text()


#: "section.key" set to a bad value; the error names that path (or the third item)
INVALID_FIELDS = [("monitor.rows", "-3"), ("monitor.pixel_pitch", "-0.01"), ("wall.m", "0.0"),
                  ("wall.n", "1.0"), ("wall.gamma_s", "1.5"),
                  ("monitor.center", "[0.0, 0.0, -0.5]"),
                  ("camera.position", "[0.5, 0.0, -1.0]"), ("camera.look_at", "[0.5, 0.0, 2.0]"),
                  ("monitor.rows", '"eight"'), ("wall.eps_d", '"high"'),
                  ("monitor.colour", "1", "monitor"), ("camera.patches", "[12]"),
                  ("monitor.black_level", "1.0")]


@pytest.mark.parametrize("case", INVALID_FIELDS, ids=lambda c: f"{c[0]}={c[1]}")
def test_invalid_scene_field_named(tmp_path, case):
    field, value, *named = case
    section, key = field.split(".")
    field = named[0] if named else field
    text = tiny_toml()
    lines, out, in_sec, done = text.splitlines(), [], None, False
    for line in lines:
        if line.startswith("["):
            if in_sec == section and not done:
                out.append(f"{key} = {value}")
                done = True
            in_sec = line.strip("[]")
        if in_sec == section and line.split("=")[0].strip() == key:
            out.append(f"{key} = {value}")
            done = True
            continue
        out.append(line)
    if not done:
        out.append(f"[{section}]" if in_sec != section else "")
        out.append(f"{key} = {value}")
    path = tmp_path / "bad.toml"
    path.write_text("\n".join(out) + "\n")
    with pytest.raises(forward.SceneError, match=field.replace(".", r"\.")):
        forward.load_scene(path)


def test_unknown_top_level_key_and_bad_toml(tmp_path):
    p = tmp_path / "x.toml"
    p.write_text(tiny_toml() + "\nfoo = 1\n")
    with pytest.raises(forward.SceneError, match="unknown key"):
        forward.load_scene(p)
    p.write_text("[wall\nm = ")
    with pytest.raises(forward.SceneError, match="not valid TOML"):
        forward.load_scene(p)


def test_camera_intrinsics_that_see_nothing():
    s = forward.load_scene("tiny")
    with pytest.raises(forward.SceneError, match="camera.intrinsics"):
        s.with_changes(camera={"intrinsics": (800.0, 800.0, -5000.0, -5000.0, 640.0, 480.0)})
    ok = s.with_changes(camera={"intrinsics": (800.0, 800.0, 320.0, 240.0, 640.0, 480.0)})
    assert ok.camera.intrinsics[0] == 800.0


def test_model_selection_smallest_adequate():
    s = forward.load_scene("tiny")
    assert select_model(s).model == "linear"
    assert "s3 dropped" in " ".join(select_model(s).reasons)
    assert select_model(s.with_changes(monitor={"polarisation_known": True})).model == "known-angle"
    assert select_model(s.with_changes(camera={"polariser": "none"})).model == "intensity"
    assert select_model(s.with_changes(camera={"polariser": "full"})).model == "full"
    over = select_model(s, "full")
    assert any("over-modelled" in w for w in over.warnings)
    assert not select_model(s).ambient and not select_model(s).occluder
    amb = select_model(s.with_changes(ambient={"intensity": 0.1}))
    assert amb.ambient


def test_structure_report_thesis_claim_definitions():
    """Full 4x4 blocks are 10/16 = 62.5% nonzero (the thesis's '63%'); s3 unobservable."""
    s = forward.load_scene("tiny")
    full = structure_report(forward.build_ltm(s, "full"))
    assert full["nonzero_fraction"] == pytest.approx(10 / 16)
    assert full["unobservable_components"] == ["s3"]
    img = np.zeros((8, 8))
    img[:4] = 1.0
    x = forward.true_unknowns(s, img, "intensity")
    rep = structure_report(forward.build_ltm(s, "intensity"), x)
    assert rep["active_nonzero_fraction"] == pytest.approx(0.5)
    x07 = forward.true_unknowns(s, 0.07 + 0.93 * img, "intensity")
    assert structure_report(forward.build_ltm(s, "intensity"), x07)["active_nonzero_fraction"] == 1.0
    assert rep["effective_rank"]["0.001"] < rep["effective_rank"]["1e-12"]


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "polnlos_opt.cli", *args], capture_output=True,
                          text=True, timeout=300)


def test_cli_ltm_json():
    r = run_cli("ltm", "--scene", "tiny", "--model", "full", "--json")
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    for key in ("shape", "nonzero_fraction", "block_nonzero_fraction", "effective_rank",
                "condition_number", "build_seconds"):
        assert key in rep
    assert rep["shape"] == [576, 256]


def test_cli_bad_input_exits_nonzero_without_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[wall]\nn = 0.5\n")
    for args in (["ltm", "--scene", str(bad)], ["ltm", "--scene", "nosuchscene"],
                 ["solve", "--problem", str(tmp_path / "none.npz")],
                 ["solve", "--scene", "tiny", "--lam", "-1"],
                 ["solve", "--scene", "tiny", "--backend", "nosuch"]):
        r = run_cli(*args)
        assert r.returncode != 0
        assert "Traceback" not in r.stderr
        assert r.stderr.startswith("error:")


def test_cli_solve_writes_outputs(tmp_path):
    r = run_cli("solve", "--scene", "tiny", "--backend", "clarabel", "--noise", "0.01", "--json",
                "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    for key in ("status", "objective", "relative_gap", "max_violation", "relative_error", "psnr",
                "iterations", "build_seconds", "solve_seconds"):
        assert key in out
    assert out["status"] == "optimal" and out["verified"] and out["verdict"] == "success"
    # the reference stops at a tenth of the tier (mid: 1e-7), within its own stated budget
    assert out["reference"]["certified_gap"] <= 1e-7
    assert out["reference"]["seconds"] <= out["reference"]["time_limit"]
    # the answer may be the reference itself: its gap is 0 up to rounding
    assert -1e-12 <= out["relative_gap"] <= out["certified_gap"] + 1e-12 and out["tier"] == "mid"
    x = np.load(tmp_path / "x.npy")
    assert x.shape == (192,)
    assert (tmp_path / "reconstruction.png").stat().st_size > 0


def test_intensity_model_of_a_polarised_monitor_is_reported_under_modelled():
    scene = forward.load_scene("tiny")
    warn = " ".join(select_model(scene, "intensity").warnings)
    assert "under-modelled" in warn and "M01 s1 + M02 s2" in warn
    flat = scene.with_changes(monitor={"polarisation_degree": 0.0})
    assert not any("under-modelled" in w for w in select_model(flat, "intensity").warnings)


def test_known_polarisation_without_polariser_keeps_one_unknown_and_the_polarised_share():
    scene = forward.load_scene("tiny").with_changes(camera={"polariser": "none"},
                                                    monitor={"polarisation_known": True})
    choice = select_model(scene)
    assert choice.model == "known-angle" and (choice.n_in, choice.n_out) == (1, 1)


def test_cli_solve_says_when_a_claimed_optimum_fails_the_check():
    """admm stopped at its own certified gap 1e-2 claims an optimum (30 iterations); the
    high tier's independent check refutes it. (Before, --max-iter 20 stopped it at max_iter,
    so the claimed-optimum branch of this test never ran.)"""
    args = ("solve", "--backend", "admm", "--tol", "1e-2", "--max-iter", "2000", "--tier",
            "high", "--lam", "1e-5")
    r = run_cli(*args, "--json")
    out = json.loads(r.stdout)
    assert r.returncode == 1 and not out["verified"] and out["status"] == "optimal"
    assert "claims an optimum but the independent check fails" in out["verdict_reason"]
    assert 1e-9 < out["relative_gap"] <= 1e-2
    text = run_cli(*args)
    assert text.returncode == 1 and "NOT verified: the solver claims an optimum" in text.stdout


def test_cli_solve_default_is_small_and_noisy():
    from polnlos_opt.cli.main import build_parser

    from polnlos_opt.cli.problem_args import spec_of_args

    args = build_parser().parse_args(["solve"])
    spec = spec_of_args(args, "solve")
    assert spec.scene == "tiny" and spec.noise > 0 and args.tier == "mid"
    assert "exit status: 0 verified" in build_parser()._subparsers._group_actions[0] \
        .choices["solve"].format_help()
