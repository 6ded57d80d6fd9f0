"""Figures: each function returns a Figure of the expected structure, with legends outside
the data, log error axes with a 1 px line, the caller's equation labels, no NaN drawn and
no offset tick labels; save writes both files."""

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter
from PIL import Image

from vslib import figures
from vslib.checks import error_rise
from vslib.simulate import STATUSES


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


@pytest.fixture
def run():
    """A small synthetic run: two points converging to their goals."""
    t = np.linspace(0.0, 1.0, 21)
    yd = np.array([320.0, 240.0, 300.0, 200.0])
    y = yd[None, :] + np.outer(np.exp(-6.0 * t), [100.0, -50.0, 80.0, 60.0])
    return t, y, yd


@pytest.fixture
def line_run():
    """A synthetic line run: the normal, its angle (deg) and offset (px) errors."""
    t = np.linspace(0.0, 2.0, 41)
    nd = np.array([0.3, -0.8, 150.0])
    nd = nd / np.linalg.norm(nd)
    n = nd[None, :] + np.outer(np.exp(-3.0 * t), [2e-4, -1e-4, 1e-6])
    angle = -1.2 * np.exp(-1.0 * t)  # converges slower than the offset
    offset = 80.0 * np.exp(-4.0 * t)
    return t, n, nd, angle, offset


@pytest.fixture
def terms(run):
    """Lyapunov terms: the parameter term dwarfs the others and first falls, then rises."""
    t = run[0]
    kinetic = 1e-3 * t * np.exp(-5.0 * t)
    image = 2.0 * np.exp(-6.0 * t)
    parameter = 4e13 - 1e3 * np.sin(2.0 * np.pi * t)
    Vdot = -1e3 * (1.0 + t)
    Vdot_predicted = Vdot.copy()
    Vdot_predicted[1::2] += 1e-11
    return t, kinetic, image, parameter, Vdot, Vdot_predicted


# -- generic checks, applied to every figure function ----------------------------------


def _legends(fig):
    return [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None] + list(fig.legends)


def assert_legends_outside(fig, draw=True):
    """Every legend lies outside every (2-D) axes' data area; a 3-D axes' legend is
    anchored to the right of it. ``draw=False`` where the figure is drawn (laid out)
    already: a draw costs about as much as the rest of a figure test."""
    if draw:
        fig.canvas.draw()
    legends = _legends(fig)
    assert legends, "the figure has no legend"
    for legend in legends:
        box = legend.get_window_extent()
        for ax in fig.axes:
            area = ax.get_window_extent()
            if ax.name == "3d":
                assert legend.get_bbox_to_anchor().x0 >= area.x1 - 1.0
                continue
            assert not box.overlaps(area), (
                f"legend {[t.get_text() for t in legend.get_texts()]} over the axes "
                f"{ax.get_title()!r}"
            )


def assert_nothing_non_finite(fig):
    for ax in fig.axes:
        for line in ax.lines:
            x = np.asarray(line.get_xdata(), dtype=float)
            y = np.asarray(line.get_ydata(), dtype=float)
            assert np.all(np.isfinite(x)) and np.all(np.isfinite(y)), line.get_label()


def assert_no_offset_labels(fig, draw=True):
    if draw:
        fig.canvas.draw()
    for ax in fig.axes:
        axes = [ax.xaxis, ax.yaxis] + ([ax.zaxis] if ax.name == "3d" else [])
        for axis in axes:
            assert axis.get_offset_text().get_text() == "", ax.get_title()


def legend_texts(fig):
    return [t.get_text() for legend in _legends(fig) for t in legend.get_texts()]


def all_texts(fig):
    """Every visible string: titles, axis labels, legend entries, texts."""
    texts = legend_texts(fig)
    for ax in fig.axes:
        texts += [ax.get_title(), ax.get_xlabel(), ax.get_ylabel()]
        texts += [t.get_text() for t in ax.texts]
    texts += [t.get_text() for t in fig.texts]
    if fig._suptitle is not None:
        texts.append(fig._suptitle.get_text())
    for label in (fig._supxlabel, fig._supylabel):
        if label is not None:
            texts.append(label.get_text())
    return texts


def one_pixel_lines(ax):
    return [
        line
        for line in ax.lines
        if line.get_label() == "1 px"
        and line.get_linestyle() == "--"
        and np.allclose(line.get_ydata(), 1.0)
    ]


