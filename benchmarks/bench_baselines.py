"""CPU cost of one control step of each controller of notebook 06, side by side.

Experiment A (one point, 3 joints) and the PUMA (four points, 6 joints): the adaptive
step (38) + (46) is the reference; the frozen and calibrated steps skip the adaptive law;
classical IBVS forms the interaction matrix, the camera Jacobian and one small solve. For
comparison, the peer's step (machinevision-toolbox's ``CentralCamera.visjac_p`` and
``numpy.linalg.pinv`` of the camera-space law, no arm and no dynamics) where that package
is installed. Medians of interleaved rounds (CPU time per call), ratios to the adaptive
step of the same experiment.

Run: ``python benchmarks/bench_baselines.py`` (``make bench`` runs it too).
"""

from __future__ import annotations

import statistics
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_common import cpu_per_call  # noqa: E402

import vslib.baselines as vb  # noqa: E402
from vslib.checks import random_frames  # noqa: E402
from vslib.estimation import FrameSet  # noqa: E402

EXPERIMENTS = {"A": "data/experiments/one_point.yaml", "six_dof": "data/experiments/six_dof.yaml"}


def step_timers(path, settings, rng):
    """``{controller: callable}``: one step of each controller at the start of ``path``."""
    timers = {}
    for name in vb.CONTROLLERS:
        system = vb.build_baseline(ROOT / path, name, ibvs=settings.ibvs)
        ctrl = system.controller
        frames = FrameSet(system.feature, ctrl.K3, system.policy.k)
        frame_q, frame_y = random_frames(system, system.policy.k, rng)
        for j, (q, y) in enumerate(zip(frame_q, frame_y, strict=True)):
            frames.add(0.05 * j, q, y)
        q = np.array(system.q0, dtype=float)
        qd = 0.1 * np.ones(system.arm.n)
        image = system.feature.check_measurement(system.measure(q)[0])
        theta_hat = np.array(system.theta_hat0, dtype=float)

        def step(ctrl=ctrl, args=(q, qd, image, theta_hat, frames)):
            return ctrl.step(*args, check=False)

        timers[name] = step
    return timers


def peer_timer(path):
    """The peer's camera-space IBVS step on the same image, or None without the package."""
    try:
        from machinevisiontoolbox import CentralCamera
    except ImportError:
        return None
    system = vb.build_baseline(
        ROOT / path, "ibvs_true", ibvs=vb.load_baselines(ROOT / "data/baselines.yaml").ibvs
    )
    K = system.camera.K
    camera = CentralCamera(f=1.0, rho=(1.0 / K[0, 0], 1.0 / K[1, 1]), pp=(K[0, 2], K[1, 2]))
    image, depth = system.measure(system.q0)
    error = (image - system.yd).ravel()

    def step():
        jacobian = camera.visjac_p(image.T, depth)
        return -2.0 * np.linalg.pinv(jacobian) @ error

    return step


def main(rounds=7, number=300):
    settings = vb.load_baselines(ROOT / "data/baselines.yaml")
    rng = np.random.default_rng(0)
    timers = {}
    for experiment, path in EXPERIMENTS.items():
        for name, step in step_timers(path, settings, rng).items():
            timers[(experiment, name)] = step
        peer = peer_timer(path)
        if peer is not None:
            timers[(experiment, "peer: visjac_p + pinv (no arm)")] = peer
    samples = {key: [] for key in timers}
    for _ in range(rounds):  # interleaved: the machine's load hits every timer alike
        for key, step in timers.items():
            samples[key].append(cpu_per_call(step, number))
    print(f"CPU time per control step, median of {rounds} interleaved rounds of {number} calls")
    print(f"{'experiment':10s}  {'controller':34s}  {'us':>8s}  {'/ adaptive':>10s}")
    for (experiment, name), values in samples.items():
        median = statistics.median(values)
        reference = statistics.median(samples[(experiment, "adaptive")])
        print(f"{experiment:10s}  {name:34s}  {1e6 * median:8.1f}  {median / reference:10.2f}")


if __name__ == "__main__":
    main()
