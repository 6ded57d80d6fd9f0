"""Benchmark: `vslib.ode.Radau` (scipy's Radau with direct LAPACK calls) and the compiled
accelerations of the analog joint loop, each beside its baseline in one run.

1. One LU factorization and one solve of a ``6 x 6`` system (the analog loop's size) and
   of a ``131 x 131`` one (the PUMA's continuous run): scipy's ``lu_factor`` and
   ``lu_solve`` against LAPACK's ``getrf`` and ``getrs``, microseconds per call (median of
   ``--rounds`` batches).
2. The analog joint loop of experiment A (`vslib.multirate.simulate_hybrid` with
   ``joint_period = 0``, ``--duration`` s), in interleaved rounds: scipy's Radau with
   ``PaperArm.forward_dynamics`` (the path before both changes), `vslib.ode.Radau` with
   ``forward_dynamics``, and `vslib.ode.Radau` with the compiled accelerations (with numba
   only); CPU seconds (medians), ratios to the first, and the right-hand sides evaluated
   per camera period.
3. A continuous run of experiment A (`vslib.simulate.simulate`, ``--duration`` s) with
   scipy's Radau and with `vslib.ode.Radau`; CPU seconds (medians) and their ratio.

Numbers, not asserts. Run with ``make bench`` or
``python benchmarks/bench_ode.py [--rounds R] [--duration S]``.
"""

from __future__ import annotations

import argparse
import importlib
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import scipy.integrate
from scipy.linalg import lu_factor, lu_solve
from scipy.linalg.lapack import get_lapack_funcs

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_common import cpu_call, cpu_simulate  # noqa: E402

from vslib import kernels, multirate  # noqa: E402
from vslib.experiments import build_point_system  # noqa: E402

simulation = importlib.import_module("vslib.simulate")  # the module, not the function
CONFIG = ROOT / "data" / "experiments" / "one_point.yaml"


def micro(size, rounds, number=2000):
    """Median microseconds per call of the four LU routines on a ``size`` system."""
    rng = np.random.default_rng(0)
    A = rng.standard_normal((size, size)) + size * np.eye(size)
    b = rng.standard_normal(size)
    getrf, getrs = get_lapack_funcs(("getrf", "getrs"), (A,))
    factors = lu_factor(A)
    calls = {
        "lu_factor": lambda: lu_factor(A.copy(), overwrite_a=True),
        "getrf": lambda: getrf(A.copy(), overwrite_a=True),
        "lu_solve": lambda: lu_solve(factors, b.copy(), overwrite_b=True),
        "getrs": lambda: getrs(factors[0], factors[1], b.copy(), overwrite_b=True),
        "copy alone": lambda: (A.copy(), b.copy()),
    }
    times = {name: [] for name in calls}
    for _ in range(rounds):
        for name, call in calls.items():
            start = time.perf_counter()
            for _ in range(number):
                call()
            times[name].append((time.perf_counter() - start) / number * 1e6)
    return {name: statistics.median(values) for name, values in times.items()}


def analog_variants(system, duration, rounds):
    """CPU seconds (lists) of the analog loop's three paths, and rhs calls per period."""
    kernel = kernels.compiled("accelerations")
    counts = []

    def counting(*args):
        counts.append(1)
        return kernel(*args)

    variants = {
        "scipy Radau, forward_dynamics": (scipy.integrate.Radau, lambda name: None),
        "vslib.ode.Radau, forward_dynamics": (multirate.Radau, lambda name: None),
    }
    if kernel is not None:
        variants["vslib.ode.Radau, compiled accelerations"] = (multirate.Radau, lambda n: counting)
    original = multirate.Radau, multirate.compiled
    times = {name: [] for name in variants}
    try:
        for _ in range(rounds):
            for name, (solver, chooser) in variants.items():
                multirate.Radau, multirate.compiled = solver, chooser
                seconds, result = cpu_call(
                    lambda: multirate.simulate_hybrid(system, duration, joint_period=0.0)
                )
                times[name].append(seconds)
    finally:
        multirate.Radau, multirate.compiled = original
    periods = rounds * max(1, result.t.size - 1)
    per_period = len(counts) / periods if counts else None
    return times, per_period


def continuous_variants(system, duration, rounds):
    variants = {"scipy Radau": scipy.integrate.Radau, "vslib.ode.Radau": simulation.Radau}
    original = simulation.Radau
    times = {name: [] for name in variants}
    try:
        for _ in range(rounds):
            for name, solver in variants.items():
                simulation.Radau = solver
                seconds, _ = cpu_simulate(system, "continuous", duration)
                times[name].append(seconds)
    finally:
        simulation.Radau = original
    return times


def report(title, times):
    print(title)
    first = statistics.median(next(iter(times.values())))
    for name, values in times.items():
        median = statistics.median(values)
        print(f"  {name:42s} {median:7.3f} CPU-s (median of {len(values)})  x{median / first:.2f}")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--duration", type=float, default=1.0, help="seconds of each run")
    args = parser.parse_args(argv)
    print("LU calls, microseconds per call (median):")
    for size in (6, 131):
        medians = micro(size, args.rounds, number=2000 if size < 50 else 200)
        text = ", ".join(f"{name} {value:.1f}" for name, value in medians.items())
        print(f"  {size} x {size}: {text}")
    system = build_point_system(str(CONFIG))
    times, per_period = analog_variants(system, args.duration, args.rounds)
    report(f"Analog joint loop of experiment A, {args.duration:g} s:", times)
    if per_period is not None:
        print(f"  right-hand sides per camera period: {per_period:.0f}")
    report(
        f"Continuous run of experiment A, {args.duration:g} s:",
        continuous_variants(system, args.duration, args.rounds),
    )


if __name__ == "__main__":
    main()