def _builders(run, line_run, terms):
    t, y, yd = run
    tl, n, nd, angle, offset = line_run
    theta_hat = np.outer(1.0 + t, np.logspace(-2, 4, 12))
    theta = np.where(np.arange(12) % 4 == 0, 0.0, theta_hat[-1] * 1.1)
    identifiable = np.arange(12) != 5
    error = np.linalg.norm((y - yd).reshape(t.size, -1, 2), axis=2)
    return {
        "initial_desired": lambda: figures.plot_initial_desired(y[0], yd, 640, 480),
        "image_error": lambda: figures.plot_image_error(t, y, yd),
        "image_trajectory": lambda: figures.plot_image_trajectory(y, yd, 640, 480),
        "parameters": lambda: figures.plot_parameters(
            t, theta_hat, theta=theta, identifiable=identifiable, ncols=4
        ),
        "end_effector_3d": lambda: figures.plot_end_effector_3d(
            np.column_stack([0.2 + 1e-4 * t, 0.05 + 1e-4 * t**2, 0.1 - 2e-4 * t])
        ),
        "lyapunov": lambda: figures.plot_lyapunov(t, 1e13 - 5 * t, -5 + 0 * t, -5 + 0 * t),
        "lyapunov_terms": lambda: figures.plot_lyapunov_terms(*terms),
        "mode_comparison": lambda: figures.plot_mode_comparison(
            {"a": (t, error), "b (left_image)": (t[:5], error[:5, 0], "left_image")}
        ),
        "singular_values": lambda: figures.plot_singular_values(
            {"stored": np.logspace(0, -12, 10)}, rtol=1e-9
        ),
        "line_initial_desired": lambda: figures.plot_line_initial_desired(
            n[0], nd, 640, 480, n_estimated=n[0] + [0, 0, -0.02]
        ),
        "normal_error": lambda: figures.plot_normal_error(tl, n, nd, angle, offset),
        "normal_error_alone": lambda: figures.plot_normal_error(tl, n, nd),
        "line_trajectory": lambda: figures.plot_line_trajectory(n, nd, 640, 480),
        "stored_ranks": lambda: figures.plot_stored_ranks(
            {"A": {"time": 15, "information": 18}, "PUMA": {"time": 93, "information": 118}},
            {"A": 32, "PUMA": 119},
        ),
        "reprojection_along": lambda: figures.plot_reprojection_along(
            {
                "paper": (t, 200.0 + 0 * t, 300.0 + 0 * t),
                "least squares": (t, 100.0 * np.exp(-5 * t), np.where(t > 0.5, np.inf, 50.0)),
            }
        ),
        "identifiable_error": lambda: figures.plot_identifiable_error(
            {"paper": (t, 0.5 + 0 * t), "least squares": (t, np.exp(-5 * t))}
        ),
        "error_climb": lambda: figures.plot_error_climb(t, error, error_rise(t, error)),
    }


BUILDERS = [
    "initial_desired",
    "image_error",
    "image_trajectory",
    "parameters",
    "end_effector_3d",
    "lyapunov",
    "lyapunov_terms",
    "mode_comparison",
    "singular_values",
    "line_initial_desired",
    "normal_error",
    "normal_error_alone",
    "line_trajectory",
    "stored_ranks",
    "reprojection_along",
    "identifiable_error",
    "error_climb",
]


@pytest.mark.parametrize("name", BUILDERS)
def test_every_figure_keeps_the_rules(run, line_run, terms, name):
    fig = _builders(run, line_run, terms)[name]()
    assert isinstance(fig, Figure)
    assert_nothing_non_finite(fig)
    fig.canvas.draw()  # one draw lays the figure out (and sets the tick labels) for both
    assert_legends_outside(fig, draw=False)
    assert_no_offset_labels(fig, draw=False)
    for text in all_texts(fig):
        for code in ("left_image", "not_converged", "behind_camera", "non_finite"):
            assert code not in text


@pytest.mark.parametrize("columns", [1, 2])
@pytest.mark.parametrize("name", BUILDERS)
def test_paper_style_builds_at_the_column_width(
    run, line_run, terms, name, columns, tmp_path, monkeypatch
):
    # PNG only: the layout is the point here (test_figures_style checks the PDF fonts)
    monkeypatch.setenv(figures.FIGURE_FORMATS_VARIABLE, "png")
    with figures.paper_style(columns=columns):
        fig = _builders(run, line_run, terms)[name]()
        width = fig.get_size_inches()[0]
        saved = figures.save_figure(fig, "x", tmp_path)
    assert width == pytest.approx(figures.COLUMN_WIDTHS[columns])  # laid out for it
    with Image.open(saved.png) as image:
        saved_width = image.size[0] / figures.PNG_DPI
    # the file fits the column, its padding aside: no legend or title wider than it
    limit = figures.COLUMN_WIDTHS[columns] + 2 * plt.rcParams["savefig.pad_inches"] + 0.02
    assert saved_width <= limit
    assert_legends_outside(fig, draw=False)  # save_figure laid it out
    if columns == 1:  # one column: no legend beside an axes, they go below the figure
        for ax in fig.axes:
            legend = ax.get_legend()
            if legend is not None and ax.name != "3d":
                assert legend.get_window_extent().y1 <= ax.get_window_extent().y0


def test_narrow_figure_gathers_the_legends_below(run):
    t, y, yd = run
    with figures.paper_style(columns=1):
        fig = figures.plot_image_error(t, y, yd)
    (legend,) = fig.legends
    labels = [text.get_text() for text in legend.get_texts()]
    assert "Δu, point 1" in labels and "|Δy|, point 2" in labels and "1 px" in labels
    assert len(labels) == len(set(labels))
    assert all(ax.get_legend() is None for ax in fig.axes)


# -- saving ---------------------------------------------------------------------------


def test_save_figure_writes_pdf_and_png(tmp_path):
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    pdf, png = figures.save_figure(fig, "fig99_test", output_dir=tmp_path / "new")
    assert pdf == tmp_path / "new" / "fig99_test.pdf"
    assert png == tmp_path / "new" / "fig99_test.png"
    assert pdf.stat().st_size > 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_in_a_notebook_the_saved_png_is_the_figure_shown(tmp_path, monkeypatch):
    # with the inline backend the cell shows the saved PNG once and the figure is closed,
    # so the backend does not render it again at the end of the cell
    import IPython.display

    shown = []
    monkeypatch.setattr(IPython.display, "display", shown.append)
    monkeypatch.setattr(plt, "get_backend", lambda: "module://matplotlib_inline.backend_inline")
    fig, ax = plt.subplots(figsize=(4, 3), dpi=100)
    ax.plot([0, 1], [0, 1])
    saved = figures.save_figure(fig, "fig99_inline", output_dir=tmp_path)
    (image,) = shown
    assert image.data == saved.png.read_bytes()
    width = int.from_bytes(image.data[16:20], "big")
    assert image.width == round(width * 100 / figures.PNG_DPI)
    assert fig.number not in plt.get_fignums()


