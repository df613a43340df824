"""What defines a reconstruction problem: one frozen :class:`ProblemSpec`.

Every entry point builds its problems from a spec: ``polnlos solve``, ``export-problem`` and
``uq`` (their flags are the spec's fields, :mod:`polnlos_opt.cli.problem_args`), the benchmark
(its grid expands to specs, :mod:`polnlos_opt.bench.grid`, and the worker builds them) and the
experiments. :meth:`ProblemSpec.key` is the content hash the benchmark's cache files are named
by; :meth:`ProblemSpec.build` is the one path to the :class:`~polnlos_opt.problem.core.Problem`
(:func:`~polnlos_opt.problem.assemble.make_problem` underneath).

The fields, by concept (units and defaults in the field comments):

- scene and grid: ``scene`` (a built-in name, a scene TOML path or a :class:`forward.Scene`),
  ``scene_changes`` (section overrides, as a benchmark's scene table writes them),
  ``black_level``, ``grid`` (monitor rows over the same screen,
  :func:`forward.regrid.regridded_scene`);
- model: ``model`` (None: the smallest adequate one), ``frames``, ``constraints``;
- data: ``image``, ``data`` (physics, model, mitsuba, or capture: a real photograph, the
  ``capture`` file (:mod:`forward.periscopy`) and its ``channel``, inverted with ``scene`` or
  with the capture's own scene when ``scene`` is None), ``subdivide``, ``mitsuba_spp``,
  ``data_scene`` (data of another wall or radiometry on the same grids);
- noise, one meaning everywhere: ``camera_noise`` runs the scene's camera (polariser images,
  shot and read noise, quantisation; None: on wherever the camera measures the model's rows),
  ``noise`` adds seeded Gaussian noise of std ``noise`` x the peak s0 of the clean data on top;
  ``seed`` seeds both;
- operator: ``operator`` (dense, compressed, auto) and ``compression`` (the rank rule's
  options, :data:`~polnlos_opt.problem.assemble.COMPRESSION_OPTIONS`), ``ltm_subdivide``;
- regulariser: ``regulariser`` (:data:`~polnlos_opt.problem.regularisation.REGULARISERS`),
  ``weight`` (relative number, or a rule of
  :data:`~polnlos_opt.problem.regularisation.WEIGHT_RULES` with its ``weight_grid``), ``lam``
  (the Tikhonov term beside TV; None: :data:`~polnlos_opt.problem.regularisation.TV_LAM`).

A rule is evaluated by search solves, which the problem layer does not own: ``build(search=)``
takes the search (:class:`polnlos_opt.solvers.weight_search.WeightSearch` or any callable
``search(kind)`` returning ``solve(problem) -> x``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import numbers
from dataclasses import dataclass, field
from functools import cached_property, lru_cache
from pathlib import Path

import forward

from .core import Problem, ProblemError

def content_key(obj) -> str:
    """16 hex digits of the SHA-256 of ``obj`` as sorted JSON (problem, LTM and run keys)."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def resolve_scene(scene, changes=None, black_level: float | None = None,
                  grid: int | None = None) -> forward.Scene:
    """The validated scene of a name, path or :class:`forward.Scene` with section ``changes``,
    ``black_level`` (None: the scene's) and ``grid`` monitor rows (None: its own grid).
    A named scene is resolved once per process while its file is unchanged."""
    if isinstance(scene, forward.Scene):
        return _resolve(scene, changes, black_level, grid)
    return _resolve_named(str(scene), json.dumps(changes or {}, sort_keys=True), black_level,
                          grid, _mtime(str(scene)))


@lru_cache(maxsize=256)
def _resolve_named(scene: str, changes: str, black_level, grid, mtime) -> forward.Scene:
    return _resolve(forward.load_scene(scene), json.loads(changes), black_level, grid)


def _mtime(scene: str):
    """The modification time of the scene's file (None if there is none: load_scene says why)."""
    from forward.scene import SCENE_DIR

    p = Path(scene)
    if not p.suffix and (SCENE_DIR / f"{p.name}.toml").exists():
        p = SCENE_DIR / f"{p.name}.toml"
    try:
        return p.stat().st_mtime_ns
    except OSError:
        return None


def _resolve(base: forward.Scene, changes, black_level, grid) -> forward.Scene:
    if changes:
        data = _drop_none(base.to_dict())
        for sec, ch in changes.items():
            data[sec] = {**data.get(sec, {}), **ch} if isinstance(ch, dict) else ch
        if black_level is not None:
            data["monitor"] = {**data["monitor"], "black_level": float(black_level)}
        out = forward.scene_from_dict(data, name=data.get("name"))
    elif black_level is not None:
        out = base.with_changes(monitor={"black_level": float(black_level)})
    else:
        out = base
    if grid is not None:
        from forward.regrid import regridded_scene

        out = regridded_scene(out, int(grid))
    return out


