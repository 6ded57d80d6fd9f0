"""Benchmark: cost of one control step and wall time of experiment A.

Prints the median cost (microseconds) of one control step of experiment A (controller
(38) plus adaptive law (46) with k = 19 stored frames), with and without input checks,
and the wall time of experiment A in each simulation mode against its simulated time.
Then, with the pybullet extra, the cost of rendering the eye-in-hand camera at 640 x 480
plus the blob detection (goal <= 15 ms a frame) and the realtime factor of the rendered
closed loop at the paper's 15 ms sampling period (goal >= 1). Last, the line control step
of experiment C (controller (62) + law (66), k = 54 frames, goal <= 100 us) and its wall
time. Appended last: the line in pybullet, the cost of rendering the bar at 640 x 480 plus
its Hough detection (full image, and tracked in a band about the previous line; goal
<= 15 ms a frame), and the realtime factor of the rendered line loop at the paper's 27 ms
period. Run with ``make bench``.
Numbers, not asserts: timing never gates a test.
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
LINE_CONFIG = ROOT / "data" / "experiments" / "line.yaml"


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
    frames = FrameSet(system.feature, ctrl.K3, config.frames.k)
    frame_q, frame_y = random_frames(system, config.frames.k, np.random.default_rng(0))
    for j, (q, y) in enumerate(zip(frame_q, frame_y, strict=True)):
        frames.add(0.05 * j, q, y)
    q, qd = system.q0, np.array([0.1, -0.2, 0.3])
    image, _ = system.measure(q)
    theta_hat = system.theta_hat0

    print(f"control step, one point, k = {len(frames)} frames (controller (38) + law (46)):")
    image = system.feature.check_measurement(image)
    unchecked = per_call_us(lambda: ctrl.step(q, qd, image, theta_hat, frames, check=False))
    checked = per_call_us(lambda: ctrl.step(q, qd, image, theta_hat, frames))
    print(f"  unchecked (simulator path): {unchecked:7.1f} us")
    print(f"  checked (public step):      {checked:7.1f} us")

    duration = config.duration
    runs = {
        "continuous (literal gains)": (system, "continuous"),
        f"sampled (gains x {config.sampled.gain_scale:g})": (
            system.with_gains(config.sampled.gain_scale),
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
    main()
    line_section()
    pybullet_section(load_config(CONFIG))
    pybullet_line_section()
