"""The scenario grid: a benchmark expands to problems (each a
:class:`~polnlos_opt.problem.spec.ProblemSpec`) and runs, each keyed by a content hash.

Problems are keyed by :meth:`ProblemSpec.key` (scene content, model, image, noise, seed,
lambda, constraints and, for grid.regularisers other than Tikhonov at a number, regulariser and
weight); runs by problem, backend label and options, tier, time limit and seed, so a rerun
finds the runs it has already done. Problems that share a light-transport matrix (same
:meth:`ProblemSpec.ltm_key`: black level, noise and I_max do not change it) are built by one
prepare task.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..problem.spec import ProblemSpec, content_key
from .spec import BackendSpec, Benchmark, BenchmarkError, SceneSpec


@dataclass(frozen=True)
class GridProblem:
    """One problem of the grid: its :class:`ProblemSpec` and where it sits in the benchmark."""

    key: str  #: ProblemSpec.key()
    ltm_key: str  #: ProblemSpec.ltm_key(): problems sharing one LTM
    scene: SceneSpec  #: the grid's scene entry (label)
    scene_hash: str  #: content hash of the resolved scene
    spec: ProblemSpec

    model = property(lambda self: self.spec.model)
    image = property(lambda self: self.spec.image)
    black_level = property(lambda self: self.spec.black_level)
    noise = property(lambda self: self.spec.noise)
    seed = property(lambda self: self.spec.seed)  #: noise seed (0 when the data are not random)
    constraints = property(lambda self: self.spec.constraints)
    #: relative Tikhonov weight: the weight, NaN (Tikhonov at a rule) or the term beside TV
    lam = property(lambda self: self.spec.tikhonov_lam)

    @property
    def regulariser(self) -> str:
        """"" for Tikhonov on s0 at a number (the plain grid), else the regulariser's name."""
        s = self.spec
        plain = s.regulariser == "tikhonov" and not isinstance(s.weight, str)
        return "" if plain else s.regulariser

    @property
    def scenario(self) -> str:
        """Everything but the seed: runs of one scenario differ only by their noise draw."""
        text = (f"{self.scene.label}|{self.model}|bl={self.black_level:g}|noise={self.noise:g}"
                f"|lam={self.lam:g}|{self.constraints}|"
                f"{'capture' if self.spec.data == 'capture' else self.image}")
        if self.regulariser:
            w = self.spec.weight
            text += f"|{self.regulariser}:{w if isinstance(w, str) else f'{w:g}'}"
        return text

    def task_fields(self) -> dict:
        """What a prepare task needs to build this problem (JSON-serialisable)."""
        return {"key": self.key, "spec": self.spec.to_dict(), "scene_hash": self.scene_hash}


def regulariser_axis(bench: Benchmark, scene_label: str, model: str) -> list:
    """(regulariser, weight, lam beside TV, weight grid) of the grid for one scene and model:
    Tikhonov at every lam of a file without ``grid.regularisers`` (``tikhonov = "identity"``:
    on every component), else each applicable regulariser at each of its weights (a plain
    "tikhonov" at the lams)."""
    plain = "tikhonov-all" if bench.tikhonov == "identity" else "tikhonov"
    if not bench.regularisers:
        return [(plain, float(lam), None, None) for lam in bench.lams]
    out = []
    for r in bench.regularisers:
        if not r.applies(scene_label, model):
            continue
        for w in (r.weights or tuple(bench.lams)):
            rule = isinstance(w, str)
            name = plain if r.name == "tikhonov" and not rule else r.name
            out.append((name, w if rule else float(w), None, r.weight_grid if rule else None))
    return list(dict.fromkeys(out))


@dataclass(frozen=True)
class RunSpec:
    """One run: a problem, a backend and its options at a tier."""

    run_id: str  #: hash of problem, backend label and options, tier, time limit, seed
    problem: GridProblem
    backend: BackendSpec
    tier: str
    seed: int
    options: dict


def expand(bench: Benchmark) -> tuple[dict, list]:
    """(problems by key, runs) of the grid, in a deterministic order."""
    problems, runs = {}, []
    scenes = {(sc.label, bl): sc.resolve(bl) for sc in bench.scenes for bl in bench.black_levels}
    for sc in bench.scenes:
        for model in bench.models:
            for bl in bench.black_levels:
                scene = scenes[sc.label, bl]
                for image in bench.images:
                    for noise in bench.noise_levels:
                        for reg, weight, lam, wgrid in regulariser_axis(bench, sc.label, model):
                            for cons in bench.constraints:
                                for seed in bench.seeds:
                                    spec = ProblemSpec(
                                        scene=sc.base, scene_changes=sc.overrides,
                                        black_level=bl, grid=sc.grid, model=model, image=image,
                                        noise=noise, camera_noise=bench.camera_noise
                                        and sc.capture is None, seed=seed,
                                        constraints=cons, frames=bench.frames,
                                        data="capture" if sc.capture else bench.data,
                                        mitsuba_spp=bench.mitsuba_spp, regulariser=reg,
                                        weight=weight, lam=lam, weight_grid=wgrid,
                                        capture=sc.capture, channel=sc.channel)
                                    if not spec.seeded:
                                        spec = spec.replace(seed=0)
                                    key = spec.key()
                                    ps = problems.setdefault(key, GridProblem(
                                        key=key, ltm_key=spec.ltm_key(), scene=sc,
                                        scene_hash=scene.content_hash(), spec=spec))
                                    for tier in bench.tiers:
                                        for b in bench.backends:
                                            if not b.scheduled(sc.label, model):
                                                continue
                                            opts = b.options(tier, bench)
                                            rid = content_key({"problem": key, "backend": b.label,
                                                               "name": b.name, "module": b.module,
                                                               "options": opts, "tier": tier,
                                                               "seed": seed})
                                            runs.append(RunSpec(run_id=rid, problem=ps, backend=b,
                                                                tier=tier, seed=seed, options=opts))
    ids = [r.run_id for r in runs]
    if len(set(ids)) != len(ids):
        raise BenchmarkError("grid: two runs are identical (repeated grid values?)")
    return problems, runs
