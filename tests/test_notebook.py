"""The course notebook: committed clean, runs top to bottom in a fresh kernel, and
exports to an HTML report that needs no network.

The execution test starts a real ``python3`` kernel (seconds to a minute), so it
is marked ``slow``; deselect it with ``-m "not slow"``. It exports the notebook it
executed (no second run) with ``html_report``, the README's main job.
"""
from __future__ import annotations

import copy
import hashlib
import json
import re
import time
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK = REPO_ROOT / "project1.ipynb"
MAX_EXECUTED_BYTES = 25 * 1024 * 1024
MAX_HTML_BYTES = 25 * 1024 * 1024
CELL_TIMEOUT = 300  # s


def test_committed_notebook_has_no_outputs():
    nb = json.loads(NOTEBOOK.read_text(encoding="utf-8"))
    dirty = [
        i
        for i, cell in enumerate(nb["cells"])
        if cell["cell_type"] == "code" and (cell.get("outputs") or cell.get("execution_count") is not None)
    ]
    assert not dirty, f"code cells {dirty} carry outputs or execution counts; clear them before committing"


# Only the kernel plumbing in *this* process is exempt from filterwarnings=error:
# depending on versions, jupyter_client (datetime.utcnow), zmq (event-loop policy)
# and jupyter_core (platformdirs migration) emit DeprecationWarnings while talking
# to the kernel (none do with the current pins).  Warnings raised *inside the
# kernel*, by the notebook's own code, are caught below as stderr outputs.
@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::DeprecationWarning:jupyter_client")
@pytest.mark.filterwarnings("ignore::DeprecationWarning:zmq")
@pytest.mark.filterwarnings("ignore::DeprecationWarning:jupyter_core")
def test_notebook_executes_cleanly(tmp_path):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")

    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = nbclient.NotebookClient(
        nb,
        kernel_name="python3",
        timeout=CELL_TIMEOUT,
        resources={"metadata": {"path": str(REPO_ROOT)}},
    )
    started = time.perf_counter()
    with client.setup_kernel():
        for index, cell in enumerate(nb.cells):
            client.execute_cell(cell, index)  # raises CellExecutionError on the first failing cell
        wall = time.perf_counter() - started
        # a student re-runs a part: Parts 4 onward once more in the same kernel (on copies of the cells, so
        # the outputs checked below are the first run's) must not fail on a name a later cell rebinds
        first = next(i for i, c in enumerate(nb.cells) if c.cell_type == "markdown" and c.source.startswith("## Part 4"))
        for index in range(first, len(nb.cells)):
            if nb.cells[index].cell_type == "code":
                client.execute_cell(copy.deepcopy(nb.cells[index]), index)

    stderr, figures_as_text, images = [], [], {}
    for i, cell in enumerate(nb.cells):
        for out in cell.get("outputs", []):
            if out.output_type == "stream" and out.name == "stderr":
                stderr.append((i, out.text))
            data = out.get("data", {})
            if str(data.get("text/plain", "")).startswith("<Figure") and "image/png" not in data:
                figures_as_text.append(i)
            if "image/png" in data:
                digest = hashlib.sha1(data["image/png"].encode()).hexdigest()
                images.setdefault(digest, []).append(i)

    size = len(nbformat.writes(nb).encode("utf-8"))
    print(f"\nproject1.ipynb executed in {wall:.1f} s; executed size {size / 1e6:.2f} MB; "
          f"{sum(map(len, images.values()))} images")

    assert not stderr, "stderr output (warnings?) in cells:\n" + "\n".join(f"[{i}] {t}" for i, t in stderr)
    assert not figures_as_text, f"figures shown as text only (no image formatter) in cells {figures_as_text}"
    duplicates = [cells for cells in images.values() if len(cells) > 1]
    assert not duplicates, f"the same image is shown more than once, in cells {duplicates}"
    assert size < MAX_EXECUTED_BYTES, f"executed notebook is {size / 1e6:.1f} MB"
    # the wall time is printed above, not asserted: on a shared machine it is not the code's to control
    missing_alt = [i for i, cell in enumerate(nb.cells) for out in cell.get("outputs", [])
                   if "image/png" in out.get("data", {}) and not out.get("metadata", {}).get("image/png", {}).get("alt")]
    assert not missing_alt, f"figures without alternative text in cells {missing_alt}"

    stale = numbers_not_in_outputs(nb)
    assert not stale, "numbers in the text that no cell of their part prints or uses:\n" + "\n".join(
        f"  {tok!r} in ...{context}..." for tok, context in stale)
    check_html_report(nb, tmp_path)


