"""`figures.paper_style`: journal column widths and TrueType fonts embedded in PDFs."""

import matplotlib.pyplot as plt
import numpy as np
import pytest

from vslib import figures


def draw():
    fig, ax = plt.subplots(figsize=(8.0, 4.0))
    ax.plot(np.linspace(0, 1, 5), np.linspace(0, 1, 5) ** 2, label="$e_p$ (px)")
    ax.set_xlabel("time (s)")
    ax.legend()
    return fig


@pytest.mark.parametrize("columns", [1, 2])
def test_paper_style_embeds_truetype_at_column_width(tmp_path, columns):
    with figures.paper_style(columns=columns) as width:
        fig = draw()
        saved = figures.save_figure(fig, "paper", tmp_path)
    assert width == {1: 3.5, 2: 7.16}[columns]
    assert fig.get_size_inches() == pytest.approx([width, width / 2])  # aspect kept
    pdf = saved.pdf.read_bytes()
    assert b"/FontFile2" in pdf, "fonts are not embedded as TrueType"
    assert b"/Type3" not in pdf, "a Type 3 font is left in the PDF"
    plt.close(fig)


def test_default_stays_for_the_screen(tmp_path):
    with figures.paper_style():
        pass
    fig = draw()
    saved = figures.save_figure(fig, "screen", tmp_path)
    assert fig.get_size_inches() == pytest.approx([8.0, 4.0])
    assert plt.rcParams["font.size"] == 10.0 and plt.rcParams["pdf.fonttype"] == 3
    assert b"/Type3" in saved.pdf.read_bytes()
    assert repr(saved) == "saved screen.pdf, screen.png"
    pdf_path, png_path = saved
    assert png_path.exists()
    plt.close(fig)


def test_paper_style_refuses_other_widths():
    with pytest.raises(ValueError, match="columns must be 1 or 2"):
        with figures.paper_style(columns=3):
            pass
