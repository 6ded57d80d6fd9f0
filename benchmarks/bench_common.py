"""What the benchmark and its baseline worker share: the control-step case of experiment A
and CPU timers. Imports whichever ``vslib`` comes first on ``sys.path`` (this tree, or
the pre-redesign tree in `baseline_worker`), through names both versions have."""

from __future__ import annotations

import time

import numpy as np

from vslib.checks import random_frames
from vslib.estimation import FrameSet
from vslib.experiments import build_point_system
from vslib.simulate import simulate


def step_case(config_path):
    """Experiment A's controller with ``k`` random stored frames and one state.

    Returns ``(system, ctrl, arguments)`` with ``arguments = (q, qd, y, theta_hat, frames)``
    of ``ctrl.step``: ``q0``, ``qd = (0.1, -0.2, 0.3)``, the true image at ``q0``.
    """
    system = build_point_system(str(config_path))
    ctrl = system.controller
    k = system.policy.k
    frames = FrameSet(system.feature, ctrl.K3, k)
    frame_q, frame_y = random_frames(system, k, np.random.default_rng(0))
    for j, (q, y) in enumerate(zip(frame_q, frame_y, strict=True)):
        frames.add(0.05 * j, q, y)
    q, qd = np.array(system.q0, dtype=float), np.array([0.1, -0.2, 0.3])
    image = system.feature.check_measurement(system.measure(q)[0])
    return system, ctrl, (q, qd, image, np.array(system.theta_hat0, dtype=float), frames)


def cpu_per_call(function, number):
    """CPU seconds per call of ``function()`` over ``number`` calls."""
    start = time.process_time()
    for _ in range(number):
        function()
    return (time.process_time() - start) / number


def cpu_call(function):
    """CPU seconds of one call of ``function()`` and its result."""
    start = time.process_time()
    result = function()
    return time.process_time() - start, result


def cpu_simulate(system, mode, duration):
    """CPU seconds of one whole ``simulate()`` (loop and post-processing) and its result."""
    return cpu_call(lambda: simulate(system, mode=mode, duration=duration))
