"""polnlos-opt: reconstruction problems, interchangeable solver backends, benchmarks.

Builds on the physics package ``forward``; the layers are ``problem`` (objective, residuals,
constraint checks: one definition for all), ``solvers/`` (one file per backend), and the
harness and CLI on top.
"""

__version__ = "0.1.0"
