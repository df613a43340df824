"""The shared body of the datasets: one problem of the harness's grid per parameter set."""

from __future__ import annotations

from benchopt import BaseDataset

from .problems import load_problem


class HarnessDataset(BaseDataset):
    """A scene of the default benchmark (``label``) at the grid values of the parameters:
    ``model`` (inversion model: linear, intensity, full or known-angle), ``black_level``
    (fraction of I_max), ``noise`` (Gaussian std, fraction of the peak s0 of y, on top of the
    scene's camera noise), ``seed`` (noise seed) and ``lam`` (relative Tikhonov weight; a TV
    dataset has ``weight`` instead). Override them as benchopt does:
    ``-d "tiny[black_level=[0,0.07],seed=[0,1]]"``."""

    label = ""
    parameters = {"model": ["linear"], "black_level": [0.0], "noise": [1e-3], "seed": [0],
                  "lam": [1e-5]}
    requirements = []

    def grid(self) -> dict:
        """The grid values of this instance (the parameters, by name)."""
        return {k: getattr(self, k) for k in self.parameters}

    def get_data(self):
        problem, spec = load_problem(self.label, **self.grid())
        return dict(problem=problem, key=spec.key, scenario=spec.scenario,
                    scene_label=self.label, model=self.model)
