"""Benchmarks run by ``terrain-gym bench``.

Each module ``bench_*.py`` defines ``run(quick: bool) -> dict[str, float]`` returning figures
keyed by name; the harness merges them into one JSON object.
"""
