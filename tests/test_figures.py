"""Figures: each function returns a Figure of the expected structure; save writes both files."""

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.figure import Figure

from vslib import figures


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


@pytest.fixture
def run():
    """A small synthetic run: two points converging to their goals."""
    t = np.linspace(0.0, 1.0, 21)
    yd = np.array([320.0, 240.0, 300.0, 200.0])
    y = yd[None, :] + np.outer(np.exp(-3.0 * t), [100.0, -50.0, 80.0, 60.0])
    return t, y, yd


def test_save_figure_writes_pdf_and_png(tmp_path):
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    pdf, png = figures.save_figure(fig, "fig99_test", output_dir=tmp_path / "new")
    assert pdf == tmp_path / "new" / "fig99_test.pdf"
    assert png == tmp_path / "new" / "fig99_test.png"
    assert pdf.stat().st_size > 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("n_points", [1, 2])
def test_initial_desired(n_points):
    y0 = np.arange(2.0 * n_points) + 100.0
    yd = np.arange(2.0 * n_points) + 300.0
    fig = figures.plot_initial_desired(y0, yd, 640, 480)
    assert isinstance(fig, Figure)
    (ax,) = fig.axes
    assert len(ax.lines) == 3  # border, initial, desired
    assert ax.lines[1].get_xdata().size == n_points
    bottom, top = ax.get_ylim()
    assert bottom > top  # v points down


def test_image_error(run):
    t, y, yd = run
    fig = figures.plot_image_error(t, y, yd)
    (ax,) = fig.axes
    assert len(ax.lines) == 1 + 4  # zero line + (du, dv) per point
    np.testing.assert_allclose(ax.lines[1].get_ydata(), y[:, 0] - yd[0])


def test_image_error_one_point(run):
    t, y, yd = run
    fig = figures.plot_image_error(t, y[:, :2], yd[:2])
    assert len(fig.axes[0].lines) == 3


def test_image_trajectory(run):
    t, y, yd = run
    fig = figures.plot_image_trajectory(y, yd, 640, 480)
    (ax,) = fig.axes
    assert len(ax.lines) == 2 + 2 * 2  # border, goals, (path, start) per point
    bottom, top = ax.get_ylim()
    assert bottom > top


@pytest.mark.parametrize("with_truth", [False, True])
def test_parameters(run, with_truth):
    t = run[0]
    theta_hat = np.outer(1.0 + t, np.logspace(-2, 4, 38))
    theta = theta_hat[-1] * 1.1 if with_truth else None
    names = [f"p{i}" for i in range(38)]
    fig = figures.plot_parameters(t, theta_hat, names=names, theta=theta)
    assert len(fig.axes) == 38
    assert all(len(ax.lines) == 1 for ax in fig.axes)
    np.testing.assert_allclose(fig.axes[3].lines[0].get_ydata(), theta_hat[:, 3] - theta_hat[0, 3])
    assert fig.axes[5].get_title().endswith("p5")


def test_end_effector_3d():
    s = np.linspace(0.0, 1.0, 30)
    positions = np.column_stack([0.2 + 0.01 * s, 0.05 * s**2, 0.1 - 0.02 * s])
    fig = figures.plot_end_effector_3d(positions)
    (ax,) = fig.axes
    assert ax.name == "3d"
    assert len(ax.lines) == 3  # path, start, end


def test_lyapunov(run):
    t = run[0]
    V = np.exp(-t)
    fig = figures.plot_lyapunov(t, V, -V, -V)
    assert len(fig.axes) == 2
    assert [len(ax.lines) for ax in fig.axes] == [1, 2]


def test_mode_comparison(run):
    t, y, yd = run
    error = np.abs(y - yd)[:, :2]
    fig = figures.plot_mode_comparison({"a": (t, error), "b": (t[:5], error[:5, 0])})
    (ax,) = fig.axes
    assert ax.get_yscale() == "log"
    assert len(ax.lines) == 2 * 2 + 1  # line and end cross per run, threshold


def test_singular_values():
    values = {"stored": np.array([1.0, 0.1, 1e-12, 0.0]), "random": np.logspace(0, -5, 6)}
    fig = figures.plot_singular_values(values, rtol=1e-9)
    (ax,) = fig.axes
    assert ax.get_yscale() == "log"
    assert len(ax.lines) == 2 + 2
    assert ax.lines[0].get_xdata().size == 3  # exact zero dropped
