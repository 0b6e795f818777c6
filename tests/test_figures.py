"""Figures and animations as a student meets them.

* In Jupyter every plot helper's figure is shown once, in the order of the calls, whether the cell has
  one plot or several, an animation after them, the figure as its value or assigned (small notebooks run
  in a fresh kernel with nbclient; the outputs of each cell are counted).
* In a script the helpers' figures are pyplot's, so ``plt.show()`` shows them.
* ``player_html`` embeds the frames matplotlib's ``to_jshtml`` embeds, pixel for pixel, in the same page.
"""
from __future__ import annotations

import base64
import gc
import io
import logging
import re
import warnings
from pathlib import Path
from types import SimpleNamespace

import matplotlib
import numpy as np
import pytest
from PIL import Image

matplotlib.use("Agg")  # before pyplot: the figures are drawn off screen
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.animation import FuncAnimation  # noqa: E402

import quadrotor  # noqa: E402
from planar_quadrotor import analysis, ocp  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------------------
# Jupyter: each figure once, in order
# ---------------------------------------------------------------------------
SETUP = """\
%matplotlib inline
from types import SimpleNamespace
import numpy as np
import quadrotor
import quadrotor_2025
from planar_quadrotor import analysis
analysis.enable_figure_alt_text()  # each image's alt text names its figure: the order is checked by it
t, z, u = quadrotor.simulate(np.zeros(6), lambda z, i: quadrotor.U_HOVER + [0.01, 0.0], 40)
records = [SimpleNamespace(iteration=k, cost=10.0 / (k + 1), violation=0.1 ** k, barrier=0.0, alpha=1.0)
           for k in range(4)]
"""

#: cell -> what it must show, in order: an image whose alt text holds the string, or "animation".
CELLS = {
    "two plots (the issue's: plot_history then plot_trajectory)": (
        "quadrotor_2025.plot_history(records)\n"
        "quadrotor_2025.plot_trajectory(t, z, u, title='the trajectory')",
        ["step size", "the trajectory"]),
    "three plots, one of the package's": (
        "quadrotor.plot_trajectory(t, z, u, title='first')\n"
        "analysis.plot_paths({'hover': z}, title='second')\n"
        "quadrotor.plot_costs([3.0, 2.0, 1.0], title='third')",
        ["first", "second", "third"]),
    "two plots and an animation": (
        "quadrotor.plot_trajectory(t, z, u, title='first')\n"
        "quadrotor.plot_tracking_errors({'hover': (t, z, z)})\n"
        "quadrotor.animate_robot(z, u, max_frames=5)",
        ["first", "distance to the reference point", "animation"]),
    "an animation, then a plot": (
        "quadrotor.animate_robot(z, u, max_frames=5)\n"
        "quadrotor.plot_costs([3.0, 2.0, 1.0], title='after')",
        ["animation", "after"]),
    "one plot, the cell's value": (
        "quadrotor.plot_costs([3.0, 2.0, 1.0], title='the value')",
        ["the value"]),
    "one plot, assigned": (
        "fig = quadrotor.plot_costs([3.0, 2.0, 1.0], title='assigned')",
        ["assigned"]),
    "the assigned figure again, in a later cell": (
        "fig",
        ["assigned"]),
    "display() of each plot in a loop (the notebook's Part 3)": (
        "for k in range(2):\n"
        "    display(quadrotor.plot_costs([3.0, 2.0, 1.0], title=f'loop {k}'))",
        ["loop 0", "loop 1"]),
    "a plot, then print": (
        "quadrotor.plot_costs([3.0, 2.0, 1.0], title='before the print')\n"
        "print('printed')",
        ["before the print"]),
}


@pytest.fixture(scope="module")
def executed():
    """The cells of :data:`CELLS`, run in order in one fresh kernel: ``name -> outputs``."""
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    sources = [SETUP] + [source for source, _ in CELLS.values()]
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(s) for s in sources])
    nbclient.NotebookClient(nb, kernel_name="python3", timeout=300,
                            resources={"metadata": {"path": str(REPO_ROOT)}}).execute()
    return {"setup": nb.cells[0].outputs} | {name: cell.outputs for name, cell in zip(CELLS, nb.cells[1:])}


def shown(outputs):
    """What a cell showed, in order: each image's alt text, ``"animation"`` for the player."""
    seen = []
    for out in outputs:
        if out.output_type not in ("display_data", "execute_result"):
            continue
        data = out.get("data", {})
        if "image/png" in data:
            seen.append(out.get("metadata", {}).get("image/png", {}).get("alt", "no alt text"))
        elif "_anim_img" in data.get("text/html", ""):
            seen.append("animation")
        else:
            seen.append(f"something else: {sorted(data)} {str(data.get('text/plain', ''))[:60]}")
    return seen


