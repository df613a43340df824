"""Fuzzing scene and benchmark TOML files (issue 16): every hostile file is one SceneError /
BenchmarkError naming the file and the field, or a documented acceptance that reads back
exactly what was written (no numeric strings, booleans or floats silently converted).

Fast by default (a few dozen examples per test); ``--runslow`` runs a longer search.
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import forward
from forward.scene import OPTIONAL_FIELDS
from forward.scene import OPTIONAL_FIELDS, SCENE_DIR
from polnlos_opt import backends
from polnlos_opt.bench.grid import expand
from polnlos_opt.bench.spec import _BACKEND_KEYS, BENCH_DIR, BenchmarkError, load_benchmark

FAST = settings(max_examples=40, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture])
SLOW = settings(max_examples=600, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])
_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def toml_value(v) -> str:
    """One TOML value (inline tables for dicts); floats include inf and nan."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{toml_key(k)} = {toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(v)


def toml_key(k: str) -> str:
    return k if _BARE.match(k) else toml_value(k)


def toml_dumps(d: dict) -> str:
    """A mapping as TOML: top-level dicts become [tables], the rest key = value lines first."""
    lines = [f"{toml_key(k)} = {toml_value(v)}" for k, v in d.items() if not isinstance(v, dict)]
    for k, v in d.items():
        if isinstance(v, dict):
            lines.append(f"\n[{toml_key(k)}]")
            lines += [f"{toml_key(kk)} = {toml_value(x)}" for kk, x in v.items()]
    return "\n".join(lines) + "\n"


def test_toml_writer_round_trips():
    d = {"a": 1, "b": [1.5, "x\x7f\U00010000", True], "t": {"k": {"i": -2}, "f": float("inf")}}
    assert tomllib.loads(toml_dumps(d)) == d


scalars = st.one_of(
    st.booleans(), st.integers(-10 ** 6, 10 ** 6), st.integers(-2 ** 63, 2 ** 63 - 1),
    st.floats(allow_nan=True, allow_infinity=True), st.floats(-2.0, 2.0),
    st.text(max_size=4), st.sampled_from(["1.0", "0.3", "8", "true", "nan", "linear"]))
values = st.recursive(scalars, lambda c: st.one_of(st.lists(c, max_size=4),
                                                   st.dictionaries(st.text(max_size=3), c,
                                                                   max_size=2)), max_leaves=6)


# --- scenes ---------------------------------------------------------------------------------
def base_scene() -> dict:
    return tomllib.loads((SCENE_DIR / "occluder-tiny.toml").read_text())


SCENE_FIELDS = [(sec, k) for sec, body in base_scene().items() if isinstance(body, dict)
                for k in body] + [(None, k) for k, v in base_scene().items()
                                  if not isinstance(v, dict)]
FLOAT_FIELDS = {(sec, k) for sec, k in SCENE_FIELDS
                if sec and isinstance(base_scene()[sec][k], float)} | {(None, "rho_max")}


@st.composite
def scene_mutations(draw):
    """(op, section, key, value) applied to the occluder-tiny scene."""
    op = draw(st.sampled_from(["set", "set", "set", "delete", "unknown", "section", "drop"]))
    sec, key = draw(st.sampled_from(SCENE_FIELDS))
    if op == "section":
        sec = draw(st.sampled_from(["wall", "monitor", "camera", "noise", "occluder",
                                    "ambient"]))
    if op == "drop":
        sec = draw(st.sampled_from(["wall", "monitor", "camera", "noise", "occluder"]))
    return op, sec, key, draw(values)


def apply_scene_mutation(d, op, sec, key, value):
    body = d if sec is None else d[sec] if op not in ("section", "drop") else None
    if op == "set":
        body[key] = value
    elif op == "delete":
        del body[key]
    elif op == "unknown":
        (d if sec is None else d[sec])["colour_" + key] = value
    elif op == "section":
        d[sec] = value
    elif op == "drop":
        del d[sec]


def check_scene_case(path: Path, op, sec, key, value):
    d = base_scene()
    apply_scene_mutation(d, op, sec, key, value)
    path.write_text(toml_dumps(d))
    where = key if sec is None else sec
    try:
        s = forward.load_scene(path)
    except forward.SceneError as e:
        msg = str(e)
        assert str(path) in msg, msg
        assert where in msg or (op == "unknown" and "unknown key" in msg), (op, sec, key, msg)
        return "rejected"
    # a documented acceptance: the scene reads back exactly what was written
    if op == "delete":  # only the documented defaults may be left out
        field = key if sec is None else f"{sec}.{key}"
        assert key in ("name", "description") and sec is None or field in OPTIONAL_FIELDS, field
        assert s.name == (path.stem if key == "name" else base_scene()["name"])
        if field == "convention":
            assert s.convention == "physical"
        return "accepted"
    if op == "drop":  # an optional section left out means none
        assert sec in ("occluder", "ambient") and getattr(s, sec) is None, sec
        return "accepted"
    assert op in ("set", "section"), (op, sec, key)
    if op == "section":
        assert sec == "ambient" or isinstance(value, dict)
        return "accepted"
    got = getattr(s, key) if sec is None else getattr(getattr(s, sec), key)
    assert not isinstance(value, str) or isinstance(got, str), (sec, key, value)
    if (sec, key) in FLOAT_FIELDS:
        assert not isinstance(value, bool) and isinstance(value, (int, float))
        assert got == float(value) and math.isfinite(got)
    elif isinstance(value, list):
        assert [float(x) for x in got] == [float(x) for x in value]
        assert not any(isinstance(x, (bool, str)) for x in value)
    else:
        assert got == value and type(got) is type(value), (sec, key, value, got)
    return "accepted"


