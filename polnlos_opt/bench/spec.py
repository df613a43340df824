"""What a benchmark is: its TOML description, validated before anything runs.

A benchmark is a TOML file (built-in ones in ``polnlos_opt/bench/benchmarks/``)::

    name = "quick"                # required
    description = "..."
    backends = ["all"]            # registry names and "all" (top level: before [grid])
    time_limit = 10.0             # s per run, > 0: the backend's own limit; the worker is
                                  # killed (status time_limit) after time_limit + grace
    reference_time_limit = 600.0  # s for the Clarabel reference of each problem
    tier = "low"                  # or a list: low 1e-3, mid 1e-6, high 1e-9 (qpbenchmark)
    threads = 1                   # BLAS threads per worker (pinned, recorded)
    trace = true                  # iterative backends sample their path
    save_x = true                 # every run's x as x/<run_id>.npy (reconstruction grid)
    camera_noise = true           # the scene's camera (shot, read noise, quantisation) under
                                  # the Gaussian noise_levels; false: Gaussian noise only
    frames = "exact"              # LTM frame chain (forward.ltm)
    tikhonov = "s0"               # Gamma of eq 3.13
    data = "physics"              # how y is made: "physics" (forward.simulate) or "mitsuba"
                                  # (rendered by Mitsuba 3, extra 'mitsuba'; monitor.falloff 0)
    mitsuba_spp = 512             # Mitsuba samples per point (data = "mitsuba")

    [grid]                        # every list non-empty; the runs are the product
    scenes = ["tiny", { scene = "thesis", label = "thesis-32", camera = { patches = [32, 32] } }]
    models = ["linear", "intensity"]
    images = ["smiley"]
    black_levels = [0.0, 0.07]
    noise_levels = [0.01]         # Gaussian noise on top, fraction of max(s0 of y)
    lams = [1e-4]                 # relative Tikhonov weight (problem.assemble.make_problem)
    constraints = ["exact"]
    seeds = [0, 1]                # noise seed (problems with noise 0 ignore it)
    regularisers = ["tikhonov"]   # optional axis (this default): names or tables, see below

``grid.regularisers`` (optional; default ``["tikhonov"]``, the Tikhonov weight axis being
``lams``) names regularisers of :mod:`polnlos_opt.problem.regularisation` (tikhonov,
tikhonov-all, tv, tv-s012). A plain name takes the weights ``lams`` (Tikhonov) or
``["quasi-optimality"]`` (TV); a table sets its own weight axis and where it applies::

    regularisers = ["tikhonov", { name = "tv", weights = ["quasi-optimality", 1e-5],
                                  scenes = ["glossy-close"], models = ["linear"],
                                  weight_grid = [1e-7, 1e-4, 7] }]

A weight is a relative number >= 0 or a rule (quasi-optimality, l-curve, discrepancy, or
oracle, which uses the truth). A rule is evaluated once per problem when the problem is
built (the prepare task: admm search solves, each capped at the benchmark's ``time_limit``),
outside every timed solve; its chosen weight and its time are recorded in every run row
(``regulariser``, ``weight_rule``, ``weight``, ``weight_rule_seconds``). A TV problem keeps
the small Tikhonov term ``TV_LAM`` beside TV. ``scenes`` / ``models`` restrict the
regulariser to those scene labels and models (empty: everywhere); ``weight_grid`` is the
(lo, hi, count) geometric grid a rule tries (default: ``DEFAULT_GRIDS`` of the weight kind).

A list entry ``"name:formulation"`` (e.g. ``"ipopt:factor-perspective"``,
``"nlopt:mma-constrained"``) runs the backend in that named formulation
(:data:`polnlos_opt.backends.FORMULATIONS`; label = the entry); a bare name runs its default
(its best measured one). Every run records the formulation it ran.

Or, instead of the ``backends`` list, one table per backend (keys: name, label, formulation,
tol, max_iter, time_limit, trace, extra; and ``module`` = "file.py" or "pkg.mod", custom
backend code, accepted only with ``allow_custom_backends`` / ``--allow-custom-backends``)::

    [[backends]]
    name = "admm"
    label = "admm-tight"
    tol = 1e-9

A backend table may restrict where it is scheduled: ``scenes = ["tiny-3x3"]`` (scene labels)
and ``models = ["intensity"]``; the list form takes such inline tables too
(``backends = ["admm", { name = "emcee", scenes = ["tiny-3x3"] }]``). Runs it is not
scheduled for do not exist (neither rows nor n/a), unlike ``unsupported`` runs.

Relative scene files are resolved against the benchmark file's folder. Every key and value
is validated by :func:`load_benchmark` before anything runs (:class:`BenchmarkError` names
the file and the offending key): the file must be UTF-8 TOML, unknown keys and wrong types
(numeric strings, booleans where numbers go) are errors. Documented defaults: the keys shown
with values above other than ``name``, ``grid`` (every axis) and ``backends`` may be left
out and then take the values shown; a grid axis given as a single value means a list of
one. Each backend is asked for tol = tier tol / 10 unless its table sets
``tol`` (SCS's benchmark checks at 10x the solver tolerance).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from .. import backends
from ..problem.verdict import TIERS

BENCH_DIR = Path(__file__).parent / "benchmarks"
MAX_TIME_LIMIT = 1e6  #: s (11.6 days): a longer limit is a typo, and overflows timers

_TOP_KEYS = {"name", "description", "time_limit", "reference_time_limit", "tier", "threads",
             "trace", "save_x", "camera_noise", "frames", "tikhonov", "grid", "backends",
             "data", "mitsuba_spp"}
_GRID_KEYS = ("scenes", "models", "images", "black_levels", "noise_levels", "lams",
              "constraints", "seeds")
_OPTIONAL_GRID_KEYS = ("regularisers",)
_REGULARISER_KEYS = {"name", "weights", "weight_grid", "scenes", "models"}
_BACKEND_KEYS = {"name", "label", "module", "tol", "max_iter", "time_limit", "trace", "extra",
                 "scenes", "models", "formulation"}
_SCENE_KEYS = {"scene", "label", "rho_max", "wall", "monitor", "camera", "ambient", "occluder",
               "noise"}


class BenchmarkError(ValueError):
    """An invalid benchmark description or output folder; the message names the problem."""


@dataclass(frozen=True)
class SceneSpec:
    """A scene of the grid: a built-in name or file plus section overrides."""

    label: str
    base: str  #: built-in scene name or absolute path of a scene TOML
    overrides: dict = field(default_factory=dict)

    def resolve(self, black_level: float):
        """The validated :class:`forward.Scene` with this spec's overrides and ``black_level``."""
        import forward

        data = _drop_none(forward.load_scene(self.base).to_dict())
        for sec, changes in self.overrides.items():
            if isinstance(changes, dict):
                data[sec] = {**data.get(sec, {}), **changes}
            else:
                data[sec] = changes
        data["monitor"] = {**data["monitor"], "black_level": float(black_level)}
        return forward.scene_from_dict(data, name=data.get("name"))


