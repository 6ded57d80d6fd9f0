"""CPU cost of what the notebooks spend their time on, each beside its baseline.

- saving a figure: `vslib.figures.save_figure` (one draw per file: the PNG's lays the
  figure out and measures it, the PDF is drawn in that layout) against matplotlib's plain
  ``savefig`` of the PDF and the PNG with ``bbox_inches="tight"`` (each file laid out,
  measured and drawn again: four draws);
- the frames of an animation: blitted (`ImageAnimation` with its moving artists) against
  a full redraw of every frame (the same animation with ``animated = ()``);
- the JS player: `ImageAnimation.html` (matplotlib's HTMLWriter fed the cached frames)
  against ``FuncAnimation.to_jshtml`` of a figure that shows each cached frame;
- the camera image of a point run: `Scene.render_markers` (the markers' windows) against
  `Scene.render` (the whole 640 x 480 image);
- `vslib.checks.ranks_along` and `vslib.checks.random_frames` against their per-sample
  forms (``per_sample_reference.py``).

Medians of interleaved rounds (CPU seconds per call), and the ratio baseline / ours.
Run: ``python benchmarks/bench_outputs.py`` (``make bench`` runs it too).
"""

from __future__ import annotations

import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from unittest import mock

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
from matplotlib.animation import FuncAnimation  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from per_sample_reference import random_frames_one_at_a_time, ranks_per_sample  # noqa: E402

from vslib import figures  # noqa: E402
from vslib.animations import animate_image_plane, predicted_features  # noqa: E402
from vslib.checks import random_frames, ranks_along  # noqa: E402
from vslib.experiments import build_point_system  # noqa: E402
from vslib.simulate import simulate  # noqa: E402

ROUNDS = 5
EXPERIMENTS = ROOT / "data" / "experiments"


def cpu(function):
    start = time.process_time()
    function()
    return time.process_time() - start


def interleaved(pairs, rounds=ROUNDS):
    """``{name: (ours, baseline)}`` medians of ``rounds`` interleaved calls of each."""
    times = {name: ([], []) for name in pairs}
    for _ in range(rounds):
        for name, (ours, baseline) in pairs.items():
            times[name][0].append(cpu(ours))
            times[name][1].append(cpu(baseline))
    return {name: (statistics.median(a), statistics.median(b)) for name, (a, b) in times.items()}


def figure_pair(result, folder, formats=figures.FIGURE_FORMATS):
    """save_figure against savefig(bbox_inches="tight") of the same files."""

    def make():
        return figures.plot_image_error(result.t, result.y, result.yd)

    def ours():
        with mock.patch.dict(os.environ, {figures.FIGURE_FORMATS_VARIABLE: ",".join(formats)}):
            figures.save_figure(make(), "ours", folder)

    def baseline():
        fig = make()
        if "pdf" in formats:
            fig.savefig(folder / "old.pdf", bbox_inches="tight")
        if "png" in formats:
            fig.savefig(folder / "old.png", dpi=figures.PNG_DPI, bbox_inches="tight")

    return ours, baseline


def animation_pairs(system, result):
    predicted = predicted_features(system, result)
    width, height = system.camera.width, system.camera.height

    def make(blit=True):
        anim = animate_image_plane(
            result.t, result.y, result.yd, width, height, y_predicted=predicted, max_frames=60
        )
        if not blit:
            anim.animated = ()
        return anim

    def frames_ours():
        make().frames()

    def frames_baseline():
        make(blit=False).frames()

    cached = make()
    cached.frames()

    def html_ours():
        cached._html = None  # the player is cached: make it again
        cached.html()

    def html_baseline():
        frames = cached.frames()
        height_px, width_px = frames[0].shape[:2]
        fig = Figure(figsize=(width_px / cached.dpi, height_px / cached.dpi), dpi=cached.dpi)
        ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
        ax.set_axis_off()
        image = ax.imshow(frames[0], interpolation="nearest")

        def show(index):
            image.set_data(frames[index])
            return (image,)

        FuncAnimation(fig, show, frames=len(frames), repeat=False).to_jshtml(
            fps=cached.fps, embed_frames=True, default_mode="once"
        )

    return {
        "animation frames (60)": (frames_ours, frames_baseline),
        "animation player (60)": (html_ours, html_baseline),
    }


def render_pair(system):
    from vslib.plant_pybullet import Scene

    scene = Scene.for_system(system)
    scene.reset(system.q0)

    def ours():
        for _ in range(20):
            scene.render_markers()

    def baseline():
        for _ in range(20):
            scene.render()

    return scene, (ours, baseline)


def main():
    one_point = build_point_system(EXPERIMENTS / "one_point.yaml")
    six_dof = build_point_system(EXPERIMENTS / "six_dof.yaml")
    run_a = simulate(one_point, mode="continuous")
    run_puma = simulate(six_dof, mode="continuous", duration=2.0)
    with tempfile.TemporaryDirectory() as folder:
        pairs = {
            "save_figure (PDF + PNG)": figure_pair(run_a, Path(folder)),
            "save_figure (PNG, the CI runs)": figure_pair(run_a, Path(folder), ("png",)),
        }
        pairs |= animation_pairs(six_dof, run_puma)
        try:
            scene, pair = render_pair(one_point)
        except ImportError:
            scene = None
        else:
            pairs["camera image of A (20)"] = pair
        pairs["ranks_along (PUMA, 2 s)"] = (
            lambda: ranks_along(six_dof, run_puma),
            lambda: ranks_per_sample(six_dof, run_puma),
        )
        pairs["random_frames (PUMA, 200)"] = (
            lambda: random_frames(six_dof, 200, np.random.default_rng(0)),
            lambda: random_frames_one_at_a_time(six_dof, 200, np.random.default_rng(0)),
        )
        medians = interleaved(pairs)
        if scene is not None:
            scene.close()
    print(f"CPU seconds per call, medians of {ROUNDS} interleaved rounds")
    print(f"{'':28s} {'ours':>9s} {'baseline':>9s} {'ratio':>7s}")
    for name, (ours, baseline) in medians.items():
        print(f"{name:28s} {ours:9.4f} {baseline:9.4f} {baseline / ours:6.1f}x")


if __name__ == "__main__":
    main()