#: Numbers of the text that are parameters or citations, not measurements (with the reason).
NOT_MEASURED = {"10": "seconds of the horizon, weights, newtons of the thrust limit",
                "1000": "the horizon N", "2005": "a citation's year", "0.01": "the time step"}
_TEXT_NUMBER = re.compile(r"(?<![\w.])(\d+\.\d+|\d{2,})(?![\w.]*\d)")
_OUTPUT_NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?")


def numbers_not_in_outputs(nb):
    """Numbers of the markdown cells (decimals, and integers of two or more digits) that no code cell of
    the same part (a ``## `` section) prints or has in its source, to the text's rounding: each
    number in the text is either printed by a cell or a parameter the cells use."""
    def text(outputs):
        parts = []
        for o in outputs:
            for value in (o.get("text", ""), o.get("data", {}).get("text/plain", "")):
                parts.append("".join(value) if isinstance(value, list) else value)
        return "\n".join(parts)

    parts, current = [], []
    for cell in nb.cells:
        if cell.cell_type == "markdown" and cell.source.startswith("## "):
            parts.append(current)
            current = []
        current.append(cell)
    parts.append(current)
    stale = []
    for part in parts:
        code = [c for c in part if c.cell_type == "code"]
        printed = "\n".join([text(c.get("outputs", [])) for c in code] + [c.source for c in code])
        values = [float(m.group()) for m in _OUTPUT_NUMBER.finditer(printed)]
        for cell in part:
            if cell.cell_type != "markdown":
                continue
            for m in _TEXT_NUMBER.finditer(cell.source):
                token = m.group(1)
                decimals = len(token.split(".")[1]) if "." in token else 0
                if token in NOT_MEASURED or any(abs(round(abs(v), decimals) - float(token)) < 1e-9 for v in values):
                    continue
                stale.append((token, cell.source[max(0, m.start() - 50):m.end() + 20].replace("\n", " ")))
    return stale


def test_the_number_check_finds_a_stale_number():
    nbformat = pytest.importorskip("nbformat")
    printed = nbformat.v4.new_code_cell("print(17)", outputs=[nbformat.v4.new_output("stream", text="14\n")])
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_markdown_cell("## Part 4"), printed,
                                         nbformat.v4.new_markdown_cell("The flip needs 14 iterations, J = 3.25."),
                                         nbformat.v4.new_code_cell("x = 3.2512", outputs=[])])
    assert numbers_not_in_outputs(nb) == []
    nb.cells[2].source = "The flip needs 17 iterations, J = 3.26."  # 17 is in the source, not in an output: fine
    assert [t for t, _ in numbers_not_in_outputs(nb)] == ["3.26"]
    nb.cells[2].source = "The flip needs 15 iterations."
    assert [t for t, _ in numbers_not_in_outputs(nb)] == ["15"]


def check_html_report(nb, folder):
    """The offline HTML of the executed notebook: nothing fetched, math rendered, alt text, size."""
    html_report = pytest.importorskip("planar_quadrotor.html_report")
    bs4 = pytest.importorskip("bs4")

    page = html_report.export_html(nb, {"metadata": {"name": NOTEBOOK.stem}})
    (folder / "project1.html").write_text(page, encoding="utf-8")
    size = len(page.encode("utf-8"))
    soup = bs4.BeautifulSoup(page, features="html.parser")
    images, formulas = soup.find_all("img"), soup.find_all("math")
    print(f"project1.html: {size / 1e6:.2f} MB, {len(formulas)} formulas, {len(images)} images")

    assert html_report.remote_resources(page) == []
    assert size < MAX_HTML_BYTES, f"project1.html is {size / 1e6:.1f} MB"
    for code in soup.select(".jp-InputArea, pre"):  # code and printed text may hold TeX as text
        code.decompose()
    text = soup.get_text()
    for raw in ("$\\displaystyle", "$$", "\\begin{matrix}", "\\frac{", "\\theta", "\\top"):
        assert raw not in text, f"raw TeX {raw!r} left in the HTML"
    assert len(formulas) > 100
    assert images and all(img.get("alt") and "No description" not in img["alt"] for img in images)
