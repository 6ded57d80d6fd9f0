"""Benchmark: the control step and whole runs of experiment A, side by side with the code
before the engine redesign, then the line step, the pybullet plant and the line in it.

First, in one run, interleaved rounds of the baseline and of this tree (medians of the
CPU time, and the ratios): the checked public control step and the unchecked one of
experiment A (controller (38) plus adaptive law (46), one point, k = 19 stored frames),
and a whole ``simulate()`` of experiment A, continuous (5 s, literal gains) and sampled
(8 s, gains x 5e-4). The baseline is the pre-redesign tree when it is at hand
(``VSLIB_BASELINE_ROOT``, default ``/tmp/wt``: imported in a subprocess,
`baseline_worker`); a frozen copy in this folder is always timed too and stands in for it
otherwise: `baseline_step` (the old control step) and, for ``simulate()``, this tree's loop
with the per-sample post-processing of `per_sample_reference`.

Then, with the pybullet extra, the cost of rendering the eye-in-hand camera at 640 x 480
plus the blob detection (goal <= 15 ms a frame) and the realtime factor of the rendered
closed loop at the paper's 15 ms sampling period (goal >= 1). Last, the line control step
of experiment C (controller (62) + law (66), k = 54 frames, goal <= 100 us) and its wall
time. Appended last: the line in pybullet, the cost of rendering the bar at 640 x 480 plus
its Hough detection (full image, and tracked in a band about the previous line; goal
<= 15 ms a frame), and the realtime factor of the rendered line loop at the paper's 27 ms
period. Run with ``make bench`` (``--rounds N`` sets the rounds of the side-by-side part).
Numbers, not asserts: timing never gates a test.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

ROOT = Path(__file__).resolve().parents[1]
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(ROOT))
sys.path.insert(1, str(HERE))

from baseline_step import BaselinePointStep  # noqa: E402
from bench_common import cpu_per_call, cpu_simulate, step_case  # noqa: E402
from per_sample_reference import assemble_per_sample, post_process_result  # noqa: E402

from vslib.config import load_config  # noqa: E402
from vslib.estimation import FrameSet  # noqa: E402
from vslib.experiments import build_point_system  # noqa: E402
from vslib.lyapunov import controller_gravity, lyapunov_along, sample_terms  # noqa: E402
from vslib.simulate import simulate  # noqa: E402

CONFIG = ROOT / "data" / "experiments" / "one_point.yaml"
LINE_CONFIG = ROOT / "data" / "experiments" / "line.yaml"
#: The module `vslib.simulate` (``vslib.simulate`` is also the function, at the top level).
SIMULATION = importlib.import_module("vslib.simulate")
BASELINE_ROOT = Path(os.environ.get("VSLIB_BASELINE_ROOT", "/tmp/wt"))
#: Control steps per timed batch, in each round.
STEP_CALLS = 2000


def per_call_us(function, repeat=7, number=2000):
    """Median over ``repeat`` batches of the cost of one call, in microseconds."""
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        for _ in range(number):
            function()
        times.append((time.perf_counter() - start) / number * 1e6)
    return statistics.median(times)


class TreeBaseline:
    """The pre-redesign tree at ``root``, timed in a `baseline_worker` subprocess."""

    def __init__(self, root):
        self.process = subprocess.Popen(
            [sys.executable, str(HERE / "baseline_worker.py"), str(root)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            cwd=str(HERE),
        )
        self.vslib = json.loads(self.process.stdout.readline())["vslib"]

    def _ask(self, **request):
        self.process.stdin.write(json.dumps(request) + "\n")
        self.process.stdin.flush()
        return json.loads(self.process.stdout.readline())

    def step(self, check):
        answer = self._ask(op="step", check=check, number=STEP_CALLS)
        return answer["seconds"], [np.array(part) for part in answer["out"]]

    def simulate(self, mode, duration, gain_scale):
        return self._ask(op="simulate", mode=mode, duration=duration, gain_scale=gain_scale)[
            "seconds"
        ]

    def close(self):
        with contextlib.suppress(OSError, ValueError):
            self.process.stdin.write(json.dumps({"op": "quit"}) + "\n")
            self.process.stdin.close()
        self.process.wait(timeout=30)


def tree_baseline():
    """A `TreeBaseline` if a pre-redesign tree is at `BASELINE_ROOT`, else None."""
    if not (BASELINE_ROOT / "vslib" / "__init__.py").is_file():
        return None
    if BASELINE_ROOT.resolve() == ROOT:
        return None
    try:
        return TreeBaseline(BASELINE_ROOT)
    except (OSError, ValueError) as error:  # a broken tree: fall back to the frozen copy
        print(f"(baseline tree at {BASELINE_ROOT} unusable: {error})")
        return None


@contextlib.contextmanager
def per_sample_post_processing():
    """``simulate()`` with the per-sample post-processing (the frozen baseline run)."""
    batched = SIMULATION.assemble_result
    SIMULATION.assemble_result = assemble_per_sample
    try:
        yield
    finally:
        SIMULATION.assemble_result = batched


def cpu_post_processing(system, result):
    """CPU seconds of the batched and of the per-sample post-processing of ``result``."""
    with threadpool_limits(limits=1, user_api="blas"):  # as in assemble_result
        start = time.process_time()
        with np.errstate(all="ignore"):
            terms = sample_terms(system, result.q, result.qd, result.theta_hat)
            controller_gravity(system.controller, system.arm, result.q)
            lyapunov_along(system, result, terms)
        batched = time.process_time() - start
        start = time.process_time()
        post_process_result(system, result)
        per_sample = time.process_time() - start
    return batched, per_sample


def relative_difference(first, second):
    return max(
        float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))
        for a, b in zip(first, second, strict=True)
    )


def side_by_side(rounds):
    """The baseline and this tree in interleaved rounds: medians and ratios, one table."""
    config = load_config(CONFIG)
    system, ctrl, arguments = step_case(CONFIG)
    frozen = BaselinePointStep(ctrl)
    tree = tree_baseline()
    runs = {
        "continuous": (system, "continuous", config.duration, 1.0),
        "sampled": (
            system.with_gains(config.sampled.gain_scale),
            "sampled",
            config.sampled.duration,
            config.sampled.gain_scale,
        ),
    }

    def step_timer(step, check):
        return lambda: cpu_per_call(lambda: step(*arguments, check=check), STEP_CALLS)

    contenders = {}  # row -> {column: timer returning CPU seconds}
    for check, row in ((True, "step, checked"), (False, "step, unchecked")):
        contenders[row] = {
            "new": step_timer(ctrl.step, check),
            "frozen": step_timer(frozen.step, check),
        }
        if tree is not None:
            contenders[row]["tree"] = lambda check=check: tree.step(check)[0]
    outputs = {}  # the new code's result of each run, for the post-processing rows

    def new_run(name, run_system, mode, duration):
        seconds, outputs[name] = cpu_simulate(run_system, mode, duration)
        return seconds

    def frozen_run(run_system, mode, duration):
        with per_sample_post_processing():
            return cpu_simulate(run_system, mode, duration)[0]

    for name, (run_system, mode, duration, scale) in runs.items():
        arguments_run = (run_system, mode, duration)
        contenders[f"simulate, {name}"] = {
            "new": lambda name=name, a=arguments_run: new_run(name, *a),
            "frozen": lambda a=arguments_run: frozen_run(*a),
        }
        if tree is not None:
            contenders[f"simulate, {name}"]["tree"] = lambda m=mode, d=duration, g=scale: (
                tree.simulate(m, d, g)
            )
    times = {}  # (row, column) -> CPU seconds of each round
    for r in range(rounds):
        for row, timers in contenders.items():
            order = list(timers.items())
            for column, timer in order[r % len(order) :] + order[: r % len(order)]:
                times.setdefault((row, column), []).append(timer())
        for name, (run_system, *_) in runs.items():
            batched, per_sample = cpu_post_processing(run_system, outputs[name])
            times.setdefault((f"post-processing, {name}", "new"), []).append(batched)
            times.setdefault((f"post-processing, {name}", "frozen"), []).append(per_sample)
    new_out = ctrl.step(*arguments)
    agreement = {"frozen copy": relative_difference(frozen.step(*arguments), new_out)}
    if tree is not None:
        agreement[f"tree {BASELINE_ROOT}"] = relative_difference(tree.step(True)[1], new_out)
        tree.close()

    labels = {
        "step, checked": f"control step, checked (public), k = {len(arguments[-1])}",
        "step, unchecked": "control step, unchecked (simulator path)",
        "simulate, continuous": f"simulate A continuous, {config.duration:g} s, literal gains",
        "simulate, sampled": (
            f"simulate A sampled, {config.sampled.duration:g} s, gains x "
            f"{config.sampled.gain_scale:g}"
        ),
        "post-processing, continuous": "  post-processing only, A continuous",
        "post-processing, sampled": "  post-processing only, A sampled",
    }
    baseline_column = "tree" if tree is not None else "frozen"
    print(f"Side by side in one run (CPU time; medians of {rounds} interleaved rounds):")
    if tree is not None:
        print(f"  pre-redesign = the tree {BASELINE_ROOT} (vslib from {tree.vslib}), timed in")
        print("                 a subprocess (benchmarks/baseline_worker.py)")
    else:
        print(f"  pre-redesign = not found at {BASELINE_ROOT} (set VSLIB_BASELINE_ROOT): the")
        print("                 speed-up is against the frozen copy")
    print("  frozen copy  = benchmarks/baseline_step.py (the old step); for simulate(), this")
    print("                 tree's loop + the per-sample post-processing of")
    print("                 benchmarks/per_sample_reference.py")
    print(f"  {'':46s} {'pre-redesign':>12s} {'frozen copy':>12s} {'new':>10s} {'speed-up':>9s}")

    def show(seconds, unit, width=10):
        if seconds is None:
            return f"{'-':>{width}s}"
        text = f"{seconds * 1e6:.1f} us" if unit == "us" else f"{seconds:.3f} s"
        return f"{text:>{width}s}"

    for row, label in labels.items():
        unit = "us" if row.startswith("step") else "s"
        medians = {
            column: statistics.median(times[(row, column)]) if (row, column) in times else None
            for column in ("tree", "frozen", "new")
        }
        base = medians[baseline_column] if not row.startswith("post") else medians["frozen"]
        ratio = f"{base / medians['new']:8.2f}x" if base and medians["new"] else ""
        print(
            f"  {label:46s} {show(medians['tree'], unit, 12)} {show(medians['frozen'], unit, 12)}"
            f" {show(medians['new'], unit)} {ratio:>9s}"
        )
    against = "pre-redesign" if tree is not None else "frozen copy"
    print(f"  speed-up = {against} / new (post-processing rows: frozen copy / new)")
    for name, value in agreement.items():
        print(f"  the step's outputs agree with the {name}'s to {value:.1e} (relative)")
    for name, result in outputs.items():
        print(f"  new {name} run: {result.t.size} samples, status {result.status}")


def main(rounds=7):
    side_by_side(rounds)
    config = load_config(CONFIG)
    print(f"experiment A wall time (this tree), {config.duration:g} s simulated:")
    system = build_point_system(config)
    for label, sys_, mode in (
        ("continuous (literal gains)", system, "continuous"),
        (
            f"sampled (gains x {config.sampled.gain_scale:g})",
            system.with_gains(config.sampled.gain_scale),
            "sampled",
        ),
    ):
        start = time.perf_counter()
        result = simulate(sys_, mode=mode, duration=config.duration)
        total = time.perf_counter() - start
        print(
            f"  {label:28s} wall {total:6.3f} s (loop {result.wall_time_s:6.3f} s)  "
            f"{result.t[-1] / total:6.1f}x real time  status {result.status}"
        )


def _rendered_frame(system):
    """One rendered camera image at ``q0`` and the median render cost (ms)."""
    from vslib.plant_pybullet import Scene

    with Scene.for_system(system) as scene:
        scene.reset(system.q0)
        image = scene.render()
        render = per_call_us(scene.render, repeat=5, number=20) / 1e3
    return image, render


def _closed_loop_table(system, config, title):
    """Realtime factor of the pybullet loop, 2 s, for ideal, configured and model sensing."""
    from vslib.plant_pybullet import SensingOptions, simulate_pybullet

    period = config.sampling_period
    duration = 2.0
    runs = {
        "ideal sensing, rendered image": SensingOptions.ideal(features="rendered"),
        "sensing of the config": SensingOptions.from_config(config.sensing),
        "ideal sensing, model features": SensingOptions.ideal(features="model"),
    }
    print(f"{title} at the {1e3 * period:g} ms sampling period, {duration:g} s simulated:")
    for label, sensing in runs.items():
        result = simulate_pybullet(system, duration=duration, sensing=sensing)
        print(
            f"  {label:30s} wall {result.wall_time_s:6.3f} s  "
            f"{result.realtime_factor:6.2f}x real time  status {result.status}"
        )


def pybullet_section(config):
    """Render + detection at 640 x 480, and the rendered closed loop's realtime factor."""
    try:
        import vslib.plant_pybullet  # noqa: F401 - is the pybullet extra installed?
        from vslib.vision import blob_centroid
    except ImportError as error:  # the pybullet extra is not installed
        print(f"pybullet plant: skipped ({error})")
        return
    system = build_point_system(config).with_gains(config.sampled.gain_scale)
    camera = system.camera
    image, render = _rendered_frame(system)
    detect = per_call_us(lambda: blob_centroid(image, "r"), repeat=5, number=200) / 1e3
    print(f"pybullet plant, camera {camera.width} x {camera.height} (TinyRenderer, goal <= 15 ms):")
    print(f"  render (getCameraImage):    {render:7.2f} ms")
    print(f"  blob detection:             {detect:7.2f} ms")
    print(f"  render + detection:         {render + detect:7.2f} ms per frame")
    _closed_loop_table(system, config, "closed loop")