def test_saving_lays_the_figure_out_once_and_keeps_its_layout_engine(tmp_path):
    fig, axes = plt.subplots(2, 2, layout="constrained")
    for ax in axes.flat:
        ax.set_title("a title that takes room")
    engine = fig.get_layout_engine()
    calls = []
    execute = engine.execute
    engine.execute = lambda figure: calls.append(1) or execute(figure)
    figures.save_figure(fig, "fig99_layout", output_dir=tmp_path)
    assert len(calls) == 1  # not once per draw of the two files
    assert fig.get_layout_engine() is engine
    plt.close(fig)


def _tight_figure():
    fig, axes = plt.subplots(1, 2, layout="constrained")
    for ax in axes:
        ax.plot([0, 1], [0, 1], label="a line")
        ax.set_title("a title that takes room")
    fig.legend(loc="outside lower center")
    return fig


def test_each_file_is_drawn_once_and_framed_as_a_tight_box(tmp_path):
    fig = _tight_figure()
    draws = []
    draw = fig.draw
    fig.draw = lambda renderer: draws.append(1) or draw(renderer)
    saved = figures.save_figure(fig, "fig99_once", output_dir=tmp_path)
    # one draw lays out and renders the PNG, one draws the PDF (savefig with "tight" per
    # file: 4, one to measure and one to render each)
    assert len(draws) == 2
    del fig.draw
    tight, whole = tmp_path / "tight.png", tmp_path / "whole.png"
    _tight_figure().savefig(tight, dpi=figures.PNG_DPI, bbox_inches="tight")
    fig.savefig(whole, dpi=figures.PNG_DPI)  # the whole figure, laid out the same way
    plt.close(fig)
    with Image.open(saved.png) as image, Image.open(tight) as tight_image:
        assert image.info["dpi"] == pytest.approx((figures.PNG_DPI, figures.PNG_DPI), abs=0.05)
        ours, size = np.asarray(image), tight_image.size
    assert abs(ours.shape[1] - size[0]) <= 2 and abs(ours.shape[0] - size[1]) <= 2
    with Image.open(whole) as image:
        drawn = np.asarray(image)

    # the file is the figure's own pixels: the whole drawing, shifted by the box's corner,
    # with the face colour where the padding reaches past the figure's edge
    def first_inked(pixels, axis):
        return int(np.argmax((pixels[..., :3] < 250).any(axis=(2, axis))))

    dy = first_inked(ours, 1) - first_inked(drawn, 1)
    dx = first_inked(ours, 0) - first_inked(drawn, 0)
    rows = slice(max(dy, 0), min(ours.shape[0], drawn.shape[0] + dy))
    cols = slice(max(dx, 0), min(ours.shape[1], drawn.shape[1] + dx))
    inner = ours[rows, cols]
    assert inner.shape[0] > 0.9 * drawn.shape[0] and inner.shape[1] > 0.9 * drawn.shape[1]
    np.testing.assert_array_equal(
        inner, drawn[rows.start - dy : rows.stop - dy, cols.start - dx : cols.stop - dx]
    )
    outside = np.ones(ours.shape[:2], bool)
    outside[rows, cols] = False
    assert (ours[outside] == 255).all()  # white face colour


def test_a_figure_reaching_past_its_edge_is_saved_whole(tmp_path):
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    ax.text(1.3, 0.5, "beyond the right edge", transform=ax.transAxes)
    saved = figures.save_figure(fig, "fig99_beyond", output_dir=tmp_path)
    reference = tmp_path / "reference.png"
    fig.savefig(reference, dpi=figures.PNG_DPI, bbox_inches="tight")
    with Image.open(saved.png) as image, Image.open(reference) as tight_image:
        assert image.size == tight_image.size  # wider than the figure, as savefig makes it
        assert image.size[0] > fig.get_figwidth() * figures.PNG_DPI
    plt.close(fig)


def test_save_figure_names_a_bad_name_or_folder(tmp_path):
    """ "x.png" wrote x.png.pdf and x.png.png; "a/b" and a file as the folder raised from
    PIL and pathlib."""
    fig, _ = plt.subplots()
    for name in ("x.png", "x.PDF", "a/b", ""):
        with pytest.raises(ValueError, match="name: a file stem, without folder or extension"):
            figures.save_figure(fig, name, tmp_path)
    (tmp_path / "file").write_text("")
    with pytest.raises(ValueError, match="output_dir: .*file' is a file, not a folder"):
        figures.save_figure(fig, "x", tmp_path / "file")
    assert figures.save_figure(fig, "x.v2", tmp_path).png.name == "x.v2.png"


def test_outside_a_notebook_the_figure_stays_open(tmp_path):
    fig, ax = plt.subplots()
    figures.save_figure(fig, "fig99_open", output_dir=tmp_path)
    assert fig.number in plt.get_fignums()
    plt.close(fig)


# -- image points (Figs. 5, 6, 9, 10) ---------------------------------------------------


@pytest.mark.parametrize("n_points", [1, 3])
def test_initial_desired(n_points):
    y0 = np.arange(2.0 * n_points) * 50 + 100.0
    yd = np.arange(2.0 * n_points) * 40 + 300.0
    fig = figures.plot_initial_desired(y0, yd, 640, 480)
    (ax,) = fig.axes
    assert len(ax.lines) == 1 + 2 * n_points  # border, then (start, goal) per point
    bottom, top = ax.get_ylim()
    assert bottom > top  # v points down
    for s in range(n_points):
        start, goal = ax.lines[1 + 2 * s], ax.lines[2 + 2 * s]
        assert start.get_marker() == "o" and goal.get_marker() == "s"
        assert start.get_markeredgecolor() == goal.get_color()  # paired by colour
        np.testing.assert_allclose(start.get_xydata(), [y0[2 * s : 2 * s + 2]])
    numbers = sorted(t.get_text() for t in ax.texts)
    assert numbers == ([] if n_points == 1 else sorted([str(s + 1) for s in range(n_points)] * 2))
    assert set(legend_texts(fig)) == {"initial", "desired"}


