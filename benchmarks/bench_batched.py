"""Benchmark: the batched sampled-mode engine (`vslib.batched.simulate_batch`) against the
single-run sampled loop, side by side in one run.

Experiment A (``data/experiments/one_point.yaml``), sampled mode with the configuration's
rescaled gains (``sampled.gain_scale``), the sampled duration (8 s). In interleaved rounds:

* the single-run loop, `vslib.simulate.run_sampled` with `vslib.simulate.ExactPlant` (what
  the batch reproduces), and the whole ``simulate(system, mode="sampled")`` (the loop plus
  its post-processing), CPU seconds per run;
* the batch of ``N`` runs (default 1000; the initial estimates perturbed by 1 % so that the
  runs differ), wall and CPU seconds, on one BLAS thread.

Reported: medians, runs per second, the per-run cost and the ratio of the single-run loop
to the batch per run (the goal is at least 100 at N = 1000); with numba installed (the
``fast`` extra) also the numpy path alone and numba's warm-up in a fresh process (compiling,
and loading from its cache). Also the cost of building one
system from its configuration (`vslib.experiments.build_point_system`, with and without
reading the YAML) against `BatchedSystems.from_base` per run, and the largest difference
between the batch's first run and the single run (a sanity check; the tests check 1e-12).
Numbers, not asserts. Run with ``make bench`` or
``python benchmarks/bench_batched.py [--runs N] [--rounds R]``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from vslib.batched import BatchedSystems, simulate_batch  # noqa: E402
from vslib.config import load_config  # noqa: E402
from vslib.experiments import build_point_system  # noqa: E402
from vslib.kernels import NUMBA_VARIABLE, compiled  # noqa: E402
from vslib.simulate import ExactPlant, run_sampled, simulate  # noqa: E402

CONFIG = ROOT / "data" / "experiments" / "one_point.yaml"


def cpu(function):
    """``(CPU seconds, wall seconds, result)`` of ``function()``."""
    wall, start = time.perf_counter(), time.process_time()
    result = function()
    return time.process_time() - start, time.perf_counter() - wall, result


def build_costs(config, repeat=20):
    """Median seconds per system: build_point_system from a loaded config, from the file."""
    loaded, from_file = [], []
    for _ in range(repeat):
        start = time.perf_counter()
        build_point_system(config).with_gains(config.sampled.gain_scale)
        loaded.append(time.perf_counter() - start)
        start = time.perf_counter()
        cfg = load_config(CONFIG)
        build_point_system(cfg).with_gains(cfg.sampled.gain_scale)
        from_file.append(time.perf_counter() - start)
    return statistics.median(loaded), statistics.median(from_file)


WARM_UP = """
import time
import numpy as np
from vslib.kernels import compiled
from vslib.robots import PaperArm
arm, rows = PaperArm(), np.zeros((64, 3))
start = time.perf_counter()
compiled("rk4_hold")(rows, rows, rows, 0.015, 4, arm.dynamics_constants, rows.copy(), rows.copy())
print(time.perf_counter() - start)
"""


def numba_warm_up(cache_dir=None):
    """Seconds of the first compiled call in a fresh process: numba's compilation (with an
    empty ``cache_dir``) or the load from its cache (``None``: the cache beside vslib)."""
    env = dict(os.environ)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = str(cache_dir)
    run = subprocess.run(
        [sys.executable, "-c", WARM_UP], capture_output=True, text=True, check=True, env=env,
        cwd=ROOT,
    )  # fmt: skip
    return float(run.stdout.strip().splitlines()[-1])


def without_numba(function):
    """``function()`` with the numpy paths (`vslib.kernels.NUMBA_VARIABLE` = 0)."""
    old = os.environ.get(NUMBA_VARIABLE)
    os.environ[NUMBA_VARIABLE] = "0"
    try:
        return function()
    finally:
        if old is None:
            del os.environ[NUMBA_VARIABLE]
        else:
            os.environ[NUMBA_VARIABLE] = old


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1000, help="runs in the batch (N)")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds")
    args = parser.parse_args(argv)

    config = load_config(CONFIG)
    system = build_point_system(config).with_gains(config.sampled.gain_scale)
    duration = config.sampled.duration
    rng = np.random.default_rng(0)
    perturbed = system.theta_hat0 * (
        1 + 0.01 * rng.standard_normal((args.runs, system.feature.n_params))
    )
    perturbed[0] = system.theta_hat0
    batch_systems = BatchedSystems.from_base(system, theta_hat0=perturbed)

    numba = compiled("rk4_hold") is not None
    loop_cpu, simulate_cpu, batch_cpu, batch_wall, numpy_cpu = [], [], [], [], []
    simulate_batch(batch_systems.take(slice(0, 2)), duration=0.1)  # warm-up (imports, caches)
    for _ in range(args.rounds):
        with threadpool_limits(limits=1, user_api="blas"):
            seconds, _, single = cpu(lambda: run_sampled(system, ExactPlant(system), duration))
        loop_cpu.append(seconds)
        seconds, _, result = cpu(lambda: simulate(system, mode="sampled", duration=duration))
        simulate_cpu.append(seconds)
        seconds, wall, batch = cpu(lambda: simulate_batch(batch_systems, duration=duration))
        batch_cpu.append(seconds)
        batch_wall.append(wall)
        if numba:
            seconds, _, _ = without_numba(
                lambda: cpu(lambda: simulate_batch(batch_systems, duration=duration))
            )
            numpy_cpu.append(seconds)

    loop, whole = statistics.median(loop_cpu), statistics.median(simulate_cpu)
    per_run_cpu = statistics.median(batch_cpu) / args.runs
    per_run_wall = statistics.median(batch_wall) / args.runs
    print(
        f"Experiment A, sampled, {duration:g} s simulated per run, {args.rounds} interleaved"
        " rounds (medians)"
    )
    print(f"  single-run loop (run_sampled + ExactPlant):  {loop * 1e3:8.1f} ms CPU per run")
    print(f"  single run, simulate(mode='sampled'):       {whole * 1e3:8.1f} ms CPU per run")
    print(
        f"  batch of N = {args.runs}: {statistics.median(batch_wall):.2f} s wall, "
        f"{statistics.median(batch_cpu):.2f} s CPU: {per_run_cpu * 1e3:.3f} ms CPU per run, "
        f"{1 / per_run_wall:,.0f} runs/s"
    )
    print(
        f"  ratio single-run loop / batch per run: {loop / per_run_cpu:.0f}x "
        f"(simulate() / batch: {whole / per_run_cpu:.0f}x; goal >= 100x at N = 1000)"
    )
    if numba:
        numpy_run = statistics.median(numpy_cpu) / args.runs
        with tempfile.TemporaryDirectory() as empty:
            first = numba_warm_up(empty)
        cached = numba_warm_up()
        print(
            f"  with numba (the fast extra; the numbers above): the numpy path alone"
            f" {numpy_run * 1e3:.3f} ms CPU per run ({loop / numpy_run:.0f}x); numba's warm-up"
            f" in a fresh process: {first:.2f} s compiling, {cached:.2f} s from its cache"
            f" (once per process: {first / args.runs * 1e3:.2f} ms per run of this batch)"
        )
    else:
        print("  numba is not installed (the fast extra): the numpy path")
    statuses, counts = np.unique(batch.status, return_counts=True)
    print(f"  statuses in the batch: {dict(zip(statuses.tolist(), counts.tolist(), strict=True))}")
    t, states = single[0], single[1]
    n = system.arm.n
    q_difference = np.abs(batch.q_end[0] - states[-1, :n]).max()
    theta_end = states[-1, 2 * n :]
    theta_difference = np.abs(batch.theta_hat_end[0] - theta_end).max() / np.abs(theta_end).max()
    print(
        f"  batch run 0 vs the single run: |q| {q_difference:.1e} rad, theta_hat (relative)"
        f" {theta_difference:.1e}, stop time {batch.stop_time_s[0]:g} s vs {t[-1]:g} s"
    )
    loaded, from_file = build_costs(config)
    start = time.perf_counter()
    big = BatchedSystems.from_base(
        system, theta_hat0=np.repeat(system.theta_hat0[None], 10_000, axis=0)
    )
    from_base = (time.perf_counter() - start) / len(big)
    print(
        f"Building runs: build_point_system {loaded * 1e3:.2f} ms per system from a loaded config,"
        f" {from_file * 1e3:.2f} ms with load_config; BatchedSystems.from_base "
        f"{from_base * 1e6:.2f} us per run (10,000 runs)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
