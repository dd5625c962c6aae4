"""The benchmark harness behind ``terrain-gym bench``.

Every module ``terrain_gym.benchmarks.bench_*`` (the repository's ``benchmarks/`` folder)
defines ``run(quick: bool) -> dict[str, float | int | str]``; the harness runs each and merges
their figures, with a description of the machine, into one JSON object.
"""

from __future__ import annotations

import importlib
import os
import pkgutil
import platform
import sys
import time
from typing import Any, Callable

from terrain_gym.fileio import write_json


def discover() -> dict[str, Callable[[bool], dict[str, Any]]]:
    """Map benchmark module names to their ``run`` functions, sorted by name."""
    try:
        import terrain_gym.benchmarks as package
    except ModuleNotFoundError:  # benchmarks/ is mapped in as terrain_gym.benchmarks by the installation
        from terrain_gym.resources import checkout_shadow_error

        raise checkout_shadow_error("benchmarks") from None

    found = {}
    for info in sorted(pkgutil.iter_modules(package.__path__), key=lambda i: i.name):
        if info.name.startswith("bench_"):
            module = importlib.import_module(f"{package.__name__}.{info.name}")
            found[info.name] = module.run
    return found


def cpu_model() -> str:
    """The CPU's model name (Linux: ``/proc/cpuinfo``), else what :mod:`platform` knows."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as handle:
            for line in handle:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def python_speed_mops(seconds: float = 0.2, repeats: int = 3) -> float:
    """Millions of pure-Python loop iterations (one integer add each) per second, best of
    ``repeats`` runs of about ``seconds``: a yardstick for comparing figures measured on
    different machines or days, since much of the timed code (the physics snapshot, the
    controller) is interpreter-bound."""
    chunk = 100_000
    best = 0.0
    for _ in range(repeats):
        loops, start = 0, time.perf_counter()
        while True:
            total = 0
            for i in range(chunk):
                total += i
            loops += chunk
            elapsed = time.perf_counter() - start
            if elapsed >= seconds:
                break
        best = max(best, loops / elapsed / 1e6)
    return round(best, 1)


def machine_info(physics: bool = True) -> dict[str, Any]:
    """The machine and the libraries the timings depend on; ``physics=False`` leaves PyBullet's
    API version out (and PyBullet unimported: its import prints "pybullet build time" on the C
    library's stdout), for a record of code that never simulates (classifier training)."""
    import numpy

    info = {
        "machine": platform.machine(),
        "processor": platform.processor() or platform.machine(),
        "cpu_model": cpu_model(),
        "cpu_count": os.cpu_count(),
        "python": sys.version.split()[0],
        "numpy": numpy.__version__,
    }
    if physics:
        import pybullet

        info["pybullet_api"] = pybullet.getAPIVersion()
    return info


def run_benchmarks(quick: bool = False, only: list[str] | None = None,
                   log: Callable[[str], None] = print) -> dict[str, Any]:
    """Run the benchmarks (all, or those whose names contain one of ``only``; a key that matches
    none raises ``ValueError``)."""
    benchmarks = discover()
    unknown = [key for key in only or () if not any(key in name for name in benchmarks)]
    if unknown:
        raise ValueError(f"--only {' '.join(unknown)} matches no benchmark; choose from: "
                         + ", ".join(n.removeprefix("bench_") for n in benchmarks))
    results: dict[str, Any] = {"quick": quick, "machine_info": machine_info()}
    results["machine_python_mops"] = python_speed_mops()
    log(f"[bench] machine: {results['machine_info']['cpu_model']}, "
        f"{results['machine_python_mops']} M Python loop iterations/s (the day's yardstick)")
    for name, run in benchmarks.items():
        if only and not any(key in name for key in only):
            continue
        log(f"[bench] {name} ...")
        start = time.perf_counter()
        figures = run(quick)
        for key, value in figures.items():
            log(f"[bench]   {key} = {value}")
        results.update(figures)
        results[f"{name}_wall_s"] = round(time.perf_counter() - start, 2)
    # Measured again at the end: a shared or throttled machine drifts within one run.
    results["machine_python_mops_end"] = python_speed_mops()
    log(f"[bench] machine at the end: {results['machine_python_mops_end']} M Python loop iterations/s")
    return results


def write_results(path: str, results: dict[str, Any]) -> None:
    write_json(path, results)