def test_point_numbers_avoid_the_border():
    # a start 15 px from the right border: its number goes elsewhere, not over the border
    y0 = np.array([625.0, 270.0, 300.0, 300.0])
    yd = np.array([460.0, 190.0, 200.0, 150.0])
    fig = figures.plot_initial_desired(y0, yd, 640, 480)
    (ax,) = fig.axes
    for text in ax.texts:
        u, v = text.get_position()
        assert min(abs(u), abs(u - 640), abs(v), abs(v - 480)) > 10


def test_image_error(run):
    t, y, yd = run
    fig = figures.plot_image_error(t, y, yd)
    top, bottom = fig.axes
    assert len(top.lines) == 1 + 4  # zero line + (du, dv) per point
    np.testing.assert_allclose(top.lines[1].get_ydata(), y[:, 0] - yd[0])
    assert bottom.get_yscale() == "log"
    assert len(one_pixel_lines(bottom)) == 1
    norm = np.hypot(y[:, 2] - yd[2], y[:, 3] - yd[3])
    np.testing.assert_allclose(bottom.lines[1].get_ydata(), norm)
    # the time from which every point stays within 1 px is marked and named
    worst = np.hypot(*(y - yd).reshape(t.size, 2, 2).transpose(2, 0, 1)).max(axis=1)
    within = t[np.flatnonzero(worst > 1.0)[-1] + 1]
    assert f"within 1 px from {within:.3g} s" in legend_texts(fig)


def test_image_error_says_when_only_the_last_sample_is_within_one_pixel():
    t = np.linspace(0.0, 1.0, 11)
    yd = np.array([320.0, 240.0])
    y = yd + np.outer(np.r_[np.full(10, 5.0), 0.5], [1.0, 0.0])  # below 1 px at the end only
    fig = figures.plot_image_error(t, y, yd)
    assert "within 1 px at the last sample only (1 s)" in legend_texts(fig)
    assert not any(text.startswith("within 1 px from") for text in legend_texts(fig))


def test_image_error_says_when_it_ends_above_one_pixel(run):
    t, y, yd = run
    fig = figures.plot_image_error(t, y + 3.0, yd)
    assert any("not within 1 px" in text for text in legend_texts(fig))


def test_image_error_one_point_linear_only(run):
    t, y, yd = run
    fig = figures.plot_image_error(t, y[:, :2], yd[:2], log=False)
    (ax,) = fig.axes
    assert len(ax.lines) == 3
    assert set(legend_texts(fig)) == {"Δu", "Δv"}


def test_image_error_skips_exact_zeros_on_the_log_axis():
    t = np.linspace(0.0, 1.0, 11)
    yd = np.array([100.0, 100.0])
    y = np.tile(yd, (11, 1))
    y[:5, 0] += 10.0  # the error is exactly 0 from the sixth sample
    fig = figures.plot_image_error(t, y, yd)
    assert_nothing_non_finite(fig)
    (norm,) = [line for line in fig.axes[1].lines if line.get_label() == "|Δy|"]
    assert norm.get_xdata().size == 5


def test_image_error_refuses_a_line_run_a_mismatch_and_non_finite_samples(run, line_run):
    """A line's normals (3 values) were drawn as Δu, Δv in px, "within 1 px from 0 s"; a
    NaN gave the legend "ends at nan px"."""
    from vslib.errors import ShapeError

    t, y, yd = run
    tl, n, nd, _, _ = line_run
    with pytest.raises(ShapeError, match="yd has 3 values, not pairs .*plot_normal_error"):
        figures.plot_image_error(tl, n, nd)
    with pytest.raises(ShapeError, match="plot_image_trajectory: yd has 3 values"):
        figures.plot_image_trajectory(n, nd, 640, 480)
    with pytest.raises(ShapeError, match="plot_initial_desired: yd has 3 values"):
        figures.plot_initial_desired(n[0], nd, 640, 480)
    with pytest.raises(ShapeError, match=r"y has shape \(21, 4\): expected \(20, 4\)"):
        figures.plot_image_error(t[:-1], y, yd)
    broken = y.copy()
    broken[-1, 2] = np.nan
    with pytest.raises(ShapeError, match="y is not finite at t = 1 s"):
        figures.plot_image_error(t, broken, yd)
    # (T, S, 2) and (S, 2) are the same run
    same = figures.plot_image_error(t, y.reshape(t.size, 2, 2), yd.reshape(2, 2))
    assert len(same.axes[0].lines) == 5


def test_image_trajectory(run):
    t, y, yd = run
    fig = figures.plot_image_trajectory(y, yd, 640, 480)
    (ax,) = fig.axes
    assert len(ax.lines) == 1 + 3 * 2  # border, (path, start, goal) per point
    bottom, top = ax.get_ylim()
    assert bottom > top
    for s in range(2):
        path, start, goal = ax.lines[1 + 3 * s : 4 + 3 * s]
        assert path.get_color() == start.get_markeredgecolor() == goal.get_color()
        np.testing.assert_allclose(path.get_xdata(), y[:, 2 * s])
    assert sorted(t.get_text() for t in ax.texts) == ["1", "1", "2", "2"]
    assert set(legend_texts(fig)) == {"path", "initial", "desired"}


# -- parameters (Figs. 7, 13) ------------------------------------------------------------


