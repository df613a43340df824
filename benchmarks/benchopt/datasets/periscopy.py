"""Dataset periscopy: one colour channel of the real photograph of Saunders, Murray-Bruce and
Goyal (Nature 2019; ``polnlos bench periscopy``'s scenes periscopy-r/g/b: 1,044 unknowns, the
15,876 samples reduced exactly, the plane background eliminated). The file is not shipped:
``$POLNLOS_PERISCOPY`` or ``../shared/data/periscopy/chair_test.mat``; without it every run is
skipped with that reason. ``regulariser`` is tikhonov or tv, each weight by quasi-optimality
(no truth used), as the periscopy benchmark."""

from benchmark_utils.datasets import HarnessDataset


class Dataset(HarnessDataset):
    name = "periscopy"
    parameters = {"channel": ["g"], "regulariser": ["tikhonov"]}

    def get_data(self):
        from polnlos_opt.bench import BenchmarkError

        from benchmark_utils.problems import load_problem

        label = f"periscopy-{self.channel}"
        try:
            problem, spec = load_problem(label, regulariser=self.regulariser)
        except BenchmarkError as e:  # the capture is absent: the objective skips, saying why
            return dict(problem=None, key="", scenario=label, scene_label=label,
                        model="intensity", missing=str(e))
        return dict(problem=problem, key=spec.key, scenario=spec.scenario, scene_label=label,
                    model="intensity")