@dataclass(frozen=True)
class BackendSpec:
    """A backend of the benchmark: registry name (or custom module) and its options."""

    label: str  #: unique name in results and charts
    name: str  #: registry name (backends.BACKENDS) or the label of a custom module
    module: str | None = None  #: custom backend module (file path or dotted name)
    tol: float | None = None  #: None: tier tol / 10
    max_iter: int = 20000
    time_limit: float | None = None  #: None: the benchmark's time_limit
    trace: bool | None = None
    extra: dict = field(default_factory=dict)
    scenes: tuple = ()  #: scene labels it is scheduled on (empty: every scene)
    models: tuple = ()  #: models it is scheduled on (empty: every model)
    #: named formulation (backends.FORMULATIONS), resolved at load: never empty for a
    #: registry backend
    formulation: str = ""

    def scheduled(self, scene_label: str, model: str) -> bool:
        """Whether the grid runs this backend on a problem of ``scene_label`` and ``model``."""
        return ((not self.scenes or scene_label in self.scenes)
                and (not self.models or model in self.models))

    def options(self, tier: str, bench: "Benchmark") -> dict:
        """SolverOptions fields for a run at ``tier``."""
        return {"tol": self.tol if self.tol is not None else TIERS[tier] / 10,
                "max_iter": self.max_iter,
                "time_limit": self.time_limit if self.time_limit is not None else bench.time_limit,
                "trace": self.trace if self.trace is not None else bench.trace,
                "verbose": False, "extra": dict(self.extra), "formulation": self.formulation}