@pytest.fixture
def estimates(run):
    t = run[0]
    m = 10
    theta = np.linspace(1.0, 10.0, m) * np.where(np.arange(m) % 2, 1.0, -1.0)
    theta[[2, 7]] = 0.0
    start = 0.5 * theta + 0.1
    start[7] = 0.0  # true value 0 and initial estimate 0
    # parameter i moves by move[i] (absolute) along the run
    move = np.array([0.1, 2.0, 0.3, 0.5, 1e-3, 4.0, 0.0, 0.2, 3.0, 0.05])
    theta_hat = start[None, :] + np.outer(1.0 - np.exp(-5.0 * t), move)
    return t, theta, theta_hat, move


def test_parameters_relative_error_on_one_scale(estimates):
    t, theta, theta_hat, move = estimates
    identifiable = np.ones(theta.size, bool)
    identifiable[5] = False
    names = [f"p{i}" for i in range(theta.size)]
    fig = figures.plot_parameters(
        t, theta_hat, names=names, theta=theta, identifiable=identifiable, ncols=4
    )
    panels = fig.axes
    assert len(panels) == theta.size
    limits = {ax.get_ylim() for ax in panels}
    assert len(limits) == 1  # one shared y scale
    for i, ax in enumerate(panels):
        truth_line, estimate = ax.lines
        np.testing.assert_allclose(truth_line.get_ydata(), 0.0)  # the true value
        assert truth_line.get_linestyle() == "--"
        if theta[i] != 0:
            expected = (theta_hat[:, i] - theta[i]) / abs(theta[i])
        elif theta_hat[0, i] != 0:
            expected = theta_hat[:, i] / abs(theta_hat[0, i])
        else:
            expected = theta_hat[:, i] / np.abs(theta).max()
        np.testing.assert_allclose(estimate.get_ydata(), expected)
        assert ax.get_title().startswith(f"{i + 1}: p{i}\n")
        assert len(ax.texts) == 0  # no text inside the axes
    grey = panels[5]
    assert "never identifiable" in grey.get_title()
    assert grey.get_facecolor()[:3] != panels[4].get_facecolor()[:3]
    assert "moved" in panels[4].get_title()
    ylabel = fig._supylabel.get_text()
    assert r"|\theta_i|" in ylabel and r"|\hat\theta_i(0)|" in ylabel  # both zero rules
    assert r"\|\theta\|_\infty" in ylabel
    assert any("never identifiable" in text for text in legend_texts(fig))


def test_parameters_zero_reference_options(estimates):
    t, theta, theta_hat, _ = estimates
    fig = figures.plot_parameters(t, theta_hat, theta=theta, zero_reference="vector")
    np.testing.assert_allclose(
        fig.axes[2].lines[1].get_ydata(), theta_hat[:, 2] / np.abs(theta).max()
    )
    assert r"|\hat\theta_i(0)|" not in fig._supylabel.get_text()
    fig = figures.plot_parameters(t, theta_hat, theta=theta, zero_reference=0.5)
    np.testing.assert_allclose(fig.axes[2].lines[1].get_ydata(), theta_hat[:, 2] / 0.5)
    with pytest.raises(ValueError, match="zero_reference"):
        figures.plot_parameters(t, theta_hat, theta=theta, zero_reference="median")


def test_parameters_indices_and_old_call(estimates):
    t, theta, theta_hat, _ = estimates
    names = [f"p{i}" for i in range(theta.size)]
    fig = figures.plot_parameters(t, theta_hat, names=names, theta=theta, indices=[8, 1, 3])
    assert [ax.get_title().split("\n")[0] for ax in fig.axes] == ["9: p8", "2: p1", "4: p3"]
    # the notebooks' call: the first columns only, no mask
    fig = figures.plot_parameters(t, theta_hat[:, :4], names=names[:4], theta=theta[:4], ncols=4)
    assert len(fig.axes) == 4
    # no truth: the change relative to the initial estimate
    fig = figures.plot_parameters(t, theta_hat)
    np.testing.assert_allclose(
        fig.axes[0].lines[1].get_ydata(),
        (theta_hat[:, 0] - theta_hat[0, 0]) / abs(theta_hat[0, 0]),
    )
    with pytest.raises(ValueError, match="names"):
        figures.plot_parameters(t, theta_hat, names=names[:3])
    with pytest.raises(ValueError, match="identifiable"):
        figures.plot_parameters(t, theta_hat, theta=theta, identifiable=[True])
    with pytest.raises(ValueError, match="indices"):
        figures.plot_parameters(t, theta_hat, indices=[theta.size])


def test_select_parameters(estimates):
    t, theta, theta_hat, move = estimates
    identifiable = np.ones(theta.size, bool)
    identifiable[5] = False  # the largest move, but never identifiable
    picked = figures.select_parameters(theta, theta_hat, identifiable, count=3)
    relative = np.abs(theta_hat - theta_hat[:1]).max(axis=0) / np.where(theta, np.abs(theta), 1)
    candidates = [i for i in range(theta.size) if identifiable[i] and theta[i] != 0]
    expected = sorted(sorted(candidates, key=lambda i: -relative[i])[:3])
    np.testing.assert_array_equal(picked, expected)
    assert 5 not in picked and 2 not in picked and 7 not in picked
    # more than the candidates: the zero-truth ones follow (by their move), then the rest
    picked = figures.select_parameters(theta, theta_hat, identifiable, count=len(candidates) + 1)
    assert set(picked) == set(candidates) | {2}  # move 0.3 beats 0.2 of parameter 7
    assert figures.select_parameters(theta, theta_hat, count=50).size == theta.size


def test_identifiable_columns():
    W = np.zeros((4, 2, 5))
    W[:, :, [0, 3]] = 1.0
    W[1, 0, 4] = 1e-20  # round-off
    np.testing.assert_array_equal(
        figures.identifiable_columns(W), [True, False, False, True, False]
    )


