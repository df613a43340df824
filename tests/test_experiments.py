"""Smoke runs of the thesis-finding experiments on the tiny scene (tables and figures written)."""

import csv
import importlib
import sys
from pathlib import Path

import pytest

EXP = Path(__file__).resolve().parent.parent / "experiments"


@pytest.fixture(autouse=True)
def experiments_on_path(monkeypatch):
    monkeypatch.syspath_prepend(str(EXP))


def read(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def run(name, tmp_path, *extra):
    mod = importlib.import_module(name)
    assert mod.main(["--quick", "--out", str(tmp_path), *extra]) == 0


def test_finding1(tmp_path):
    run("finding1_black_level", tmp_path)
    rows = read(tmp_path / "finding1_structure.csv")
    full = [r for r in rows if r["model"] == "full"]
    # 10 of 16 Mueller entries are structurally nonzero (62.5%); on the glossy wall the narrow
    # specular lobe leaves more zeros (the polarised rows see only the lobe)
    assert all(0 < float(r["nonzero_fraction"]) <= 0.625 + 1e-12 for r in full)
    inten = {float(r["black_level"]): float(r["active_nonzero_fraction"]) for r in rows
             if r["model"] == "intensity"}
    assert inten[0.07] == 1.0 and inten[0.0] < 1.0
    solved = read(tmp_path / "finding1_black_level.csv")
    assert {r["statuses"] for r in solved} == {"optimal"}
    assert {r["pipeline"] for r in solved} == {"polarised", "known-angle", "intensity",
                                               "intensity-known-angle"}
    assert all(float(r["err_min"]) <= float(r["err_mean"]) <= float(r["err_max"])
               for r in solved)
    assert (tmp_path / "finding1_black_level.png").stat().st_size > 0


def test_finding3(tmp_path):
    run("finding3_tikhonov", tmp_path)
    rows = read(tmp_path / "finding3_tikhonov.csv")
    lit = {(r["model"], r["gamma"], float(r["lam"])): float(r["lit_brightness_ratio"]) for r in rows}
    # a heavier Tikhonov weight darkens the lit pixels
    assert lit[("intensity", "s0", 1e-3)] < lit[("intensity", "s0", 1e-6)]


def test_finding2_and_frames(tmp_path):
    run("finding2_colour", tmp_path)
    rows = read(tmp_path / "finding2_colour.csv")
    assert {r["channel"] for r in rows} == {"R", "G", "B"}
    run("frames_shortcut", tmp_path)
    rows = {r["entry"]: r for r in read(tmp_path / "frames_shortcut.csv")}
    diff = {k: float(r["shortcut"]) for k, r in rows.items()}
    assert diff["M[0,1]"] == pytest.approx(1.0)  # the shortcut doubles the specular s0 <- s1 term
    assert 0 < diff["whole LTM"] < 1
    # s0 rows do not see the output frame: the frame part leaves them exact, the doubling not
    for j in range(3):
        assert float(rows[f"M[0,{j}]"]["frame_part"]) == pytest.approx(0.0, abs=1e-12)
        assert float(rows[f"M[0,{j}]"]["factor2_part"]) == pytest.approx(diff[f"M[0,{j}]"])
    recon = read(tmp_path / "frames_shortcut_recon.csv")
    assert len(recon) == 3 and all(r["statuses"] == "optimal" for r in recon)


def test_scene_library(tmp_path):
    run("scene_library", tmp_path)
    rows = read(tmp_path / "scene_library.csv")
    scenes = {r["scene"] for r in rows}
    assert scenes == {"tiny", "glossy-close-tiny", "occluder-tiny"}
    for r in rows:
        assert r["statuses"] == "optimal" and int(r["n_ok"]) == 2
        assert 0 < float(r["err_min"]) <= float(r["err_mean"]) <= float(r["err_max"])
        assert float(r["model_mismatch"]) > 0  # honest data: never the inverting model's own
    inten = {r["scene"]: float(r["model_mismatch"]) for r in rows if r["pipeline"] == "intensity"}
    polar = {r["scene"]: float(r["model_mismatch"]) for r in rows if r["pipeline"] == "polarised"}
    assert all(inten[s] > polar[s] for s in scenes)  # M01 s1 + M02 s2 missing from M00 alone
    assert (tmp_path / "scene_library.png").stat().st_size > 0


def test_scene_sweep(tmp_path):
    run("scene_sweep", tmp_path)
    rows = read(tmp_path / "scene_sweep.csv")
    assert {r["parameter"] for r in rows} == {"wall.m", "wall.gamma_s"}
    assert {r["pipeline"] for r in rows} == {"polarised", "intensity", "intensity-known-angle"}
    assert all(int(r["n_ok"]) == 1 for r in rows)
    assert (tmp_path / "scene_sweep.png").stat().st_size > 0


def test_cli_startup_benchmark(tmp_path):
    run("bench_cli_startup", tmp_path)
    rows = {r["command"]: float(r["median_seconds"]) for r in read(tmp_path / "bench_cli_startup.csv")}
    assert set(rows) == {"python -c pass", "python -c 'import numpy'", "polnlos --help"}
    assert all(v > 0 for v in rows.values())


def test_scene_tables(tmp_path):
    run("scene_tables", tmp_path)
    rows = read(tmp_path / "scene_tables.csv")
    assert {r["regulariser"] for r in rows} == {"tikhonov", "tv"}
    assert {r["statuses"] for r in rows} == {"optimal"}
    pol = [r for r in rows if r["pipeline"] == "polarised"]
    assert pol and all(0 <= float(r["on_cone_fraction"]) <= 1 for r in pol)
    assert all(float(r["s12_error"]) > 0 for r in pol)
    md = (tmp_path / "scene_tables.md").read_text()
    assert "Tanaka" in md and "glossy-close-tiny+card" in md


def test_failure_maps(tmp_path):
    run("failure_maps", tmp_path)
    rows = read(tmp_path / "failure_maps.csv")
    mod = importlib.import_module("failure_maps")
    assert {r["backend"] for r in rows} == set(mod.BACKENDS)
    assert {r["mode"] for r in rows} <= set(mod.MODES)
    # emcee refuses a problem of hundreds of unknowns up front; the certified admm is solved
    assert {r["mode"] for r in rows if r["backend"] == "emcee"} == {"refused"}
    assert all(r["mode"] in ("ok", "amplifies noise", "model error") for r in rows
               if r["backend"] == "admm")
    assert (tmp_path / "failure_maps.png").stat().st_size > 0


def test_failure_mode_rules():
    mod = importlib.import_module("failure_maps")
    ok = {"gap": 1e-9, "max_violation": 0.0, "error": 0.2, "objective_ratio": 1.0}
    assert mod.failure_mode("optimal", ok, ref_low_err=0.2, true_low_err=0.2)[0] == "ok"
    assert mod.failure_mode("time_limit", dict(ok, gap=1e-3), ref_low_err=0.2,
                            true_low_err=0.2)[0] == "times out"
    assert mod.failure_mode("optimal", dict(ok, gap=1e-3), ref_low_err=0.2,
                            true_low_err=0.2)[0] == "stalls"
    assert mod.failure_mode("optimal", dict(ok, max_violation=1e-3), ref_low_err=0.2,
                            true_low_err=0.2)[0] == "violates"
    far = dict(ok, gap=49.0, objective_ratio=50.0)
    assert mod.failure_mode("optimal", dict(far, trace_min_ratio=5.0), ref_low_err=0.2,
                            true_low_err=0.2)[0] == "diverges"  # moving away from its best
    assert mod.failure_mode("time_limit", dict(far, trace_min_ratio=45.0), ref_low_err=0.2,
                            true_low_err=0.2)[0] == "times out"  # far, but still falling
    assert mod.failure_mode("optimal", dict(ok, error=3.0), ref_low_err=0.2,
                            true_low_err=0.2)[0] == "diverges"
    assert mod.failure_mode("optimal", dict(ok, error=0.8), ref_low_err=0.2,
                            true_low_err=0.2)[0] == "amplifies noise"
    assert mod.failure_mode("optimal", dict(ok, error=0.8), ref_low_err=0.7,
                            true_low_err=0.2)[0] == "model error"
    assert mod.failure_mode("unsupported", ok, ref_low_err=0.2, true_low_err=0.2)[0] == "refused"


def test_bench_ltm_build(tmp_path):
    mod = importlib.import_module("bench_ltm_build")
    out = tmp_path / "ltm.csv"
    assert mod.main(["--grids", "8", "--models", "full", "intensity", "--repeats", "1",
                     "--out", str(out)]) == 0
    rows = read(out)
    assert {r["model"] for r in rows} >= {"full", "intensity"}
    assert all(float(r["memory_ratio"]) > 0 and float(r["output_mb"]) > 0 for r in rows)


def test_bench_formulations(tmp_path):
    """Every formulation of ipopt, nlopt and cvxpy gets a row with its ratio to Clarabel; the
    families' defaults reach the mid tier on the tiny scene."""
    from polnlos_opt import backends

    run("bench_formulations", tmp_path)
    rows = read(tmp_path / "formulations.csv")
    got = {(r["backend"], r["formulation"]) for r in rows}
    for family in ("ipopt", "nlopt", "cvxpy"):
        assert {(family, f) for f in backends.formulations(family)} <= got
    by = {(r["backend"], r["formulation"]): r for r in rows}
    assert float(by["clarabel", "quadratic-soc"]["ratio_to_clarabel"]) == 1.0
    for key in (("ipopt", "factor-perspective"), ("nlopt", "lbfgs-polar")):
        assert by[key]["t_mid_s"] not in ("", "nan") and float(by[key]["t_mid_s"]) > 0, by[key]
    assert "ratio_to_clarabel" in (tmp_path / "formulations.md").read_text()


def test_tv_floor(tmp_path):
    """The TV floor study's code path (the fine-grid LTM included) on the tiny glossy scene."""
    run("tv_floor", tmp_path, "--variants", "honest,ltm-subdivide-2")
    rows = {r["variant"]: r for r in read(tmp_path / "tv_floor.csv")}
    assert set(rows) == {"honest", "ltm-subdivide-2"}
    assert float(rows["ltm-subdivide-2"]["model_mismatch"]) < float(rows["honest"]["model_mismatch"])
    assert (tmp_path / "tv_floor.md").stat().st_size > 0


def test_mitsuba_table(tmp_path):
    pytest.importorskip("mitsuba")
    run("mitsuba_table", tmp_path)
    recon = read(tmp_path / "mitsuba.csv")
    assert len(recon) == 8 and {r["statuses"] for r in recon} == {"optimal"}
    assert {r["data"] for r in recon} == {"physics", "mitsuba"}
    agree = read(tmp_path / "mitsuba_agreement.csv")
    assert {r["wall"] for r in agree} == {"specular", "lambertian", "pplastic"}
    assert "Cross-renderer" in (tmp_path / "mitsuba.md").read_text()
    assert len(read(tmp_path / "mitsuba_frames.csv")) == 2


def test_bench_compressed(tmp_path):
    run("bench_compressed", tmp_path, "--backends", "admm,clarabel")
    rows = read(tmp_path / "compressed-quick.csv")
    comp = {int(r["size"]): r for r in rows if r["path"] == "compressed"}
    dense = {int(r["size"]): r for r in rows if r["path"] == "dense"}
    assert set(comp) == set(dense) == {12, 16}
    for N in comp:
        assert comp[N]["status"] == dense[N]["status"] == "optimal"
        assert int(comp[N]["rank"]) <= int(comp[N]["n"])
        # the compressed answer on the dense objective, and the streamed full objective
        f_d, f_at_c = float(dense[N]["objective"]), float(dense[N]["objective_at_compressed"])
        assert (f_at_c - f_d) / f_d < 1e-4
        assert float(comp[N]["full_objective"]) == pytest.approx(f_at_c, rel=1e-9)
    assert (tmp_path / "compressed-quick-scaling.png").exists()
    assert "growth exponents" in (tmp_path / "compressed-quick.md").read_text()


def test_bench_samplers(tmp_path):
    run("bench_samplers", tmp_path)
    rows = read(tmp_path / "samplers_tiny.csv")
    by = {r["sampler"]: r for r in rows}
    assert set(by) == {"cone-gibbs", "skrock", "myula", "mala"}
    assert by["skrock"]["converged"] == "True" and float(by["skrock"]["bias_width"]) >= 0
    for name in ("myula", "mala"):  # converged, or refused with the pilot's projection
        assert by[name]["converged"] == "True" or "projected" in by[name]["reason"]
    assert (tmp_path / "maps_tiny_skrock.png").exists()


def test_tv_goal(tmp_path):
    import json

    run("tv_goal", tmp_path, "--images", "bar")
    (row,) = json.loads((tmp_path / "tv_goal.json").read_text())["rows"]
    assert row["rule_error"] >= row["oracle_error"] > 0 and len(row["criterion"]) == 3


@pytest.mark.slow
def test_map_region_experiment(tmp_path):
    run("map_region", tmp_path, "--superpixels", "1,2")
    rows = read(tmp_path / "map_region_quick.csv")
    assert {(int(r["superpixel"]), float(r["level"])) for r in rows} == {
        (b, lev) for b in (1, 2) for lev in (0.5, 0.9, 0.95)}
    one = {float(r["level"]): r for r in rows if r["superpixel"] == "1"}
    assert float(one[0.5]["ratio_median"]) > 1  # per pixel: wider than the exact sampler's
    assert "Pereyra" in (tmp_path / "map_region_quick.md").read_text()


def test_bench_tv_solvers(tmp_path):
    """The TV backends side by side with Clarabel (issue 33): one quick problem, every TV
    backend, the summary's ratio column and the mid-tier verdicts."""
    run("bench_tv_solvers", tmp_path)
    rows = read(tmp_path / "tv_solvers_quick.csv")
    assert {r["backend"] for r in rows} == {"clarabel", "admm", "pdhg", "fista"}
    assert all(r["verified"] == "1/1" for r in rows), rows
    assert {float(r["ratio_to_clarabel"]) for r in rows if r["backend"] == "clarabel"} == {1.0}
    assert "ratio" in (tmp_path / "tv_solvers_quick.md").read_text()


def test_compare_bench(tmp_path):
    """Two result folders row by row, per (scenario, backend, formulation): equal keys counted,
    objectives within the tolerance, a differing status listed with whether a time limit was
    involved, a row only in one folder named, cache files compared array by array."""
    import numpy as np

    mod = importlib.import_module("compare_bench")
    head = ("run_id,problem_key,scene_hash,status,verdict,objective,relative_error,backend,"
            "formulation,scenario,seconds,time_limit,killed\n")
    rows = {"a": ("r1,k1,h1,optimal,success,1.5,0.1,admm,f,s|x,1,15,False\n"
                  "r2,k1,h1,optimal,success,2.5,0.2,ipopt,g,s|x,3,15,False\n"
                  "r3,k1,h1,optimal,success,2.5,0.2,scipy,h,s|x,3,15,False\n"),
            "b": ("q1,k1,h1,optimal,success,1.5000000001,0.1,admm,f,s|x,1,15,False\n"
                  "q2,k1,h1,time_limit,failed,2.6,0.3,ipopt,g,s|x,15,15,False\n"
                  "q4,k1,h1,optimal,success,2.5,0.2,clarabel,c,s|x,3,15,False\n")}
    for name, text in rows.items():
        d = tmp_path / name
        (d / "cache" / "problems").mkdir(parents=True)
        (d / "cache" / "ltm").mkdir()
        (d / "results.csv").write_text(head + text)
        np.savez(d / "cache" / "problems" / "k1.npz", y=np.arange(3.0), meta_json=np.array(name))
    text, n_bad = mod.compare(tmp_path / "a", tmp_path / "b", 1e-6)
    assert "3 and 3; 2 in both, 1 only before, 1 only after" in text
    assert "problem_key 2, scene_hash 2, ltm_hash 2, status 1, verdict 1 (LTM file found for 0)" in text
    assert "objective 1 within rtol 1e-06 (0 bit-identical)" in text
    assert "Statuses that differ: 1 (1 time-limit related)" in text
    assert "Only before: s|x scipy h" in text and "Only after: s|x clarabel c" in text
    assert "1 files in both, 1 with every array equal" in text
    assert n_bad == 1  # the lost scipy row; the time-limited ipopt row is explained