@dataclass(frozen=True)
class RegulariserSpec:
    """A regulariser of the grid with its weight axis (numbers and rule names) and where it
    applies (scene labels and models; empty: everywhere)."""

    name: str
    weights: tuple  #: relative numbers or rule names; () for "tikhonov": the grid's lams
    scenes: tuple = ()
    models: tuple = ()
    weight_grid: tuple | None = None  #: (lo, hi, count) a rule tries (None: DEFAULT_GRIDS)

    def applies(self, scene_label: str, model: str) -> bool:
        return ((not self.scenes or scene_label in self.scenes)
                and (not self.models or model in self.models))


@dataclass
class Benchmark:
    """A validated benchmark (see the module docstring); the grid axes are lists."""

    name: str
    description: str
    time_limit: float
    reference_time_limit: float
    tiers: list
    threads: int
    trace: bool
    save_x: bool
    camera_noise: bool
    frames: str
    tikhonov: str
    scenes: list
    models: list
    images: list
    black_levels: list
    noise_levels: list
    lams: list
    constraints: list
    seeds: list
    backends: list
    source: str = ""  #: the TOML text it was read from
    #: RegulariserSpec list; empty: Tikhonov at the lams (files without grid.regularisers)
    regularisers: list = field(default_factory=list)
    data: str = "physics"  #: how the worker makes y: "physics" or "mitsuba"
    mitsuba_spp: int = 512  #: Mitsuba samples per point when data = "mitsuba"

    def n_runs(self) -> int:
        """Number of runs of the grid (:func:`.grid.expand`)."""
        from .grid import expand

        return len(expand(self)[1])


def builtin_benchmarks() -> list[str]:
    """Names of the built-in benchmarks (``BENCH_DIR/*.toml``)."""
    return sorted(p.stem for p in BENCH_DIR.glob("*.toml"))


def benchmark_path(name_or_path: str | Path) -> Path:
    """The TOML file of a built-in name or a path; BenchmarkError if there is none."""
    p = Path(name_or_path)
    if p.suffix != ".toml" and (BENCH_DIR / f"{p.name}.toml").exists() and not p.exists():
        return BENCH_DIR / f"{p.name}.toml"
    if not p.exists():
        raise BenchmarkError(f"benchmark: no built-in benchmark or file named {str(name_or_path)!r}; "
                             f"built-in: {builtin_benchmarks()}")
    return p


def load_benchmark(name_or_path: str | Path, *, allow_custom_backends: bool = False) -> Benchmark:
    """Read and validate a benchmark (built-in name or TOML file); nothing runs."""
    path = benchmark_path(name_or_path)
    try:
        text = path.read_text(encoding="utf-8")
        data = tomllib.loads(text)
    except UnicodeDecodeError as e:
        raise BenchmarkError(f"benchmark file {path}: not UTF-8 text ({e})") from None
    except tomllib.TOMLDecodeError as e:
        raise BenchmarkError(f"benchmark file {path}: not valid TOML ({e})") from None
    except OSError as e:
        raise BenchmarkError(f"benchmark file {path}: unreadable ({e.strerror or e})") from None
    try:
        return benchmark_from_dict(data, base_dir=path.parent, source=text,
                                   allow_custom_backends=allow_custom_backends)
    except BenchmarkError as e:
        raise BenchmarkError(f"benchmark file {path}: {e}") from None


def _number(data, key, default, *, positive=False, nonneg=False, kind=float):
    v = data.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (kind is int and not isinstance(v, int)):
        raise BenchmarkError(f"{key}: expected {'an integer' if kind is int else 'a number'}, got {v!r}")
    if not math.isfinite(v):
        raise BenchmarkError(f"{key}: must be finite, got {v!r}")
    if positive and not v > 0:
        raise BenchmarkError(f"{key}: must be > 0, got {v!r}")
    if nonneg and v < 0:
        raise BenchmarkError(f"{key}: must be >= 0, got {v!r}")
    return kind(v)


def _flag(data, key, default):
    v = data.get(key, default)
    if not isinstance(v, bool):
        raise BenchmarkError(f"{key}: expected true or false, got {v!r}")
    return v