# -- 3-D, Lyapunov, runs, identifiability -----------------------------------------------


def test_end_effector_3d():
    s = np.linspace(0.0, 1.0, 30)
    positions = np.column_stack([0.2 + 0.01 * s, 0.05 * s**2, 0.1 - 0.02 * s])
    fig = figures.plot_end_effector_3d(positions)
    (ax,) = fig.axes
    assert ax.name == "3d"
    assert len(ax.lines) == 3  # path, start, end


def test_lyapunov_labels_from_the_caller(run):
    t = run[0]
    V = 10.0 + np.exp(-t)
    V[-3:] += 2.0  # an increase is drawn too (dashed), not hidden
    fig = figures.plot_lyapunov(t, V, -V, -V, equations=figures.LINE_EQUATIONS)
    top, bottom = fig.axes
    assert top.get_yscale() == bottom.get_yscale() == "log"
    assert "(68)" in top.get_title()
    texts = " ".join(all_texts(fig))
    assert "(72)" in texts and "(73)" in texts
    assert "(48)" not in texts and "(52)" not in texts and "(54)" not in texts
    dashed = [line for line in top.lines if line.get_linestyle() == "--"]
    assert dashed and dashed[0].get_label().startswith("V(t) − V(0)")
    fig = figures.plot_lyapunov(t, V, -V, -V)
    assert "(48)" in fig.axes[0].get_title() and "(54)" in " ".join(legend_texts(fig))


def test_lyapunov_terms(terms):
    t, kinetic, image, parameter, Vdot, Vdot_predicted = terms
    fig = figures.plot_lyapunov_terms(*terms)
    top, rates, gap = fig.axes
    assert all(ax.get_yscale() == "log" for ax in fig.axes)
    kinetic_line, image_line = top.lines[:2]
    np.testing.assert_allclose(kinetic_line.get_ydata(), kinetic[1:])  # kinetic(0) = 0: skipped
    np.testing.assert_allclose(image_line.get_ydata(), image)
    change = parameter[0] - parameter
    decrease = [line for line in top.lines if "decrease" in line.get_label()]
    increase = [line for line in top.lines if "increase" in line.get_label()]
    assert decrease and increase  # the parameter term falls, then rises above V(0)
    drawn = np.concatenate([line.get_ydata() for line in top.lines[2:]])
    assert np.all(drawn > 0)
    np.testing.assert_allclose(np.sort(drawn), np.sort(np.abs(change[change != 0])))
    assert f"{parameter[0]:.4g}" in top.get_title()
    np.testing.assert_allclose(rates.lines[0].get_ydata(), -Vdot)
    (difference,) = gap.lines
    np.testing.assert_allclose(difference.get_ydata(), 1e-11, rtol=1e-3)
    assert "equal at 11 of 21 samples" in gap.get_title()
    texts = " ".join(all_texts(fig))
    assert "(48)" in texts and "(52)" in texts and "(54)" in texts


def test_lyapunov_terms_for_a_line(terms):
    fig = figures.plot_lyapunov_terms(*terms, equations=figures.LINE_EQUATIONS)
    texts = " ".join(all_texts(fig))
    assert "(68)" in texts and "(72)" in texts and "(73)" in texts
    for point_label in ("(48)", "(52)", "(54)", "Delta y", "W_p", "Wp"):
        assert point_label not in texts
    assert r"\|b\|" in texts  # the line's depth-like weight
    fig = figures.plot_lyapunov_terms(*terms, equations=("68", "72", "73"), image_label="mine")
    assert "mine" in legend_texts(fig)
    with pytest.raises(ValueError, match="equations"):
        figures.plot_lyapunov_terms(*terms, equations=("68", "72"))


def test_mode_comparison(run):
    t, y, yd = run
    error = np.abs(y - yd)[:, :2]
    fig = figures.plot_mode_comparison(
        {
            "a": (t, error),
            "sampled, literal gains (left_image)": (t[:5], error[:5, 0]),
            "c": (t[:3], error[:3, 0], "estimated_depth_nonpositive"),
        },
        title="Runs",
    )
    (ax,) = fig.axes
    assert ax.get_yscale() == "log"
    assert len(one_pixel_lines(ax)) == 1
    texts = legend_texts(fig)
    assert "sampled, literal gains (the feature left the image)" in texts
    assert "c (stopped: the estimated depth reached zero)" in texts
    assert ax.get_title() == "Runs"
    crosses = [line for line in ax.lines if line.get_marker() == "x" and line.get_xdata().size]
    assert len(crosses) == 3  # the last sample of each run


def test_status_words_cover_every_status():
    for status in STATUSES:
        assert status in figures.STATUS_WORDS
        assert "_" not in figures.status_words(status)
    assert figures.status_words("some_new_code") == "some new code"


def test_singular_values():
    values = {"stored": np.array([1.0, 0.1, 1e-12, 0.0]), "random": np.logspace(0, -5, 6)}
    fig = figures.plot_singular_values(values, rtol=1e-9)
    (ax,) = fig.axes
    assert ax.get_yscale() == "log"
    assert len(ax.lines) == 2 + 2
    assert ax.lines[0].get_xdata().size == 3  # exact zero dropped
    # each set's threshold (dotted, its colour) is named for its set in the legend
    labels = [text.get_text() for text in ax.get_legend().get_texts()]
    assert "rank threshold, stored" in labels and "rank threshold, random" in labels
    assert "stored (1 of 4 exactly 0, not drawn)" in labels and "random" in labels
    thresholds = [line for line in ax.lines if line.get_linestyle() == ":"]
    assert [line.get_ydata()[0] for line in thresholds] == [1e-9, 1e-9]
    assert [line.get_color() for line in thresholds] == [line.get_color() for line in ax.lines[::2]]
    assert "$W_p$" in ax.get_title()
    fig = figures.plot_singular_values(values, regressor="W_l")
    assert "$W_l$" in fig.axes[0].get_title()


