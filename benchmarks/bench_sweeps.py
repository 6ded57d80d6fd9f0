"""A sweep through ``vslib sweep`` on Dask, side by side with the single-run loop.

Runs ``vslib sweep data/sweeps/one_point.yaml --runs N`` as a command (interpreter start,
imports, the embedded LocalCluster of 2 worker processes (``--workers 2``, whatever the
cores), the tasks, the output written),
times it, and reads its ``summary.json`` for what Dask costs: the cluster's start-up, and
the scheduling overhead, the time the tasks took less the engine's own time per worker
(the chunks' build, engine and reprojection times summed over the workers, divided by
their number). The baseline, in the same run: the single-run sampled loop
(`vslib.simulate.simulate` of the same runs, rebuilt by `vslib.sweeps.run_system`) on a
sample of runs and controllers; the ratio is the loop's time for the sweep's simulations
(on one core) over the sweep's wall time (on two).

Then the memory trim that Dask's nanny sets in its workers (``MALLOC_TRIM_THRESHOLD_=65536``,
which the embedded cluster turns off: `vslib.sweeps.MALLOC_TRIM_SETTING`): one chunk of
experiment B's sweep (``data/sweeps/three_points.yaml``) in a fresh interpreter with that
setting and without it, side by side in the same run, median CPU seconds per chunk.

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


#: Worker processes of the embedded cluster: the two cores of the machines we measure on.
WORKERS = 2


def run_cli(runs, controllers, out):
    command = [sys.executable, "-m", "vslib.cli", "sweep", str(SPEC), "--runs", str(runs)]
    command += ["--out", str(out), "--no-progress", "--workers", str(WORKERS)]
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


TRIM_SPEC = ROOT / "data" / "sweeps" / "three_points.yaml"
#: Times one chunk of TRIM_SPEC, after a small one that compiles the kernels: CPU seconds.
CHUNK_SCRIPT = """
import json, sys, time
from vslib import sweeps
job = sweeps.make_job(sweeps.load_sweep(sys.argv[1]))
runs, repeats = int(sys.argv[2]), int(sys.argv[3])
sweeps.run_chunk(job, 0, 10)
seconds = []
for _ in range(repeats):
    start = time.process_time()
    sweeps.run_chunk(job, 0, runs)
    seconds.append(time.process_time() - start)
print(json.dumps(seconds))
"""


def chunk_seconds(trim, runs, repeats):
    """CPU seconds of each of ``repeats`` chunks of ``runs`` runs, in a fresh interpreter,
    with Dask's ``MALLOC_TRIM_THRESHOLD_=65536`` (``trim``) or glibc's default."""
    env = {key: value for key, value in os.environ.items() if key != "MALLOC_TRIM_THRESHOLD_"}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
    if trim:
        env["MALLOC_TRIM_THRESHOLD_"] = "65536"
    command = [sys.executable, "-c", CHUNK_SCRIPT, str(TRIM_SPEC), str(runs), str(repeats)]
    done = subprocess.run(command, check=True, env=env, capture_output=True, text=True)
    return json.loads(done.stdout.splitlines()[-1])


def report_trim(runs, repeats):
    samples = {True: [], False: []}
    for _ in range(2):  # alternated, so that a slow spell of the machine hits both
        for trim in (True, False):
            samples[trim] += chunk_seconds(trim, runs, repeats)
    with_trim, without = (float(np.median(samples[trim])) for trim in (True, False))
    print(f"one chunk of {TRIM_SPEC.name}, {runs} runs, median of {2 * repeats} (CPU s):")
    print(f"  MALLOC_TRIM_THRESHOLD_=65536 (a Dask nanny's worker)  {with_trim:.2f}")
    print(f"  glibc's default (vslib's embedded cluster)            {without:.2f}")
    print(f"  ratio {with_trim / without:.2f}x")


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
    parser.add_argument("--trim-runs", type=int, default=250, help="runs of the trim chunk")
    parser.add_argument("--trim-repeats", type=int, default=3, help="chunks per interpreter")
    args = parser.parse_args(argv)
    report_trim(args.trim_runs, args.trim_repeats)
    loop = single_run_seconds(SPEC, args.loop_runs)
    with tempfile.TemporaryDirectory() as folder:
        cases = [args.controllers] if args.controllers else [None, "adaptive"]
        for controllers in cases:
            report(args.runs, controllers, loop, folder)


if __name__ == "__main__":
    main()
