"""Benchmark harness: TOML sweeps, isolated workers, crash-safe tables, reports."""