# -- lines (Figs. 11, 12) ------------------------------------------------------------------


def test_normal_error_offset_and_angle_on_separate_axes(line_run):
    t, n, nd, angle, offset = line_run
    fig = figures.plot_normal_error(t, n, nd, angle, offset)
    normal, offset_ax, angle_ax = fig.axes  # no twin axes: three of them
    assert normal.get_yscale() == "linear"
    assert offset_ax.get_yscale() == angle_ax.get_yscale() == "log"
    assert len(one_pixel_lines(offset_ax)) == 1
    (offset_line,) = [line for line in offset_ax.lines if line.get_label() == "|offset error|"]
    np.testing.assert_allclose(offset_line.get_ydata(), np.abs(offset))
    (angle_line,) = [line for line in angle_ax.lines if line.get_label() == "|angle error|"]
    np.testing.assert_allclose(angle_line.get_ydata(), np.abs(angle))
    assert "deg" in angle_ax.get_ylabel() and "px" in offset_ax.get_ylabel()
    # the components are scaled by a power of ten named in the label, not an offset text
    scaled = normal.lines[1].get_ydata()
    np.testing.assert_allclose(scaled * 1e-4, n[:, 0] - nd[0])
    assert "10^{-4}" in normal.get_ylabel()


def test_normal_error_alone(line_run):
    t, n, nd, _, offset = line_run
    assert len(figures.plot_normal_error(t, n, nd).axes) == 1
    assert len(figures.plot_normal_error(t, n, nd, offset_px=offset).axes) == 2


def test_line_initial_desired_says_when_the_prediction_misses(line_run):
    _, n, nd, _, _ = line_run
    fig = figures.plot_line_initial_desired(n[0], nd, 640, 480, n_estimated=[0.0, 0.0, 1.0])
    assert "initial estimate's prediction (outside the image)" in legend_texts(fig)


def test_figure_formats_from_the_environment(tmp_path, monkeypatch):
    """VSLIB_FIGURE_FORMATS=png (what CI-size notebook runs set) writes no PDF."""
    import matplotlib.pyplot as plt

    from vslib.figures import FIGURE_FORMATS_VARIABLE, save_figure

    fig = plt.figure()
    monkeypatch.setenv(FIGURE_FORMATS_VARIABLE, "png")
    saved = save_figure(fig, "only_png", tmp_path)
    assert saved.pdf is None and saved.png.is_file()
    assert not (tmp_path / "only_png.pdf").exists() and repr(saved) == "saved only_png.png"
    monkeypatch.setenv(FIGURE_FORMATS_VARIABLE, "png,svg")
    with pytest.raises(ValueError, match="svg"):
        save_figure(fig, "bad", tmp_path)
    plt.close(fig)


def test_a_figure_with_an_animated_artist_is_saved_with_it(tmp_path):
    # a draw for the screen leaves animated artists out; savefig, and so save_figure, keep them
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1], color="red", linewidth=8, animated=True)
    saved = figures.save_figure(fig, "fig99_animated", output_dir=tmp_path)
    with Image.open(saved.png) as image:
        pixels = np.asarray(image.convert("RGB"), dtype=int)
    red = (pixels[..., 0] > 200) & (pixels[..., 1] < 80) & (pixels[..., 2] < 80)
    assert red.sum() > 1000
    plt.close(fig)


def test_time_to_tolerance_steps_to_the_fraction_that_got_there_and_marks_the_deadline():
    panels = {
        "A": {"adaptive": (np.array([1.0, 2.0, np.nan]), 4), "frozen": (np.array([3.0]), 2)},
        "C": {"adaptive": (np.array([4.8]), 1), "frozen": (np.array([]), 1)},
    }
    fig = figures.plot_time_to_tolerance(
        panels,
        threshold={"A": 1.0, "C": 3.0},
        duration={"A": 8.0, "C": 5.0},
        deadline={"A": 7.5, "C": 4.509},
    )
    a, c = fig.axes

    def is_vertical(line):
        x = np.asarray(line.get_xdata(), dtype=float)
        return x.size == 2 and x[0] == x[1]

    steps = [line for line in a.lines if not is_vertical(line)]
    np.testing.assert_allclose(steps[0].get_ydata(), [0.0, 0.25, 0.5, 0.5])  # 2 of 4 got there
    np.testing.assert_allclose(steps[1].get_xdata(), [0.0, 3.0, 8.0])
    (marker,) = [line for line in c.lines if is_vertical(line)]
    assert marker.get_xdata()[0] == pytest.approx(4.509)  # the run at 4.8 s got there too late
    assert "below 3 px" in c.get_xlabel() and c.get_xlim() == (0.0, 5.0)
    assert "latest time of a success" in [t.get_text() for t in fig.legends[0].get_texts()]


def test_success_by_size_without_curves_says_so():
    """An empty mapping failed in numpy ("number sections must be larger than 0")."""
    for curves in ({}, {"intrinsics_pct": {}}):
        with pytest.raises(ValueError, match="curves: no quantity with a controller's curve"):
            figures.plot_success_by_size(curves)