@FAST
@given(scene_mutations())
def test_fuzz_scene_files(tmp_path, case):
    event(check_scene_case(tmp_path / "fuzz.toml", *case))


@pytest.mark.slow
@SLOW
@given(scene_mutations())
def test_fuzz_scene_files_long(tmp_path, case):
    event(check_scene_case(tmp_path / "fuzz.toml", *case))


@FAST
@given(st.dictionaries(st.sampled_from(["name", "rho_max", "wall", "monitor", "camera", "noise",
                                        "occluder", "ambient", "x"]), values, max_size=6))
def test_fuzz_random_scene_dicts(tmp_path, d):
    path = tmp_path / "random.toml"
    path.write_text(toml_dumps(d))
    with pytest.raises(forward.SceneError) as e:
        forward.load_scene(path)
    assert str(path) in str(e.value)


@FAST
@given(st.binary(max_size=200))
def test_fuzz_scene_bytes(tmp_path, raw):
    path = tmp_path / "bytes.toml"
    path.write_bytes(raw)
    with pytest.raises(forward.SceneError) as e:
        forward.load_scene(path)
    assert str(path) in str(e.value)


@pytest.mark.parametrize("text, field", [
    ("", "empty"), ("\n\n  \n", "empty"), ("# only a comment\n", "empty"),
    (None, "occluder.width"), (None, "monitor.falloff"), (None, "monitor.I_max"),
    (None, "camera.patches"), (None, "wall.m"), (None, "noise"),
])
def test_scene_classes_of_the_issue(tmp_path, text, field):
    """An empty file, ``occluder.width = inf``, a missing field, a numeric string, a float
    where integers go, roughness 0, a missing section: each names the field."""
    d = base_scene()
    if text is None:
        {"occluder.width": lambda: d["occluder"].update(width=float("inf")),
         "monitor.falloff": lambda: d["monitor"].pop("falloff"),
         "monitor.I_max": lambda: d["monitor"].update(I_max="1.0"),
         "camera.patches": lambda: d["camera"].update(patches=[12.0, 12]),
         "wall.m": lambda: d["wall"].update(m=0.0),
         "noise": lambda: d.pop("noise")}[field]()
        text = toml_dumps(d)
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(forward.SceneError, match=re.escape(field)):
        forward.load_scene(path)


def test_documented_scene_defaults_only():
    """The shipped scenes state every field but the documented optional ones."""
    assert set(OPTIONAL_FIELDS) == {"camera.intrinsics", "convention", "wall.model",
                                    "monitor.polarisation_frame", "monitor.pixel_aspect",
                                    "monitor.view_exponents", "monitor.samples", "ambient.fit",
                                    "occluder.parts"}
    for name in forward.builtin_scenes():
        d = tomllib.loads((SCENE_DIR / f"{name}.toml").read_text())
        s = forward.load_scene(name)
        assert s.name == d["name"] and s.rho_max == d["rho_max"]
        assert d["convention"] == s.convention  # every built-in scene states its radiometry


# --- benchmarks -----------------------------------------------------------------------------
def base_benchmark() -> dict:
    return {"name": "fuzz", "description": "fuzzed", "time_limit": 5.0,
            "reference_time_limit": 60.0, "tier": "low", "threads": 1, "trace": True,
            "save_x": False, "camera_noise": True, "frames": "exact", "tikhonov": "s0",
            "backends": ["clarabel", {"name": "admm", "tol": 1e-6}],
            "grid": {"scenes": ["tiny", {"scene": "tiny", "label": "tiny-6",
                                         "camera": {"patches": [6, 6]}}],
                     "models": ["intensity"], "images": ["smiley"], "black_levels": [0.0],
                     "noise_levels": [0.01], "lams": [1e-4], "constraints": ["exact"],
                     "seeds": [0]}}


BENCH_FIELDS = ([(None, k) for k in base_benchmark() if k != "grid"]
                + [("grid", k) for k in base_benchmark()["grid"]])


@st.composite
def benchmark_mutations(draw):
    op = draw(st.sampled_from(["set", "set", "delete", "unknown", "backend", "scene"]))
    sec, key = draw(st.sampled_from(BENCH_FIELDS))
    if op == "backend":
        key = draw(st.sampled_from(sorted(_BACKEND_KEYS) + ["rho"]))
    if op == "scene":
        key = draw(st.sampled_from(sorted(base_scene()["monitor"]) + ["colour"]))
    return op, sec, key, draw(values)