def matches(seen, expected):
    return len(seen) == len(expected) and all(e == s if e == "animation" else e in s for s, e in zip(seen, expected))


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::DeprecationWarning:jupyter_client")
@pytest.mark.filterwarnings("ignore::DeprecationWarning:zmq")
@pytest.mark.filterwarnings("ignore::DeprecationWarning:jupyter_core")
@pytest.mark.parametrize("name", list(CELLS))
def test_in_jupyter_every_figure_shows_once_in_the_order_of_the_calls(executed, name):
    outputs = executed[name]
    seen = shown(outputs)
    assert matches(seen, CELLS[name][1]), f"{name}: shown {seen}, expected {CELLS[name][1]}"
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) == sum(e != "animation" for e in CELLS[name][1])  # each figure once, as an image
    assert not [o for o in outputs if o.output_type == "stream" and o.name == "stderr"], outputs


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::DeprecationWarning:jupyter_client")
@pytest.mark.filterwarnings("ignore::DeprecationWarning:zmq")
@pytest.mark.filterwarnings("ignore::DeprecationWarning:jupyter_core")
def test_in_jupyter_the_animation_is_the_offline_player_of_its_frames(executed):
    outputs = executed["two plots and an animation"]
    (html,) = [o["data"]["text/html"] for o in outputs if "text/html" in o.get("data", {})]
    assert "new Array(5)" in html and len(re.findall(r'frames\[\d+\] = "data:image/png;base64,', html)) == 5
    assert "font-awesome" not in html and not re.search(r"""(?:href|src)=["']https?:""", html)
    assert shown(executed["setup"]) == []  # the setup cell shows nothing


def test_the_cell_checks_can_fail():
    assert not matches(["Figure: first"], ["first", "second"])  # the old notebook behaviour: only the last
    assert not matches(["Figure: second", "Figure: first"], ["first", "second"])  # out of order
    assert not matches(["Figure: first", "Figure: first"], ["first"])  # shown twice
    assert not matches(["animation", "Figure: first"], ["first", "animation"])


# ---------------------------------------------------------------------------
# a script: pyplot's figures
# ---------------------------------------------------------------------------
def hover(n=20):
    return quadrotor.simulate(np.zeros(6), lambda z, i: quadrotor.U_HOVER + [0.01, 0.0], n)


def test_in_a_script_every_helpers_figure_is_pyplots_so_plt_show_shows_it():
    t, z, u = hover()
    records = [SimpleNamespace(iteration=k, cost=1.0 / (k + 1), violation=0.0, barrier=0.0, alpha=1.0)
               for k in range(3)]
    before = set(plt.get_fignums())
    figures = [quadrotor.plot_trajectory(t, z, u), quadrotor.plot_costs([3.0, 2.0, 1.0]),
               quadrotor.plot_tracking_errors({"hover": (t, z, z)}), ocp.plot_history(records),
               analysis.plot_paths({"hover": z})]
    anim = quadrotor.animate_robot(z, u, max_frames=3)
    assert isinstance(anim, FuncAnimation)
    quadrotor.player_html(anim)  # rendered (an animation deleted unrendered warns)
    numbers = set(plt.get_fignums()) - before
    assert {f.number for f in figures} < numbers and len(numbers) == len(figures) + 1  # and the animation's:
    # plt.show() shows each of them
    assert all(plt.figure(f.number) is f for f in figures)
    assert not any("_ipython_display_" in vars(f) for f in figures)  # the notebook's hook is a notebook's only
    for fig in figures:
        assert all(ax.get_xlabel() and ax.get_ylabel() for ax in fig.axes)
        fig.savefig(io.BytesIO(), format="png")


# ---------------------------------------------------------------------------
# the animation's frames: to_jshtml's, drawn faster
# ---------------------------------------------------------------------------
FRAME = re.compile(r'frames\[(\d+)\] = "data:image/png;base64,(.*?)"\n', re.DOTALL)


def frames(page):
    """The frames a player page embeds, decoded to RGB arrays, in order."""
    found = FRAME.findall(page)
    assert [int(i) for i, _ in found] == list(range(len(found)))
    return [np.asarray(Image.open(io.BytesIO(base64.b64decode(data.replace("\\\n", "").replace("\n", ""))))
                       .convert("RGB")) for _, data in found]


def page_without_frames(page):
    """The page with its frames and its random id taken out: what remains is the player."""
    page = FRAME.sub(lambda m: f"frames[{m.group(1)}] = FRAME\n", page)
    return re.sub(r"[0-9a-f]{32}", "ID", page)


def old_player(anim, fps=None):
    """player_html as it was: matplotlib's to_jshtml, made offline the same way."""
    return quadrotor._REMOTE_ICON_FONT.sub("", anim.to_jshtml(fps=fps)) + \
        f'<style type="text/css">{quadrotor.PLAYER_CSS}</style>'


def through_the_legend(n=30):
    """A flight that crosses the legend (upper right) and leaves the +-4 m axes, turning."""
    x = np.zeros((6, n + 1))
    x[0], x[2], x[4] = np.linspace(-3, 5, n + 1), np.linspace(-2, 4.5, n + 1), np.linspace(0, 6, n + 1)
    return x, np.ones((2, n))


def climb(n=200):
    x = np.zeros((6, n + 1))
    x[0], x[2], x[4] = np.sin(np.linspace(0, 3, n + 1)), np.linspace(0, 2, n + 1), np.linspace(0, 2 * np.pi, n + 1)
    return x, np.vstack([np.linspace(2, 4, n), np.linspace(4, 1, n)])