def test_success_by_size_bars_each_rate_s_interval_and_says_the_runs_per_bin():
    from matplotlib.collections import LineCollection

    from vslib.checks import wilson_interval

    centres = np.array([0.5, 1.5, 2.5])
    count = np.array([20, 0, 25])  # the middle bin is empty: no bar, no point there
    curves = {
        "T_hat_rotation_deg": {
            "adaptive": (centres, np.array([0.9, np.nan, 0.2]), count),
            "frozen": (centres, np.array([1.0, np.nan, 0.6]), count),
        }
    }
    fig = figures.plot_success_by_size(curves, title="A: success")
    assert_nothing_non_finite(fig)
    ax = fig.axes[0]
    bars = [c for c in ax.collections if isinstance(c, LineCollection)]
    assert len(bars) == 2
    low, high = wilson_interval([18, 5], [20, 25])  # adaptive: 0.9 of 20, 0.2 of 25
    segments = bars[0].get_segments()
    assert len(segments) == 2  # the empty bin has none
    for segment, lo, hi, x in zip(segments, low, high, [0.5, 2.5], strict=True):
        assert segment[:, 1].min() == pytest.approx(lo) and segment[:, 1].max() == pytest.approx(hi)
        assert segment[0, 0] == pytest.approx(x - 0.03)  # set aside by 3 % of the bin
    (line,) = [line for line in ax.lines if line.get_label() == "adaptive"]
    np.testing.assert_allclose(line.get_xdata(), [0.47, 2.47])
    np.testing.assert_allclose(line.get_ydata(), [0.9, 0.2])
    title = fig.get_suptitle()
    assert title.startswith("A: success\n") and "95 % interval" in title
    assert "20-25 runs per bin" in title


def test_reprojection_change_draws_the_ratio_and_counts_the_runs_it_leaves_out():
    start = np.array([100.0, 200.0, 400.0, 800.0, np.nan])
    end = np.array([50.0, 400.0, 4e6, np.inf, 10.0])
    panels = {"A": {"adaptive": (start, end)}, "B": {"adaptive": (start[:2], end[:2])}}
    fig = figures.plot_reprojection_change(panels)
    assert_nothing_non_finite(fig)
    ax = fig.axes[0]
    (dots,) = ax.collections
    np.testing.assert_allclose(dots.get_offsets(), [[100.0, 0.5], [200.0, 2.0], [400.0, 1e4]])
    (line,) = [line for line in ax.lines if line.get_label().startswith("no change")]
    assert set(line.get_ydata()) == {1.0}
    labels = [text.get_text() for text in ax.get_legend().get_texts()]
    assert "adaptive: 1 of 3 improved, 2 not finite" in labels
    # the axes follow the data, not a square box around both errors
    low, high = ax.get_ylim()
    assert low < 0.5 and 1e4 < high < 1e6
    assert ax.get_xlim()[1] < 1e4
    # a decade or so of start errors: 1-2-5 ticks in plain numbers, minor ticks unlabelled
    fig.canvas.draw()
    shown = [label.get_text() for label in ax.get_xticklabels() if label.get_text()]
    assert {"200", "500"} <= set(shown)
    assert all(not label.get_text() for label in ax.xaxis.get_minorticklabels())
    plt.close(fig)
    # over five decades matplotlib's own labels of the powers of ten stay
    wide = {"A": {"adaptive": (np.array([1.0, 10.0, 1e5]), np.array([2.0, 5.0, 1e4]))}}
    fig = figures.plot_reprojection_change(wide)
    assert not isinstance(fig.axes[0].xaxis.get_major_formatter(), FuncFormatter)
    plt.close(fig)
    # ratios within one decade (the line's sweep): a label on every digit, not two; a
    # second controller's markers hollow, so that coinciding runs show both
    narrow = (np.array([100.0, 200.0, 400.0]), np.array([55.0, 220.0, 600.0]))
    fig = figures.plot_reprojection_change({"C": {"adaptive": narrow, "adaptive_small": narrow}})
    ax = fig.axes[0]
    fig.canvas.draw()
    shown = {label.get_text() for label in ax.get_yticklabels() if label.get_text()}
    assert {"0.6", "0.8", "1"} <= shown, shown
    first, second = ax.collections
    assert first.get_facecolors()[0][3] > 0 and second.get_facecolors().size == 0
    plt.close(fig)


def test_error_climb_marks_the_largest_climb_and_the_last_rise():
    t = np.arange(0.0, 1.0001, 0.01)
    bump = 30.0 - 20.0 * t + 15.0 * np.exp(-(((t - 0.3) / 0.05) ** 2))  # dips, climbs, falls
    error = np.column_stack([50.0 * np.exp(-5 * t), bump])
    rise = error_rise(t, error)
    assert rise.rise > 0 and rise.last_rise_t is not None
    fig = figures.plot_error_climb(t, error, rise)
    assert_nothing_non_finite(fig)
    ax = fig.axes[0]
    (marks,) = [line for line in ax.lines if line.get_label().startswith("largest climb")]
    np.testing.assert_allclose(marks.get_xdata(), [rise.t_low, rise.t_high])
    np.testing.assert_allclose(marks.get_ydata(), [rise.low, rise.high])
    assert f"point {rise.feature + 1}, +{rise.rise:.1f} px" in marks.get_label()
    (last,) = [line for line in ax.lines if line.get_label().startswith("last rise")]
    assert set(last.get_xdata()) == {rise.last_rise_t}
    assert ax.get_xlim() == pytest.approx((0.0, 1.2 * rise.last_rise_t))
    plt.close(fig)
    monotone = np.column_stack([50.0 * np.exp(-5 * t)])
    fig = figures.plot_error_climb(t, monotone, error_rise(t, monotone))
    assert [line.get_label() for line in fig.axes[0].lines] == ["|Δy|, point 1"]
    assert fig.axes[0].get_title().endswith("no error ever rises")
    assert fig.axes[0].get_xlim() == pytest.approx((0.0, 1.0))
    plt.close(fig)