def check_benchmark_case(path: Path, op, sec, key, value):
    d = base_benchmark()
    body = d if sec is None else d[sec]
    if op == "set":
        body[key] = value
    elif op == "delete":
        del body[key]
    elif op == "unknown":
        body["colour_" + key] = value
    elif op == "backend":
        d["backends"][1] = {"name": "admm", key: value}
    elif op == "scene":
        d["grid"]["scenes"][1] = {"scene": "tiny", "label": "t2", "monitor": {key: value}}
    path.write_text(toml_dumps(d))
    try:
        b = load_benchmark(path)
    except BenchmarkError as e:
        msg = str(e)
        assert str(path) in msg, msg
        name = {"backend": "backends", "scene": "grid.scenes"}.get(op, key)
        assert name in msg or (op == "unknown" and "unknown key" in msg), (op, key, msg)
        return "rejected"
    # documented acceptances: a left-out key with a default, a valid value read back
    assert op in ("set", "delete", "backend", "scene"), (op, key, value)
    if op == "backend":
        assert key in _BACKEND_KEYS and key not in ("module",), (key, value)
        assert not isinstance(value, str) or key in ("name", "label", "formulation"), (key, value)
        if key == "formulation":  # "" or a named formulation, resolved at load
            assert b.backends[1].formulation == backends.resolve_formulation("admm", value)
    if op == "scene":
        got = getattr(b.scenes[1].resolve(0.0).monitor, key)
        assert not isinstance(value, (bool, str)) or type(got) is type(value), (key, value)
        assert got == value or (isinstance(got, tuple) and list(got) == value), (key, value, got)
    if op == "set" and sec is None and key in ("time_limit", "reference_time_limit"):
        assert getattr(b, key) == float(value) and not isinstance(value, (bool, str))
    if op == "set" and key == "seeds":
        assert b.seeds == (value if isinstance(value, list) else [value])
        assert not any(isinstance(x, bool) for x in b.seeds)
    return "accepted"


@FAST
@given(benchmark_mutations())
def test_fuzz_benchmark_files(tmp_path, case):
    event(check_benchmark_case(tmp_path / "bench.toml", *case))


@pytest.mark.slow
@SLOW
@given(benchmark_mutations())
def test_fuzz_benchmark_files_long(tmp_path, case):
    event(check_benchmark_case(tmp_path / "bench.toml", *case))


@FAST
@given(st.binary(max_size=200))
def test_fuzz_benchmark_bytes(tmp_path, raw):
    path = tmp_path / "bytes.toml"
    path.write_bytes(raw)
    with pytest.raises(BenchmarkError) as e:
        load_benchmark(path)
    assert str(path) in str(e.value)


@pytest.mark.parametrize("edit, field", [
    (lambda d: d.update(time_limit="10"), "time_limit"),
    (lambda d: d.update(threads=True), "threads"),
    (lambda d: d.update(tier=[["low"]]), "tier"),
    (lambda d: d["grid"].update(models=[{"m": 1}]), "grid.models"),
    (lambda d: d["grid"]["scenes"][1]["camera"].update(patches="6"), "camera.patches"),
    (lambda d: d["grid"]["scenes"].append({"scene": "tiny", "label": "x",
                                           "monitor": {"I_max": "1.0"}}), "monitor.I_max"),
    (lambda d: d["grid"]["scenes"].append({"scene": "tiny", "label": "y", "monitor": 3}),
     "grid.scenes[2].monitor"),
    (lambda d: d.update(backends=[{"name": "admm", "max_iter": "100"}]), "backends[0].max_iter"),
    (lambda d: d["grid"]["scenes"].append({"scene": "thesis", "label": "huge",
                                           "camera": {"patches": [1000, 1000]},
                                           "monitor": {"rows": 300, "cols": 300,
                                                       "pixel_pitch": 0.001}}),
     "available memory"),
])
def test_benchmark_classes_of_the_issue(tmp_path, edit, field):
    d = base_benchmark()
    edit(d)
    path = tmp_path / "b.toml"
    path.write_text(toml_dumps(d))
    with pytest.raises(BenchmarkError, match=re.escape(field)) as e:
        load_benchmark(path)
    assert str(path) in str(e.value)


def test_non_utf8_benchmark_names_the_file(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes(toml_dumps(base_benchmark()).replace("fuzzed", "caf\xe9").encode("latin-1"))
    with pytest.raises(BenchmarkError, match="not UTF-8") as e:
        load_benchmark(path)
    assert str(path) in str(e.value)


def test_shipped_benchmarks_load():
    from forward.periscopy import default_capture_path

    for p in sorted(BENCH_DIR.glob("*.toml")):
        if p.stem == "periscopy" and not default_capture_path().is_file():
            with pytest.raises(BenchmarkError, match="POLNLOS_PERISCOPY"):  # not shipped
                load_benchmark(p)
            continue
        assert len(expand(load_benchmark(p))[1]) > 0