CASES = {
    "the handout's +-4 m axes, through the legend and out": (through_the_legend, dict(dt=0.04, max_frames=None,
                                                                                      length=0.14, limits=(-4, 4))),
    "fitted axes, 12 of 201 steps": (climb, dict(max_frames=12)),
    "a savefig dpi of 30, fps given": (climb, dict(max_frames=6)),
}


@pytest.mark.parametrize("case", list(CASES))
def test_the_player_embeds_to_jshtml_s_frames_pixel_for_pixel(case, monkeypatch):
    trajectory, options = CASES[case]
    x, u = trajectory()
    fps = 7 if "fps" in case else None
    rc = {"savefig.dpi": 30} if "dpi" in case else {}
    verdicts = []
    overlaps = quadrotor._overlaps
    monkeypatch.setattr(quadrotor, "_overlaps", lambda a, b: verdicts.append(overlaps(a, b)) or verdicts[-1])
    with matplotlib.rc_context(rc):
        old = old_player(quadrotor.make_animation(x, u, **options), fps)
        anim = quadrotor.make_animation(x, u, **options)
        new = quadrotor.player_html(anim, fps)
    assert page_without_frames(new) == page_without_frames(old)  # the same player: frame count, interval, mode
    before, after = frames(old), frames(new)
    assert len(after) == len(before) == len(list(anim.new_frame_seq()))
    assert before[0].shape == after[0].shape == ((120, 120, 3) if rc else (240, 240, 3))
    for k, (a, b) in enumerate(zip(before, after)):
        assert np.array_equal(a, b), f"frame {k}: {np.count_nonzero(np.any(a != b, axis=2))} pixels differ"
    assert len(new) <= len(old)  # no larger
    if "legend" in case:
        assert True in verdicts and False in verdicts  # both ways of drawing a frame were taken


def test_the_player_leaves_the_animation_as_it_was_and_rendered():
    x, u = through_the_legend(10)
    anim = quadrotor.make_animation(x, u, dt=0.04, max_frames=None, limits=(-4, 4))
    fig = plt.gcf()  # the animation's (made through pyplot, the current figure)
    ax = fig.axes[0]
    canvas, dpi, face = fig.canvas, fig.dpi, fig.get_facecolor()
    page = quadrotor.player_html(anim)
    assert fig.canvas is canvas and fig.dpi == dpi and fig.get_facecolor() == face
    assert ax.get_xlim() == ax.get_ylim() == (-4.0, 4.0) and ax.get_xlabel() == "x [m]" and ax.get_ylabel() == "y [m]"
    assert ax.get_title() == "t =  0.40 s"  # the last frame's, as after to_jshtml
    assert all(artist.get_visible() for artist in [*ax.lines, ax.title, ax.get_legend(), *ax.spines.values()])
    assert quadrotor.player_html(anim) != page and page_without_frames(quadrotor.player_html(anim)) == \
        page_without_frames(page)  # a second call: the frames kept, a new id
    unrendered = quadrotor.make_animation(x, u, max_frames=3)  # the control: this one warns when deleted
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        del anim
        gc.collect()
        rendered = [str(w.message) for w in caught]
        del unrendered
        gc.collect()
    assert not [m for m in rendered if "without rendering" in m]
    assert [str(w.message) for w in caught if "without rendering" in str(w.message)]


def test_another_animation_goes_through_to_jshtml_offline():
    fig = plt.figure(figsize=(1, 1), dpi=30)
    (line,) = fig.add_subplot().plot([0, 1], [0, 1])
    anim = FuncAnimation(fig, lambda n: line.set_xdata([0, n]), frames=2)
    page = quadrotor.player_html(anim)
    assert len(frames(page)) == 2 and "font-awesome" not in page and quadrotor.PLAYER_CSS in page


def test_frames_beyond_the_embed_limit_are_dropped_with_a_warning(caplog):
    x, u = climb(20)
    with matplotlib.rc_context({"animation.embed_limit": 0.02}), caplog.at_level(logging.WARNING):  # 21 kB
        page = quadrotor.player_html(quadrotor.make_animation(x, u, max_frames=None))
    assert 0 < len(frames(page)) < 21
    assert "embed_limit" in caplog.text


@pytest.mark.parametrize("colours", [3, 256, 257, None])
def test_png_is_lossless_with_a_palette_or_without(colours):
    rng = np.random.default_rng(colours or 0)
    if colours is None:
        image = rng.integers(0, 256, (30, 40, 3), dtype=np.uint8)
    else:
        table = rng.integers(0, 256, (colours, 3), dtype=np.uint8)
        image = table[np.arange(30 * 40).reshape(30, 40) % colours]
    data = quadrotor._png(image)
    decoded = Image.open(io.BytesIO(data))
    assert decoded.format == "PNG" and decoded.mode == ("P" if colours is not None and colours <= 256 else "RGB")
    np.testing.assert_array_equal(np.asarray(decoded.convert("RGB")), image)
