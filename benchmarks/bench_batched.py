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
to the batch per run (the goal is at least 100 at N = 1000). Also the cost of building one
system from its configuration (`vslib.experiments.build_point_system`, with and without
reading the YAML) against `BatchedSystems.from_base` per run, and the largest difference
between the batch's first run and the single run (a sanity check; the tests check 1e-12).
Numbers, not asserts. Run with ``make bench`` or
``python benchmarks/bench_batched.py [--runs N] [--rounds R]``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from vslib.batched import BatchedSystems, simulate_batch  # noqa: E402
from vslib.config import load_config  # noqa: E402
from vslib.experiments import build_point_system  # noqa: E402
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

    loop_cpu, simulate_cpu, batch_cpu, batch_wall = [], [], [], []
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