def _names(values, where: str, valid, noun: str) -> list:
    """``values`` (strings) each in ``valid``; BenchmarkError naming ``where`` otherwise."""
    for v in values:
        if not isinstance(v, str):
            raise BenchmarkError(f"{where}: expected names (strings), got {v!r}")
        if v not in valid:
            raise BenchmarkError(f"{where}: unknown {noun} {v!r}; valid: {list(valid)}")
    return values


def _list(grid, key):
    v = grid.get(key)
    if v is None:
        raise BenchmarkError(f"grid.{key}: missing (the grid needs every axis: {list(_GRID_KEYS)})")
    if not isinstance(v, list):
        v = [v]
    if not v:
        raise BenchmarkError(f"grid.{key}: empty list, so the grid has no runs")
    return v


def _drop_none(d):
    return {k: (_drop_none(v) if isinstance(v, dict) else v) for k, v in d.items() if v is not None}


def _scene_spec(entry, i: int, base_dir: Path) -> SceneSpec:
    import forward

    where = f"grid.scenes[{i}]"
    if isinstance(entry, str):
        entry = {"scene": entry}
    if not isinstance(entry, dict) or "scene" not in entry:
        raise BenchmarkError(f"{where}: expected a scene name, a file or a table with 'scene', "
                             f"got {entry!r}")
    unknown = sorted(set(entry) - _SCENE_KEYS)
    if unknown:
        raise BenchmarkError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(_SCENE_KEYS)}")
    base = entry["scene"]
    if not isinstance(base, str) or not base:
        raise BenchmarkError(f"{where}.scene: expected a scene name or file, got {base!r}")
    for k, v in entry.items():
        if k not in ("scene", "label", "rho_max") and not isinstance(v, dict):
            raise BenchmarkError(f"{where}.{k}: expected a table of {k} fields, got {v!r}")
    if isinstance(entry.get("monitor"), dict) and "black_level" in entry["monitor"]:
        raise BenchmarkError(f"{where}.monitor.black_level: the grid's black_levels set it; "
                             f"an override here would be ignored")
    if base.endswith(".toml"):
        p = Path(base)
        p = p if p.is_absolute() else (base_dir / p if (base_dir / p).exists() else p.resolve())
        base = str(p.resolve())
    overrides = {k: v for k, v in entry.items() if k not in ("scene", "label")}
    label = entry.get("label")
    if label is not None and not isinstance(label, str):
        raise BenchmarkError(f"{where}.label: expected a string, got {label!r}")
    spec = SceneSpec(label=label or "", base=base, overrides=overrides)
    try:
        scene = spec.resolve(forward.load_scene(base).monitor.black_level)
    except (forward.SceneError, TypeError) as e:
        raise BenchmarkError(f"{where}: {e}") from None
    if not label:
        label = scene.name if not overrides else f"{scene.name}-{scene.content_hash()[:6]}"
    return dataclasses.replace(spec, label=label)


def _check_memory(scenes: list, models: list) -> None:
    """Refuse, before anything runs, a scene whose problems would not fit in memory
    (:func:`polnlos_opt.problem.assemble.check_problem_memory`)."""
    from forward.memory import InsufficientMemoryError
    from forward.select import select_model

    from ..problem.assemble import check_problem_memory

    for i, sc in enumerate(scenes):
        scene = sc.resolve(0.0)
        for m in models:
            try:
                check_problem_memory(scene, select_model(scene, m).model, backend="any")
            except InsufficientMemoryError as e:
                raise BenchmarkError(f"grid.scenes[{i}] ({sc.label}), model {m}: {e}") from None
            except ValueError:
                continue  # a model the scene cannot use is reported where it is built