def _drop_none(d):
    """``d`` without None values (recursively): what a scene TOML leaves out."""
    if isinstance(d, dict):
        return {k: _drop_none(v) for k, v in d.items() if v is not None}
    return d


@dataclass(frozen=True)
class ProblemSpec:
    """Everything that defines one reconstruction problem (module docstring)."""

    scene: object = "tiny"  #: built-in name, scene TOML path, or a forward.Scene
    scene_changes: dict = field(default_factory=dict)  #: section -> field overrides
    black_level: float | None = None  #: monitor black level, fraction of I_max; None: the scene's
    grid: int | None = None  #: monitor rows over the same screen; None: the scene's own grid
    model: str | None = None  #: inversion model; None: the smallest adequate one
    frames: str = "exact"  #: Stokes frame chain of the LTM: exact or thesis
    constraints: str = "exact"  #: exact Stokes cone, or the thesis's clipped set
    image: str = "smiley"  #: test image on the hidden monitor
    data: str = "physics"  #: how y is simulated: physics, model (the inverse crime) or mitsuba
    subdivide: object = 2  #: physics data: pixels and patches split N x N (or (monitor, wall))
    mitsuba_spp: int = 512  #: mitsuba data: samples per wall point
    data_scene: object = None  #: the scene the data come from when not the inverting one
    noise: float = 0.0  #: extra Gaussian noise std, fraction of the peak s0 of the clean data
    camera_noise: bool | None = None  #: the scene's camera; None: on where it measures the rows
    seed: int = 0  #: seed of the camera and Gaussian noise
    operator: str = "dense"  #: the inversion LTM: dense, compressed or auto (by size)
    compression: dict = field(default_factory=dict)  #: the compressed operator's rank options
    ltm_subdivide: int = 1  #: invert with the LTM integrated over N x N sub-pixels and patches
    regulariser: str = "tikhonov"  #: tikhonov, tikhonov-all, tv or tv-s012
    weight: float | str = 1e-4  #: the regulariser's relative weight, or a weight rule
    lam: float | None = None  #: relative Tikhonov weight beside TV; None: TV_LAM
    weight_grid: tuple | None = None  #: (lo, hi, count) a rule tries; None: its kind's default
    capture: str | None = None  #: data "capture": a periscopy capture file (forward.periscopy)
    channel: str = "r"  #: data "capture": its colour channel, r, g or b

    def __post_init__(self):
        from .assemble import DATA_PATHS, OPERATORS
        from .regularisation import REGULARISERS, parse_weight

        def check(ok, name, want):
            if not ok:
                raise ProblemError(f"{name}: {want}, got {getattr(self, name)!r}")

        check(self.regulariser in REGULARISERS, "regulariser",
              f"must be one of {list(REGULARISERS)}")
        object.__setattr__(self, "weight", parse_weight(self.weight))
        if self.capture is not None and self.data == "physics":
            object.__setattr__(self, "data", "capture")  # a capture file is the data
        check(self.data in DATA_PATHS + ("capture",), "data",
              f"must be one of {DATA_PATHS + ('capture',)}")
        check((self.data == "capture") == (self.capture is not None), "capture",
              "data 'capture' and a capture file go together")
        check(self.channel in ("r", "g", "b"), "channel", "must be r, g or b")
        if self.data == "capture":
            check(self.noise == 0, "noise", "a capture's data are measured: no simulated noise")
            check(not self.camera_noise, "camera_noise",
                  "a capture's data are measured: no simulated camera")
        check(self.operator in OPERATORS, "operator", f"must be one of {OPERATORS}")
        check(self.frames in ("exact", "thesis"), "frames", "must be 'exact' or 'thesis'")
        check(self.constraints in ("exact", "thesis"), "constraints", "must be 'exact' or 'thesis'")
        check(_number(self.noise) and 0 <= self.noise and math.isfinite(self.noise), "noise",
              "must be a finite number >= 0")
        object.__setattr__(self, "noise", float(self.noise))  # 0 and 0.0: one key
        check(isinstance(self.seed, numbers.Integral) and not isinstance(self.seed, bool)
              and self.seed >= 0, "seed", "must be an integer >= 0")
        object.__setattr__(self, "seed", int(self.seed))
        check(self.camera_noise in (None, True, False), "camera_noise",
              "must be true, false or None")
        check(self.black_level is None or (_number(self.black_level) and 0 <= self.black_level < 1),
              "black_level", "must be in [0, 1)")
        check(self.grid is None or (isinstance(self.grid, numbers.Integral) and self.grid >= 1),
              "grid", "must be an integer >= 1")
        check(self.lam is None or (_number(self.lam) and 0 <= self.lam < math.inf), "lam",
              "must be a finite number >= 0")
        if self.lam is not None and REGULARISERS[self.regulariser].kind == "lam":
            raise ProblemError(f"lam: a Tikhonov regulariser's weight is 'weight' (lam "
                               f"{self.lam:g} beside {self.regulariser} is the same term)")
        if self.weight_grid is not None:
            g = tuple(self.weight_grid)
            check(len(g) == 3 and all(_number(v) for v in g) and isinstance(g[2], int)
                  and 0 < g[0] < g[1] < math.inf and g[2] >= 3, "weight_grid",
                  "must be (lo, hi, count) with 0 < lo < hi and an integer count >= 3")
            object.__setattr__(self, "weight_grid", (float(g[0]), float(g[1]), int(g[2])))

    # --- what the problem is --------------------------------------------------------------
    def replace(self, **changes) -> "ProblemSpec":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    @cached_property
    def resolved_scene(self) -> forward.Scene:
        """The inverting scene (:func:`resolve_scene` of the scene fields; with a capture and
        ``scene`` None, the capture's own scene, :func:`forward.periscopy.read_capture`)."""
        if self.capture is not None and self.scene is None:
            from forward.periscopy import read_capture

            return read_capture(self.capture).scene
        return resolve_scene(self.scene, self.scene_changes, self.black_level, self.grid)

    @cached_property
    def resolved_data_scene(self) -> forward.Scene | None:
        """The scene the data come from (None: the inverting one), at the same black level
        and grid."""
        if self.data_scene is None:
            return None
        return resolve_scene(self.data_scene, None, self.black_level, self.grid)

    @cached_property
    def resolved_model(self) -> str:
        """The inversion model (``model``, or the smallest adequate one)."""
        from forward.select import select_model

        return select_model(self.resolved_scene, self.model, data=self.data,
                            data_scene=self.resolved_data_scene).model

    @property
    def kind(self) -> str:
        """The weight the regulariser sets: "lam" (Tikhonov) or "tv_weight" (TV)."""
        from .regularisation import REGULARISERS

        return REGULARISERS[self.regulariser].kind

    @property
    def effective_camera_noise(self) -> bool:
        """Whether the camera runs: ``camera_noise``, or (None) whether it measures the
        model's rows (not s3)."""
        if self.data == "capture":
            return False  # measured data: nothing is simulated
        if self.camera_noise is not None:
            return self.camera_noise
        return forward.model_shape(self.resolved_scene, self.resolved_model)[1] != 4

    @property
    def seeded(self) -> bool:
        """Whether the seed matters: random data (camera or Gaussian noise) or a randomised
        compression; else every seed builds the same problem."""
        return self.noise > 0 or self.effective_camera_noise or self.operator != "dense"

    @property
    def tikhonov_lam(self) -> float:
        """The relative Tikhonov weight the problem is built with: the weight (Tikhonov at a
        number), NaN (Tikhonov at a rule: known once chosen) or the term beside TV."""
        from .regularisation import TV_LAM

        if self.kind == "lam":
            return math.nan if isinstance(self.weight, str) else float(self.weight)
        return TV_LAM if self.lam is None else float(self.lam)

    def data_id(self) -> str:
        """The data path's part of the key ("physics/subdivide=2" for the default physics data,
        as the benchmark has always keyed it)."""
        if self.data == "capture":  # the file's content and the channel
            digest = hashlib.sha256(Path(self.capture).read_bytes()).hexdigest()[:16]
            return f"capture/{digest}/{self.channel}"
        sub = self.subdivide
        sub_text = "x".join(map(str, sub)) if isinstance(sub, (tuple, list)) else str(sub)
        if self.data == "mitsuba":
            return f"mitsuba/spp={self.mitsuba_spp}" + (
                "" if sub == 2 else f"/subdivide={sub_text}")
        if self.data == "model":
            return "model"
        return f"physics/subdivide={sub_text}"

    def key(self) -> str:
        """The content hash of the problem: the benchmark's cache key
        (``cache/problems/<key>.npz``). Scene content, model, image, noise, seed (0 when the
        data are not random), Tikhonov weight, constraints, camera noise, frames, Tikhonov
        operator and data path, plus the regulariser and weight when they are not Tikhonov
        at a number, the rule's grid when given, and the operator, compression, LTM
        subdivision and data scene when not their defaults; equal to the keys the
        benchmark has always recorded."""
        tikhonov_all = self.regulariser == "tikhonov-all" and not isinstance(self.weight, str)
        fields = {"scene": self.resolved_scene.content_hash(), "model": self.resolved_model,
                  "image": self.image, "noise": self.noise, "seed": self.seed if self.seeded else 0,
                  "lam": self.tikhonov_lam, "constraints": self.constraints,
                  "camera_noise": self.effective_camera_noise, "frames": self.frames,
                  "tikhonov": "identity" if tikhonov_all else "s0", "data": self.data_id()}
        if self.kind != "lam" or isinstance(self.weight, str):
            fields.update(regulariser=self.regulariser, weight=self.weight)
            if self.weight_grid and isinstance(self.weight, str):
                fields["weight_grid"] = list(self.weight_grid)
        if self.operator != "dense":
            fields["operator"] = self.operator
        if self.compression:
            fields["compression"] = dict(self.compression)
        if self.ltm_subdivide != 1:
            fields["ltm_subdivide"] = self.ltm_subdivide
        if self.data_scene is not None:
            fields["data_scene"] = self.resolved_data_scene.content_hash()
        return content_key(fields)

    def ltm_key(self) -> str:
        """Hash of what the inverting LTM depends on (``Scene.ltm_hash()``, model, frames):
        problems with one ``ltm_key`` share one LTM."""
        return content_key({"ltm": self.resolved_scene.ltm_hash(), "model": self.resolved_model,
                            "frames": self.frames})

    def to_dict(self) -> dict:
        """The fields as JSON-ready values (a Scene as its dict); :meth:`from_dict` inverts it."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        for name in ("scene", "data_scene"):
            if isinstance(out[name], forward.Scene):
                out[name] = {"scene_dict": out[name].to_dict()}
        for name in ("weight_grid", "subdivide"):
            if isinstance(out[name], tuple):
                out[name] = list(out[name])
        return out

    @classmethod
    def from_dict(cls, data: dict) -> "ProblemSpec":
        data = dict(data)
        for name in ("scene", "data_scene"):
            if isinstance(data.get(name), dict):
                d = data[name]["scene_dict"]
                data[name] = forward.scene_from_dict(_drop_none(d), name=d.get("name"))
        if isinstance(data.get("subdivide"), list):
            data["subdivide"] = tuple(data["subdivide"])
        return cls(**data)

    # --- the problem ------------------------------------------------------------------------
    def build(self, *, ltm: forward.LTM | None = None, search=None) -> Problem:
        """The :class:`Problem` this spec defines. ``ltm`` reuses a built inversion LTM
        (checked against the scene, model and frames). A weight rule is evaluated here on
        the problem at the top of its grid by ``search(kind)``'s solves (required then:
        e.g. :class:`polnlos_opt.solvers.weight_search.WeightSearch`;
        :func:`~polnlos_opt.problem.regularisation.settle_weight` says what the meta records)."""
        from .regularisation import build_weight, settle_weight

        base = self._make(build_weight(self.regulariser, self.weight, self.weight_grid), ltm)
        return settle_weight(base, self.regulariser, self.weight, self.weight_grid, search)

    def _make(self, weight: float, ltm) -> Problem:
        """make_problem of this spec with the regulariser at the relative ``weight`` (a
        capture: :func:`polnlos_opt.problem.capture.spec_problem`)."""
        from .assemble import make_problem
        from .regularisation import problem_arguments

        if self.data == "capture":
            from .capture import spec_problem

            return spec_problem(self.capture, self.resolved_scene, self.channel, ltm=ltm,
                                constraints=self.constraints,
                                **problem_arguments(self.regulariser, weight, lam=self.lam))

        return make_problem(self.resolved_scene, self.resolved_model, image=self.image,
                            noise=self.noise, camera_noise=self.camera_noise,
                            seed=self.seed, constraints=self.constraints,
                            frames=self.frames, data=self.data, subdivide=self.subdivide,
                            ltm=ltm, ltm_subdivide=self.ltm_subdivide,
                            mitsuba_spp=self.mitsuba_spp, data_scene=self.resolved_data_scene,
                            operator=self.operator, compression=dict(self.compression),
                            **problem_arguments(self.regulariser, weight, lam=self.lam))


def _number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


__all__ = ["ProblemSpec", "content_key", "resolve_scene"]