def _line_step_us(system, k):
    """Median cost (us) of the line control step, unchecked and checked, with k frames."""
    ctrl = system.controller
    frames = FrameSet(system.feature, ctrl.K3, k)
    rng = np.random.default_rng(0)
    for j in range(k):
        q = system.q0 + rng.uniform(-0.05, 0.05, size=system.arm.n)
        frames.add(0.027 * j, q, system.measure(q)[0])
    q, qd = system.q0, np.array([0.1, -0.2, 0.3])
    normal, _ = system.measure(q)
    theta_hat = system.theta_hat0
    unchecked = per_call_us(lambda: ctrl.step(q, qd, normal, theta_hat, frames, check=False))
    checked = per_call_us(lambda: ctrl.step(q, qd, normal, theta_hat, frames))
    return unchecked, checked


def line_section():
    """One control step of experiment C: controller (62) + adaptive law (66), k = 54 frames
    (goal <= 100 us), for both parameterizations, and the wall time of experiment C."""
    from vslib.experiments import build_line_system

    config = load_config(LINE_CONFIG)
    k = config.frames.k
    for parameterization in ("paper", "minimal"):
        system = build_line_system(config, parameterization=parameterization)
        unchecked, checked = _line_step_us(system, k)
        print(
            f"control step, one line, {parameterization} ({system.feature.n_params} parameters), "
            f"k = {k} frames (controller (62) + law (66), goal <= 100 us):"
        )
        print(f"  unchecked (simulator path): {unchecked:7.1f} us")
        print(f"  checked (public step):      {checked:7.1f} us")
    system = build_line_system(config)
    duration = config.duration
    print(f"experiment C, {duration:g} s simulated:")
    for label, sys_, mode in (
        ("continuous (gains of line.yaml)", system, "continuous"),
        (
            f"sampled (gains x {config.sampled.gain_scale:g})",
            system.with_gains(config.sampled.gain_scale),
            "sampled",
        ),
    ):
        result = simulate(sys_, mode=mode, duration=duration)
        factor = result.t[-1] / result.wall_time_s
        print(
            f"  {label:32s} wall {result.wall_time_s:6.3f} s  "
            f"{factor:6.1f}x real time  status {result.status}"
        )