def _backend_spec(entry, i: int, allow_custom: bool) -> list[BackendSpec]:
    where = f"backends[{i}]"
    if isinstance(entry, str):
        if entry == "all":
            return [BackendSpec(label=n, name=n, formulation=backends.resolve_formulation(n))
                    for n in backends.BACKENDS]
        name, formulation = entry.partition(":")[::2]
        entry = {"name": name, "label": entry, **({"formulation": formulation} if formulation
                                                   else {})}
    if not isinstance(entry, dict) or "name" not in entry:
        raise BenchmarkError(f"{where}: expected a backend name or a table with 'name', got {entry!r}")
    unknown = sorted(set(entry) - _BACKEND_KEYS)
    if unknown:
        raise BenchmarkError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(_BACKEND_KEYS)}")
    name = entry["name"]
    if not isinstance(name, str) or not name:
        raise BenchmarkError(f"{where}.name: expected a backend name, got {name!r}")
    module = entry.get("module")
    if module is not None:
        if not allow_custom:
            raise BenchmarkError(f"{where}.module: custom backend code ({module!r}) is allowed only "
                                 f"with allow_custom_backends (--allow-custom-backends)")
        if not isinstance(module, str):
            raise BenchmarkError(f"{where}.module: expected a file path or module name, got {module!r}")
        if module.endswith(".py"):
            if not Path(module).is_file():
                raise BenchmarkError(f"{where}.module: no file {module!r}")
            module = str(Path(module).resolve())
    elif name not in backends.BACKENDS:
        raise BenchmarkError(f"{where}.name: unknown backend {name!r}; available: "
                             f"{sorted(backends.BACKENDS)} or 'all'")
    label = entry.get("label", name)
    if not isinstance(label, str) or not label:
        raise BenchmarkError(f"{where}.label: expected a non-empty string, got {label!r}")
    sub = {f"{where}.{k}": entry[k] for k in ("tol", "max_iter", "time_limit", "trace")
           if k in entry}
    tol = _number(sub, f"{where}.tol", 1.0, positive=True) if "tol" in entry else None
    max_iter = _number(sub, f"{where}.max_iter", 20000, positive=True, kind=int)
    tl = (_number(sub, f"{where}.time_limit", 1.0, positive=True) if "time_limit" in entry
          else None)
    if tl is not None and tl > MAX_TIME_LIMIT:
        raise BenchmarkError(f"{where}.time_limit: at most {MAX_TIME_LIMIT:g} s, got {tl!r}")
    trace = _flag(sub, f"{where}.trace", True) if "trace" in entry else None
    extra = entry.get("extra", {})
    if not isinstance(extra, dict):
        raise BenchmarkError(f"{where}.extra: expected a table, got {extra!r}")
    only = {}
    for key in ("scenes", "models"):
        v = entry.get(key, [])
        if not isinstance(v, list) or not all(isinstance(x, str) and x for x in v):
            raise BenchmarkError(f"{where}.{key}: expected a list of names, got {v!r}")
        only[key] = tuple(v)
    formulation = entry.get("formulation", "")
    if not isinstance(formulation, str):
        raise BenchmarkError(f"{where}.formulation: expected a formulation name, got "
                             f"{formulation!r}")
    if module is None:
        try:
            formulation = backends.resolve_formulation(name, formulation)
        except ValueError as e:
            raise BenchmarkError(f"{where}.{e}") from None
    return [BackendSpec(label=label, name=name, module=module, tol=tol, max_iter=max_iter,
                        time_limit=tl, trace=trace, extra=extra, formulation=formulation,
                        **only)]


