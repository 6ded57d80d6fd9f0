"""Benchmark: cost of one control step and wall time of experiment A.

Prints the median cost (microseconds) of one control step of experiment A (controller
(38) plus adaptive law (46) with k = 19 stored frames), with and without input checks,
and the wall time of experiment A in each simulation mode against its simulated time.
Run with ``make bench``. Numbers, not asserts: timing never gates a test.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from vslib.checks import random_frames  # noqa: E402
from vslib.config import load_config  # noqa: E402
from vslib.estimation import FrameSet  # noqa: E402
from vslib.experiments import build_point_system  # noqa: E402
from vslib.simulate import simulate  # noqa: E402

CONFIG = ROOT / "data" / "experiments" / "one_point.yaml"


def per_call_us(function, repeat=7, number=2000):
    """Median over ``repeat`` batches of the cost of one call, in microseconds."""
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        for _ in range(number):
            function()
        times.append((time.perf_counter() - start) / number * 1e6)
    return statistics.median(times)


def main():
    config = load_config(CONFIG)
    system = build_point_system(config)
    ctrl = system.controller
    frames = FrameSet(system.feature, ctrl.K3, config["frames"]["k"])
    frame_q, frame_y = random_frames(system, config["frames"]["k"], np.random.default_rng(0))
    for j, (q, y) in enumerate(zip(frame_q, frame_y, strict=True)):
        frames.add(0.05 * j, q, y)
    q, qd = system.q0, np.array([0.1, -0.2, 0.3])
    image, _ = system.measure(q)
    theta_hat = system.theta_hat0

    print(f"control step, one point, k = {len(frames)} frames (controller (38) + law (46)):")
    unchecked = per_call_us(lambda: ctrl._step(q, qd, image, theta_hat, frames))
    checked = per_call_us(lambda: ctrl.step(q, qd, image, theta_hat, frames))
    print(f"  unchecked (simulator path): {unchecked:7.1f} us")
    print(f"  checked (public step):      {checked:7.1f} us")

    duration = config["duration"]
    runs = {
        "continuous (literal gains)": (system, "continuous"),
        f"sampled (gains x {config['sampled']['gain_scale']:g})": (
            system.with_gains(config["sampled"]["gain_scale"]),
            "sampled",
        ),
    }
    print(f"experiment A, {duration:g} s simulated:")
    for label, (sys_, mode) in runs.items():
        result = simulate(sys_, mode=mode, duration=duration)
        factor = result.t[-1] / result.wall_time_s
        print(
            f"  {label:28s} wall {result.wall_time_s:6.3f} s  "
            f"{factor:6.1f}x real time  status {result.status}"
        )


if __name__ == "__main__":
    main()
