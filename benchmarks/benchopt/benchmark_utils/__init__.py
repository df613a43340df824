"""What the polnlos-opt benchopt benchmark shares between its objective, datasets and
solvers: the harness's own problem building and caches (:mod:`.problems`) and the thin
solver classes over the backend registry (:mod:`.wrappers`).

benchopt imports this package from the benchmark folder (``benchmark_utils``); it sits on
top of the project: it imports ``polnlos_opt`` and nothing imports it.
"""