def _regulariser_specs(grid: dict, scenes: list, models: list) -> list:
    """The grid's ``regularisers`` axis (module docstring), validated."""
    from ..problem.regularisation import DEFAULT_RULE, REGULARISERS, WEIGHT_RULES, parse_weight

    raw = grid.get("regularisers")
    if raw is None:
        return []
    raw = raw if isinstance(raw, list) else [raw]
    if not raw:
        raise BenchmarkError("grid.regularisers: empty list, so the grid has no runs")
    out = []
    for i, entry in enumerate(raw):
        where = f"grid.regularisers[{i}]"
        if isinstance(entry, str):
            entry = {"name": entry}
        if not isinstance(entry, dict) or "name" not in entry:
            raise BenchmarkError(f"{where}: expected a regulariser name or a table with 'name', "
                                 f"got {entry!r}")
        unknown = sorted(set(entry) - _REGULARISER_KEYS)
        if unknown:
            raise BenchmarkError(f"{where}: unknown key(s) {unknown}; allowed: "
                                 f"{sorted(_REGULARISER_KEYS)}")
        name = entry["name"]
        if not isinstance(name, str) or name not in REGULARISERS:
            raise BenchmarkError(f"{where}.name: unknown regulariser {name!r}; valid: "
                                 f"{list(REGULARISERS)}")
        kind = REGULARISERS[name].kind
        if "weights" in entry:
            ws = entry["weights"] if isinstance(entry["weights"], list) else [entry["weights"]]
            if not ws:
                raise BenchmarkError(f"{where}.weights: empty list, so the grid has no runs")
            for w in ws:
                if isinstance(w, str) and w not in WEIGHT_RULES:
                    raise BenchmarkError(f"{where}.weights: {w!r} is neither a number nor a "
                                         f"rule {list(WEIGHT_RULES)}")
            try:
                ws = tuple(parse_weight(w) for w in ws)
            except ValueError as e:
                raise BenchmarkError(f"{where}.weights: {str(e).removeprefix('weight: ')}") from None
            if len(set(ws)) != len(ws):
                raise BenchmarkError(f"{where}.weights: repeated values {list(ws)}")
        else:
            ws = () if kind == "lam" else (DEFAULT_RULE,)
        only = {}
        for key, allowed in (("scenes", [sc.label for sc in scenes]), ("models", models)):
            v = entry.get(key, [])
            if not isinstance(v, list) or not all(isinstance(x, str) and x for x in v):
                raise BenchmarkError(f"{where}.{key}: expected a list of names, got {v!r}")
            bad = sorted(set(v) - set(allowed))
            if bad:
                raise BenchmarkError(f"{where}.{key}: {bad} not in the grid's {key} {allowed}")
            only[key] = tuple(v)
        grid_spec = None
        if "weight_grid" in entry:
            g = entry["weight_grid"]
            if (not isinstance(g, list) or len(g) != 3 or any(isinstance(v, bool) for v in g)
                    or not all(isinstance(v, (int, float)) for v in g) or not isinstance(g[2], int)
                    or not (0 < g[0] < g[1] and math.isfinite(g[1]) and g[2] >= 3)):
                raise BenchmarkError(f"{where}.weight_grid: expected [lo, hi, count] with "
                                     f"0 < lo < hi and an integer count >= 3, got {g!r}")
            grid_spec = (float(g[0]), float(g[1]), int(g[2]))
        out.append(RegulariserSpec(name=name, weights=ws, weight_grid=grid_spec, **only))
    keys = [(r.name, r.weights, r.scenes, r.models) for r in out]
    if len(set(keys)) != len(keys):
        raise BenchmarkError("grid.regularisers: repeated entries")
    return out


