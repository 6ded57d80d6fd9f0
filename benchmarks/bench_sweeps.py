"""A sweep through ``vslib sweep`` on Dask, side by side with the single-run loop.

Runs ``vslib sweep data/sweeps/one_point.yaml --runs N`` as a command (interpreter start,
imports, the embedded LocalCluster of 2 worker processes, the tasks, the output written),
times it, and reads its ``summary.json`` for what Dask costs: the cluster's start-up, and
the scheduling overhead, the time the tasks took less the engine's own time per worker
(the chunks' build, engine and reprojection times summed over the workers, divided by
their number). The baseline, in the same run: the single-run sampled loop
(`vslib.simulate.simulate` of the same runs, rebuilt by `vslib.sweeps.run_system`) on a
sample of runs and controllers; the ratio is the loop's time for the sweep's simulations
(on one core) over the sweep's wall time (on two).

Usage: ``python benchmarks/bench_sweeps.py [--runs 10000] [--controllers adaptive,frozen]
[--loop-runs 6]``; ``make bench`` runs it with the defaults (the issue's 10,000 runs, every
controller of the spec, then the adaptive one alone).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from vslib import sweeps  # noqa: E402
from vslib.simulate import simulate  # noqa: E402

SPEC = ROOT / "data" / "sweeps" / "one_point.yaml"


def single_run_seconds(spec, count):
    """Median wall seconds of one single-run sampled simulation of experiment A (the runs
    0 .. count - 1 of the sweep that start, adaptive). The single-run loop evaluates the
    same control and adaptive laws whatever the controller (it has no frozen mode), so
    this is its cost per simulation for every controller of the sweep."""
    spec = sweeps.load_sweep(spec)
    samples = []
    for index in range(count):
        system, problem = sweeps.run_system(spec, index)
        if problem is None:
            start = time.perf_counter()
            simulate(system, mode="sampled", duration=spec.duration)
            samples.append(time.perf_counter() - start)
    return float(np.median(samples))


def run_cli(runs, controllers, out):
    command = [sys.executable, "-m", "vslib.cli", "sweep", str(SPEC), "--runs", str(runs)]
    command += ["--out", str(out), "--no-progress"]
    if controllers:
        command += ["--controllers", controllers]
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
    }
    start = time.perf_counter()
    subprocess.run(command, check=True, env=env, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - start
    return wall, json.loads((Path(out) / "summary.json").read_text(encoding="utf-8"))


def report(runs, controllers, loop, folder):
    wall, summary = run_cli(runs, controllers, Path(folder) / (controllers or "all"))
    labels = summary["variants"]
    rows = summary["n_rows"]
    workers = summary["workers"]
    loop_total = loop * rows
    worker_s = summary["worker_build_s"] + summary["worker_engine_s"]
    worker_s += summary["worker_reprojection_s"]
    scheduling = summary["tasks_s"] - worker_s / workers
    print(
        f"vslib sweep {SPEC.name} --runs {runs}"
        + (f" --controllers {controllers}" if controllers else "")
    )
    print(f"  {runs} runs x {len(labels)} controllers ({', '.join(labels)}) = {rows} simulations")
    print(f"  command wall time {wall:.2f} s (run_sweep's own {summary['wall_time_s']:.2f} s)")
    print(f"  {runs / wall:.0f} runs/s, {rows / wall:.0f} simulations/s")
    print(
        f"  single-run loop: {loop_total:.1f} s for the same simulations on one core"
        f" (median {1e3 * loop:.0f} ms per simulation):"
        f" the sweep is {loop_total / wall:.1f}x faster"
    )
    print(
        f"  Dask: cluster start-up {summary['startup_s']:.2f} s; tasks {summary['tasks_s']:.2f} s"
        f" for {worker_s:.2f} s of engine work on {workers} workers (build"
        f" {summary['worker_build_s']:.2f} s, engine {summary['worker_engine_s']:.2f} s,"
        f" reprojection {summary['worker_reprojection_s']:.2f} s): scheduling overhead"
        f" {scheduling:.2f} s; the rest of the wall time (interpreter, imports, closing the"
        f" cluster, writing) {wall - summary['startup_s'] - summary['tasks_s']:.2f} s"
    )
    engine_wall = summary["worker_engine_s"] / workers
    print(
        f"  wall time less the engine's (engine time over {workers} workers,"
        f" {engine_wall:.2f} s): {wall - engine_wall:.2f} s, of which Dask's own (start-up"
        f" and scheduling) {summary['startup_s'] + scheduling:.2f} s"
    )
    return wall


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10_000)
    parser.add_argument(
        "--controllers", default=None, help="a subset (default: all, then adaptive)"
    )
    parser.add_argument("--loop-runs", type=int, default=6, help="runs of the single-run baseline")
    args = parser.parse_args(argv)
    loop = single_run_seconds(SPEC, args.loop_runs)
    with tempfile.TemporaryDirectory() as folder:
        cases = [args.controllers] if args.controllers else [None, "adaptive"]
        for controllers in cases:
            report(args.runs, controllers, loop, folder)


if __name__ == "__main__":
    main()