def pybullet_line_section():
    """Experiment C in pybullet: render + Hough detection of the bar at 640 x 480 (goal
    <= 15 ms a frame) and the realtime factor of the rendered line loop (goal >= 1)."""
    try:
        import vslib.plant_pybullet  # noqa: F401 - is the pybullet extra installed?
        from vslib.vision import LineTracker, detect_line
    except ImportError as error:
        print(f"pybullet line plant: skipped ({error})")
        return
    from vslib.experiments import build_line_system

    config = load_config(LINE_CONFIG)
    system = build_line_system(config).with_gains(config.sampled.gain_scale)
    camera = system.camera
    image, render = _rendered_frame(system)
    full = per_call_us(lambda: detect_line(image, "b"), repeat=5, number=50) / 1e3
    tracker = LineTracker()
    tracker.measure(image)
    tracked = per_call_us(lambda: tracker.measure(image), repeat=5, number=50) / 1e3
    print(
        f"pybullet line, camera {camera.width} x {camera.height} (TinyRenderer, bar of "
        "experiment C, goal <= 15 ms):"
    )
    print(f"  render (getCameraImage):    {render:7.2f} ms")
    print(f"  Hough, whole image:         {full:7.2f} ms (first frame, or a lost track)")
    print(f"  Hough, tracked band:        {tracked:7.2f} ms")
    print(f"  render + tracked detection: {render + tracked:7.2f} ms per frame")
    _closed_loop_table(system, config, "line closed loop")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=7, help="interleaved rounds (default 7)")
    main(parser.parse_args().rounds)
    line_section()
    pybullet_section(load_config(CONFIG))
    pybullet_line_section()
