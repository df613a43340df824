"""The scenario grid: a benchmark expands to problems and runs, each keyed by a content hash.

Problems are keyed by a content hash of scene content, model, image, noise, seed, lambda,
constraints and (grid.regularisers other than Tikhonov at a number) regulariser and weight; runs by problem, backend label and options, tier, time limit and seed, so a
rerun finds the runs it has already done. Problems that share a light-transport matrix
(same ``Scene.ltm_hash()``, model and frames: black level, noise and I_max do not change it)
share one ``ltm_key`` and are built by one prepare task.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

from .spec import BackendSpec, Benchmark, BenchmarkError, SceneSpec


def _hash(obj) -> str:
    """16 hex digits of the SHA-256 of ``obj`` as sorted JSON."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


#: how the worker simulates y (make_problem's defaults: full Mueller physics, 2x2 subdivision);
#: part of every problem key, so a cache from another data path is never reused
DATA_ID = "physics/subdivide=2"


def data_id(bench) -> str:
    """The data path's part of the problem key: :data:`DATA_ID` for the physics data (so keys
    and caches of physics benchmarks are unchanged), ``mitsuba/spp=N`` for Mitsuba's."""
    if getattr(bench, "data", "physics") == "mitsuba":
        return f"mitsuba/spp={bench.mitsuba_spp}"
    return DATA_ID


@dataclass(frozen=True)
class ProblemSpec:
    """One problem of the grid: a scene at a black level, a model, an image, a noise draw."""

    key: str  #: content hash of scene content, model, image, noise, seed, lambda, constraints
    ltm_key: str  #: hash of Scene.ltm_hash(), model and frames: problems sharing one LTM
    scene: SceneSpec
    scene_hash: str
    model: str
    image: str
    black_level: float
    noise: float
    seed: int  #: noise seed (0 when the problem has no random noise)
    lam: float
    constraints: str
    camera_noise: bool
    frames: str
    tikhonov: str
    regulariser: str = ""  #: "" = Tikhonov at lam (files without grid.regularisers)
    weight: float | str | None = None  #: a relative number or a rule (None: lam)
    weight_grid: tuple | None = None  #: (lo, hi, count) a rule tries (None: its default)
    data: str = "physics"  #: Benchmark.data
    mitsuba_spp: int = 512  #: Benchmark.mitsuba_spp

    @property
    def scenario(self) -> str:
        """Everything but the seed: runs of one scenario differ only by their noise draw."""
        text = (f"{self.scene.label}|{self.model}|bl={self.black_level:g}|noise={self.noise:g}"
                f"|lam={self.lam:g}|{self.constraints}|{self.image}")
        if self.regulariser:
            w = self.weight if isinstance(self.weight, str) else f"{self.weight:g}"
            text += f"|{self.regulariser}:{w}"
        return text

    def task_fields(self) -> dict:
        """The fields a prepare task needs to build this problem (JSON-serialisable)."""
        return {"key": self.key, "model": self.model, "image": self.image, "noise": self.noise,
                "seed": self.seed, "lam": self.lam, "constraints": self.constraints,
                "camera_noise": self.camera_noise, "frames": self.frames, "tikhonov": self.tikhonov,
                "black_level": self.black_level, "regulariser": self.regulariser,
                "weight": self.weight,
                "weight_grid": list(self.weight_grid) if self.weight_grid else None,
                "data": self.data, "mitsuba_spp": self.mitsuba_spp}


