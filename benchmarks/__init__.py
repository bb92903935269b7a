"""Benchmarks: ``make bench`` runs every ``bench_*.py`` module here; results go to runs/bench/."""