def benchmark_from_dict(data: dict, *, base_dir: Path = Path("."), source: str = "",
                        allow_custom_backends: bool = False) -> Benchmark:
    """Validate a parsed benchmark mapping (see the module docstring for the schema)."""
    import forward
    from forward.images import IMAGE_NAMES

    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise BenchmarkError(f"benchmark: unknown key(s) {unknown}; allowed: {sorted(_TOP_KEYS)}")
    name = data.get("name")
    if not isinstance(name, str) or not name or "/" in name:
        raise BenchmarkError(f"name: expected a non-empty string without '/', got {name!r}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise BenchmarkError(f"description: expected a string, got {description!r}")
    time_limit = _number(data, "time_limit", 60.0, positive=True)
    ref_limit = _number(data, "reference_time_limit", 600.0, positive=True)
    for key, v in (("time_limit", time_limit), ("reference_time_limit", ref_limit)):
        if v > MAX_TIME_LIMIT:
            raise BenchmarkError(f"{key}: at most {MAX_TIME_LIMIT:g} s, got {v!r}")
    threads = _number(data, "threads", 1, positive=True, kind=int)
    tiers = data.get("tier", "low")
    tiers = tiers if isinstance(tiers, list) else [tiers]
    if not tiers or any(not isinstance(t, str) or t not in TIERS for t in tiers):
        raise BenchmarkError(f"tier: each must be one of {list(TIERS)}, got {data.get('tier')!r}")
    if len(set(tiers)) != len(tiers):
        raise BenchmarkError(f"tier: repeated values {tiers}")
    frames = data.get("frames", "exact")
    if not isinstance(frames, str) or frames not in ("exact", "thesis"):
        raise BenchmarkError(f"frames: must be 'exact' or 'thesis', got {frames!r}")
    tikhonov = data.get("tikhonov", "s0")
    if not isinstance(tikhonov, str) or tikhonov not in ("s0", "identity"):
        raise BenchmarkError(f"tikhonov: must be 's0' or 'identity', got {tikhonov!r}")
    data_path = data.get("data", "physics")
    if not isinstance(data_path, str) or data_path not in ("physics", "mitsuba"):
        raise BenchmarkError(f"data: must be 'physics' or 'mitsuba', got {data_path!r}")
    mitsuba_spp = _number(data, "mitsuba_spp", 512, positive=True, kind=int)
    grid = data.get("grid")
    if not isinstance(grid, dict):
        raise BenchmarkError("grid: missing [grid] table")
    unknown = sorted(set(grid) - set(_GRID_KEYS) - set(_OPTIONAL_GRID_KEYS))
    if "backends" in unknown:
        raise BenchmarkError("grid.backends: 'backends' is a top-level key; write it before the "
                             "[grid] table (in TOML every key after [grid] belongs to it)")
    if unknown:
        raise BenchmarkError(f"grid: unknown key(s) {unknown}; allowed: "
                             f"{list(_GRID_KEYS) + list(_OPTIONAL_GRID_KEYS)}")
    scenes = [_scene_spec(e, i, Path(base_dir)) for i, e in enumerate(_list(grid, "scenes"))]
    labels = [s.label for s in scenes]
    if len(set(labels)) != len(labels):
        raise BenchmarkError(f"grid.scenes: labels must be unique, got {labels}")
    models = _names(_list(grid, "models"), "grid.models", forward.MODELS, "model")
    _check_memory(scenes, models)
    images = _names(_list(grid, "images"), "grid.images", IMAGE_NAMES, "image")
    bls = [_number({"grid.black_levels": b}, "grid.black_levels", 0, nonneg=True)
           for b in _list(grid, "black_levels")]
    if any(b >= 1 for b in bls):
        raise BenchmarkError(f"grid.black_levels: each must be in [0, 1), got {bls}")
    noise = [_number({"grid.noise_levels": v}, "grid.noise_levels", 0, nonneg=True)
             for v in _list(grid, "noise_levels")]
    lams = [_number({"grid.lams": v}, "grid.lams", 0, nonneg=True) for v in _list(grid, "lams")]
    cons = _names(_list(grid, "constraints"), "grid.constraints", ("exact", "thesis"),
                  "constraint set")
    seeds = [_number({"grid.seeds": s}, "grid.seeds", 0, nonneg=True, kind=int)
             for s in _list(grid, "seeds")]
    raw = data.get("backends")
    if raw is None:
        raise BenchmarkError("backends: missing (a list of backend names, 'all', or tables)")
    raw = raw if isinstance(raw, list) else [raw]
    if not raw:
        raise BenchmarkError("backends: empty list, so the grid has no runs")
    backend_specs = [b for i, e in enumerate(raw)
                     for b in _backend_spec(e, i, allow_custom_backends)]
    blabels = [b.label for b in backend_specs]
    dup = sorted({x for x in blabels if blabels.count(x) > 1})
    if dup:
        raise BenchmarkError(f"backends: labels must be unique, repeated: {dup} (set 'label')")
    for i, b in enumerate(backend_specs):
        for key, allowed in (("scenes", [sc.label for sc in scenes]), ("models", models)):
            bad = sorted(set(getattr(b, key)) - set(allowed))
            if bad:
                raise BenchmarkError(f"backends[{b.label}].{key}: {bad} not in the grid's "
                                     f"{key} {allowed}")
    for ax, vals in (("models", models), ("images", images), ("black_levels", bls),
                     ("noise_levels", noise), ("lams", lams), ("constraints", cons), ("seeds", seeds)):
        if len(set(vals)) != len(vals):
            raise BenchmarkError(f"grid.{ax}: repeated values {vals}")
    return Benchmark(name=name, description=description, time_limit=time_limit,
                     reference_time_limit=ref_limit, tiers=tiers, threads=threads,
                     trace=_flag(data, "trace", True), save_x=_flag(data, "save_x", True),
                     camera_noise=_flag(data, "camera_noise", True), frames=frames,
                     tikhonov=tikhonov, scenes=scenes, models=models, images=images,
                     black_levels=bls, noise_levels=noise, lams=lams, constraints=cons,
                     seeds=seeds, backends=backend_specs, source=source,
                     regularisers=_regulariser_specs(grid, scenes, models), data=data_path,
                     mitsuba_spp=mitsuba_spp)
