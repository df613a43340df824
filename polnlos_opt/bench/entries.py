"""The entries of a benchmark file (:mod:`.spec`), each validated by name: the grid's scenes,
the backends and the regularisers, and the typed value checks every key goes through
(:class:`BenchmarkError` names the key)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

from .. import backends
from ..problem.verdict import TIERS

MAX_TIME_LIMIT = 1e6  #: s (11.6 days): a longer limit is a typo, and overflows timers
GRID_KEYS = ("scenes", "models", "images", "black_levels", "noise_levels", "lams",
             "constraints", "seeds")
_REGULARISER_KEYS = {"name", "weights", "weight_grid", "scenes", "models"}
_BACKEND_KEYS = {"name", "label", "module", "tol", "max_iter", "time_limit", "trace", "extra",
                 "scenes", "models", "formulation"}
_SCENE_KEYS = {"scene", "label", "rho_max", "wall", "monitor", "camera", "ambient", "occluder",
               "noise", "grid", "capture", "channel"}


class BenchmarkError(ValueError):
    """An invalid benchmark description or output folder; the message names the problem."""


@dataclass(frozen=True)
class SceneSpec:
    """A scene of the grid: a built-in name or file plus section overrides."""

    label: str
    base: str  #: built-in scene name or absolute path of a scene TOML
    overrides: dict = field(default_factory=dict)
    grid: int | None = None  #: monitor rows over the same screen (``--grid``); None: its own
    capture: str | None = None  #: a real capture file as the data (absolute path), or None
    channel: str = "r"  #: the capture's colour channel

    def resolve(self, black_level: float):
        """The validated :class:`forward.Scene` with this spec's overrides, ``black_level``
        and grid (:func:`polnlos_opt.problem.spec.resolve_scene`)."""
        from ..problem.spec import resolve_scene

        return resolve_scene(self.base, self.overrides, black_level, self.grid)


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

    def options(self, tier: str, bench) -> dict:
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

    applies = BackendSpec.scheduled  #: whether it applies to a scene label and model


def number(data, key, default, *, positive=False, nonneg=False, kind=float):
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


def flag(data, key, default):
    v = data.get(key, default)
    if not isinstance(v, bool):
        raise BenchmarkError(f"{key}: expected true or false, got {v!r}")
    return v


def names(values, where: str, valid, noun: str) -> list:
    """``values`` (strings) each in ``valid``; BenchmarkError naming ``where`` otherwise."""
    for v in values:
        if not isinstance(v, str):
            raise BenchmarkError(f"{where}: expected names (strings), got {v!r}")
        if v not in valid:
            raise BenchmarkError(f"{where}: unknown {noun} {v!r}; valid: {list(valid)}")
    return values


def restriction(entry: dict, where: str, key: str, allowed=None) -> tuple:
    """``entry[key]`` (default []): a list of names, each in ``allowed`` (the grid's) when
    given; as a tuple."""
    v = entry.get(key, [])
    if not isinstance(v, list) or not all(isinstance(x, str) and x for x in v):
        raise BenchmarkError(f"{where}.{key}: expected a list of names, got {v!r}")
    bad = sorted(set(v) - set(allowed)) if allowed is not None else []
    if bad:
        raise BenchmarkError(f"{where}.{key}: {bad} not in the grid's {key} {allowed}")
    return tuple(v)


def axis(grid, key):
    v = grid.get(key)
    if v is None:
        raise BenchmarkError(f"grid.{key}: missing (the grid needs every axis: {list(GRID_KEYS)})")
    if not isinstance(v, list):
        v = [v]
    if not v:
        raise BenchmarkError(f"grid.{key}: empty list, so the grid has no runs")
    return v


def table(entry, where: str, key: str, allowed: set, what: str, noun: str = "") -> dict:
    """A list entry as its table: a string is ``{key: entry}``; a table must hold ``key`` and
    only ``allowed`` keys (BenchmarkError naming ``where`` and ``what`` it expects); with a
    ``noun``, ``key`` must be a non-empty string (BenchmarkError: expected ``noun``)."""
    if isinstance(entry, str):
        entry = {key: entry}
    if not isinstance(entry, dict) or key not in entry:
        raise BenchmarkError(f"{where}: expected {what} or a table with {key!r}, got {entry!r}")
    unknown = sorted(set(entry) - allowed)
    if unknown:
        raise BenchmarkError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")
    if noun and (not isinstance(entry[key], str) or not entry[key]):
        raise BenchmarkError(f"{where}.{key}: expected {noun}, got {entry[key]!r}")
    return entry


def scene_entry(entry, i: int, base_dir: Path) -> SceneSpec:
    import forward

    where = f"grid.scenes[{i}]"
    entry = table(entry, where, "scene", _SCENE_KEYS, "a scene name, a file", "a scene name or file")
    base = entry["scene"]
    grid = entry.get("grid")
    if grid is not None and (isinstance(grid, bool) or not isinstance(grid, int) or grid < 1):
        raise BenchmarkError(f"{where}.grid: expected monitor rows, an integer >= 1, got {grid!r}")
    capture, channel = _capture_of(entry, where, base_dir)
    for k, v in entry.items():
        if k not in ("scene", "label", "rho_max", "grid", "capture", "channel") \
                and not isinstance(v, dict):
            raise BenchmarkError(f"{where}.{k}: expected a table of {k} fields, got {v!r}")
    if isinstance(entry.get("monitor"), dict) and "black_level" in entry["monitor"]:
        raise BenchmarkError(f"{where}.monitor.black_level: the grid's black_levels set it; "
                             f"an override here would be ignored")
    if base.endswith(".toml"):
        p = Path(base)
        p = p if p.is_absolute() else (base_dir / p if (base_dir / p).exists() else p.resolve())
        base = str(p.resolve())
    overrides = {k: v for k, v in entry.items()
                 if k not in ("scene", "label", "grid", "capture", "channel")}
    label = entry.get("label")
    if label is not None and not isinstance(label, str):
        raise BenchmarkError(f"{where}.label: expected a string, got {label!r}")
    spec = SceneSpec(label=label or "", base=base, overrides=overrides, grid=grid,
                     capture=capture, channel=channel)
    try:
        scene = spec.resolve(forward.load_scene(base).monitor.black_level)
    except (forward.SceneError, TypeError) as e:
        raise BenchmarkError(f"{where}: {e}") from None
    if not label:
        label = (scene.name if not overrides and grid is None
                 else f"{scene.name}-{scene.content_hash()[:6]}")
    return dataclasses.replace(spec, label=label)


def _capture_of(entry: dict, where: str, base_dir: Path) -> tuple:
    """(absolute capture path or None, channel) of a scene entry: ``capture`` (environment
    variables expanded, relative to the benchmark file) must name an existing file."""
    import os

    capture, channel = entry.get("capture"), entry.get("channel", "r")
    if capture is None:
        if "channel" in entry:
            raise BenchmarkError(f"{where}.channel: only a capture has colour channels")
        return None, "r"
    if not isinstance(capture, str) or not capture:
        raise BenchmarkError(f"{where}.capture: expected a file name, got {capture!r}")
    if channel not in ("r", "g", "b"):
        raise BenchmarkError(f"{where}.channel: must be r, g or b, got {channel!r}")
    from forward.periscopy import default_capture_path

    # an unset $POLNLOS_PERISCOPY is the file beside the checkout (../shared/data/periscopy)
    p = Path(os.path.expandvars(capture.replace("$POLNLOS_PERISCOPY",
                                                str(default_capture_path()))))
    p = p if p.is_absolute() else base_dir / p
    if not p.is_file():
        raise BenchmarkError(f"{where}.capture: no such file {capture!r} ({p}); download "
                             f"Data/TestPosChair/chair_test.mat of the GitHub repository "
                             f"Computational-Periscopy/Ordinary-Camera and set "
                             f"POLNLOS_PERISCOPY to its path")
    return str(p.resolve()), channel


def check_memory(scenes: list, models: list) -> None:
    """Refuse, before anything runs, a scene whose problems would not fit in memory
    (:func:`polnlos_opt.problem.memory.check_problem_memory`)."""
    from forward.memory import InsufficientMemoryError
    from forward.select import select_model

    from ..problem.memory import check_problem_memory

    for i, sc in enumerate(scenes):
        scene = sc.resolve(0.0)
        for m in models:
            try:
                check_problem_memory(scene, select_model(scene, m).model, backend="any")
            except InsufficientMemoryError as e:
                raise BenchmarkError(f"grid.scenes[{i}] ({sc.label}), model {m}: {e}") from None
            except ValueError:
                continue  # a model the scene cannot use is reported where it is built


def backend_entries(entry, i: int, allow_custom: bool) -> list[BackendSpec]:
    where = f"backends[{i}]"
    if isinstance(entry, str):
        if entry == "all":
            return [BackendSpec(label=n, name=n, formulation=backends.resolve_formulation(n))
                    for n in backends.BACKENDS]
        name, formulation = entry.partition(":")[::2]
        entry = {"name": name, "label": entry, **({"formulation": formulation} if formulation
                                                   else {})}
    entry = table(entry, where, "name", _BACKEND_KEYS, "a backend name", "a backend name")
    name = entry["name"]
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
    tol = number(sub, f"{where}.tol", 1.0, positive=True) if "tol" in entry else None
    max_iter = number(sub, f"{where}.max_iter", 20000, positive=True, kind=int)
    tl = (number(sub, f"{where}.time_limit", 1.0, positive=True) if "time_limit" in entry
          else None)
    if tl is not None and tl > MAX_TIME_LIMIT:
        raise BenchmarkError(f"{where}.time_limit: at most {MAX_TIME_LIMIT:g} s, got {tl!r}")
    trace = flag(sub, f"{where}.trace", True) if "trace" in entry else None
    extra = entry.get("extra", {})
    if not isinstance(extra, dict):
        raise BenchmarkError(f"{where}.extra: expected a table, got {extra!r}")
    only = {key: restriction(entry, where, key) for key in ("scenes", "models")}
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


def regulariser_entries(grid: dict, scenes: list, models: list) -> list:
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
        entry = table(entry, where, "name", _REGULARISER_KEYS, "a regulariser name")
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
        only = {key: restriction(entry, where, key, allowed)
                for key, allowed in (("scenes", [sc.label for sc in scenes]), ("models", models))}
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
