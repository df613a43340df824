"""What a benchmark is: its TOML description, validated before anything runs.

A benchmark is a TOML file (built-in ones in ``polnlos_opt/bench/benchmarks/``)::

    name = "quick"                # required
    description = "..."
    backends = ["all"]            # registry names and "all" (top level: before [grid])
    time_limit = 10.0             # s per run, > 0: the backend's own limit; the worker is
                                  # killed (status time_limit) after time_limit + grace
    reference_time_limit = 600.0  # s for the Clarabel reference of each problem
    posterior_time_limit = 90.0   # s for the reference posterior of each sampler scenario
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
    scenes = ["tiny", { scene = "thesis", label = "thesis-32", camera = { patches = [32, 32] } },
              { scene = "glossy-close", label = "glossy-64", grid = 64 }]  # grid: as --grid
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

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from ..problem.verdict import TIERS
from .entries import (_BACKEND_KEYS, GRID_KEYS, MAX_TIME_LIMIT, BackendSpec,  # noqa: F401
                      BenchmarkError, RegulariserSpec, SceneSpec, axis, backend_entries,
                      check_memory, flag, names, number, regulariser_entries, restriction,
                      scene_entry)
from .posterior_reference import POSTERIOR_TIME_LIMIT

BENCH_DIR = Path(__file__).parent / "benchmarks"

_TOP_KEYS = {"name", "description", "time_limit", "reference_time_limit",
             "posterior_time_limit", "tier", "threads",
             "trace", "save_x", "camera_noise", "frames", "tikhonov", "grid", "backends",
             "data", "mitsuba_spp"}
_OPTIONALGRID_KEYS = ("regularisers",)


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
    #: s for each sampler scenario's reference posterior
    posterior_time_limit: float = POSTERIOR_TIME_LIMIT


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
    time_limit = number(data, "time_limit", 60.0, positive=True)
    ref_limit = number(data, "reference_time_limit", 600.0, positive=True)
    post_limit = number(data, "posterior_time_limit", POSTERIOR_TIME_LIMIT, positive=True)
    for key, v in (("time_limit", time_limit), ("reference_time_limit", ref_limit),
                   ("posterior_time_limit", post_limit)):
        if v > MAX_TIME_LIMIT:
            raise BenchmarkError(f"{key}: at most {MAX_TIME_LIMIT:g} s, got {v!r}")
    threads = number(data, "threads", 1, positive=True, kind=int)
    tiers = data.get("tier", "low")
    tiers = tiers if isinstance(tiers, list) else [tiers]
    if not tiers or any(not isinstance(t, str) or t not in TIERS for t in tiers):
        raise BenchmarkError(f"tier: each must be one of {list(TIERS)}, got {data.get('tier')!r}")
    if len(set(tiers)) != len(tiers):
        raise BenchmarkError(f"tier: repeated values {tiers}")
    choices = {}  #: key -> its value, one of the allowed strings
    for key, default, allowed in (("frames", "exact", ("exact", "thesis")),
                                  ("tikhonov", "s0", ("s0", "identity")),
                                  ("data", "physics", ("physics", "mitsuba"))):
        v = choices[key] = data.get(key, default)
        if not isinstance(v, str) or v not in allowed:
            raise BenchmarkError(f"{key}: must be {' or '.join(map(repr, allowed))}, got {v!r}")
    mitsuba_spp = number(data, "mitsuba_spp", 512, positive=True, kind=int)
    grid = data.get("grid")
    if not isinstance(grid, dict):
        raise BenchmarkError("grid: missing [grid] table")
    unknown = sorted(set(grid) - set(GRID_KEYS) - set(_OPTIONALGRID_KEYS))
    if "backends" in unknown:
        raise BenchmarkError("grid.backends: 'backends' is a top-level key; write it before the "
                             "[grid] table (in TOML every key after [grid] belongs to it)")
    if unknown:
        raise BenchmarkError(f"grid: unknown key(s) {unknown}; allowed: "
                             f"{list(GRID_KEYS) + list(_OPTIONALGRID_KEYS)}")
    scenes = [scene_entry(e, i, Path(base_dir)) for i, e in enumerate(axis(grid, "scenes"))]
    labels = [s.label for s in scenes]
    if len(set(labels)) != len(labels):
        raise BenchmarkError(f"grid.scenes: labels must be unique, got {labels}")
    models = names(axis(grid, "models"), "grid.models", forward.MODELS, "model")
    check_memory(scenes, models)
    images = names(axis(grid, "images"), "grid.images", IMAGE_NAMES, "image")
    bls = [number({"grid.black_levels": b}, "grid.black_levels", 0, nonneg=True)
           for b in axis(grid, "black_levels")]
    if any(b >= 1 for b in bls):
        raise BenchmarkError(f"grid.black_levels: each must be in [0, 1), got {bls}")
    noise = [number({"grid.noise_levels": v}, "grid.noise_levels", 0, nonneg=True)
             for v in axis(grid, "noise_levels")]
    lams = [number({"grid.lams": v}, "grid.lams", 0, nonneg=True) for v in axis(grid, "lams")]
    cons = names(axis(grid, "constraints"), "grid.constraints", ("exact", "thesis"),
                  "constraint set")
    seeds = [number({"grid.seeds": s}, "grid.seeds", 0, nonneg=True, kind=int)
             for s in axis(grid, "seeds")]
    raw = data.get("backends")
    if raw is None:
        raise BenchmarkError("backends: missing (a list of backend names, 'all', or tables)")
    raw = raw if isinstance(raw, list) else [raw]
    if not raw:
        raise BenchmarkError("backends: empty list, so the grid has no runs")
    backend_specs = [b for i, e in enumerate(raw)
                     for b in backend_entries(e, i, allow_custom_backends)]
    blabels = [b.label for b in backend_specs]
    dup = sorted({x for x in blabels if blabels.count(x) > 1})
    if dup:
        raise BenchmarkError(f"backends: labels must be unique, repeated: {dup} (set 'label')")
    for b in backend_specs:
        for key, allowed in (("scenes", [sc.label for sc in scenes]), ("models", models)):
            restriction({key: list(getattr(b, key))}, f"backends[{b.label}]", key, allowed)
    for ax, vals in (("models", models), ("images", images), ("black_levels", bls),
                     ("noise_levels", noise), ("lams", lams), ("constraints", cons), ("seeds", seeds)):
        if len(set(vals)) != len(vals):
            raise BenchmarkError(f"grid.{ax}: repeated values {vals}")
    return Benchmark(name=name, description=description, time_limit=time_limit,
                     reference_time_limit=ref_limit, posterior_time_limit=post_limit,
                     tiers=tiers, threads=threads,
                     trace=flag(data, "trace", True), save_x=flag(data, "save_x", True),
                     camera_noise=flag(data, "camera_noise", True), frames=choices["frames"],
                     tikhonov=choices["tikhonov"], scenes=scenes, models=models, images=images,
                     black_levels=bls, noise_levels=noise, lams=lams, constraints=cons,
                     seeds=seeds, backends=backend_specs, source=source,
                     regularisers=regulariser_entries(grid, scenes, models), data=choices["data"],
                     mitsuba_spp=mitsuba_spp)