def regulariser_axis(bench: Benchmark, scene_label: str, model: str) -> list:
    """(regulariser, weight, lam, weight grid) of the grid for one scene and model: ("", None, lam, None) for
    every lam of a file without ``grid.regularisers`` (and for "tikhonov" at a number: the
    problem keys of the plain Tikhonov grid are unchanged); otherwise each applicable
    regulariser at each of its weights, lam the weight (Tikhonov at a number), NaN (Tikhonov
    at a rule: recorded once chosen) or TV_LAM (beside TV)."""
    import math

    from ..problem.regularisation import REGULARISERS, TV_LAM

    if not bench.regularisers:
        return [("", None, lam, None) for lam in bench.lams]
    out = []
    for r in bench.regularisers:
        if not r.applies(scene_label, model):
            continue
        tikhonov = REGULARISERS[r.name].kind == "lam"
        for w in (r.weights or tuple(bench.lams)):
            grid = r.weight_grid if isinstance(w, str) else None
            if r.name == "tikhonov" and not isinstance(w, str):
                out.append(("", None, float(w), None))
            elif tikhonov:
                out.append((r.name, w, float(w) if not isinstance(w, str) else math.nan, grid))
            else:
                out.append((r.name, w, TV_LAM, grid))
    return list(dict.fromkeys(out))


@dataclass(frozen=True)
class RunSpec:
    """One run: a problem, a backend and its options at a tier."""

    run_id: str  #: hash of problem, backend label and options, tier, time limit, seed
    problem: ProblemSpec
    backend: BackendSpec
    tier: str
    seed: int
    options: dict


def expand(bench: Benchmark) -> tuple[dict, list]:
    """(problems by key, runs) of the grid, in a deterministic order."""
    problems, runs = {}, []
    scene_hash, ltm_hash = {}, {}
    for sc in bench.scenes:
        for bl in bench.black_levels:
            scene = sc.resolve(bl)
            scene_hash[sc.label, bl] = scene.content_hash()
            ltm_hash[sc.label, bl] = scene.ltm_hash()
    for sc in bench.scenes:
        for model in bench.models:
            for bl in bench.black_levels:
                h = scene_hash[sc.label, bl]
                ltm_key = _hash({"ltm": ltm_hash[sc.label, bl], "model": model,
                                 "frames": bench.frames})
                for image in bench.images:
                    for noise in bench.noise_levels:
                        for reg, weight, lam, wgrid in regulariser_axis(bench, sc.label, model):
                            for cons in bench.constraints:
                                for seed in bench.seeds:
                                    random = noise > 0 or bench.camera_noise
                                    pseed = seed if random else 0
                                    fields = {"scene": h, "model": model, "image": image,
                                              "noise": noise, "seed": pseed, "lam": lam,
                                              "constraints": cons, "camera_noise": bench.camera_noise,
                                              "frames": bench.frames, "tikhonov": bench.tikhonov,
                                              "data": data_id(bench)}
                                    if reg:
                                        fields.update(regulariser=reg, weight=weight)
                                    if wgrid:
                                        fields["weight_grid"] = list(wgrid)
                                    key = _hash(fields)
                                    ps = problems.setdefault(key, ProblemSpec(
                                        key=key, ltm_key=ltm_key, scene=sc, scene_hash=h,
                                        model=model, image=image, black_level=bl, noise=noise,
                                        seed=pseed, lam=lam, constraints=cons,
                                        camera_noise=bench.camera_noise, frames=bench.frames,
                                        tikhonov=bench.tikhonov, regulariser=reg, weight=weight,
                                        weight_grid=wgrid, data=bench.data,
                                        mitsuba_spp=bench.mitsuba_spp))
                                    for tier in bench.tiers:
                                        for b in bench.backends:
                                            if not b.scheduled(sc.label, model):
                                                continue
                                            opts = b.options(tier, bench)
                                            rid = _hash({"problem": key, "backend": b.label,
                                                         "name": b.name, "module": b.module,
                                                         "options": opts, "tier": tier,
                                                         "seed": seed})
                                            runs.append(RunSpec(run_id=rid, problem=ps, backend=b,
                                                                tier=tier, seed=seed, options=opts))
    ids = [r.run_id for r in runs]
    if len(set(ids)) != len(ids):
        raise BenchmarkError("grid: two runs are identical (repeated grid values?)")
    return problems, runs
