"""html_report: the offline HTML export (math as MathML, nothing fetched, alt text)."""
from __future__ import annotations

import pytest

nbformat = pytest.importorskip("nbformat")
html_report = pytest.importorskip("planar_quadrotor.html_report")

SYMPY_MATRIX = r"$\displaystyle z_{n+1} = \left[\begin{matrix}\Delta{t} v_{x} + x\\\frac{u_{1}}{m}\end{matrix}\right]$"
JSHTML = ('<link rel="stylesheet"\nhref="https://maxcdn.bootstrapcdn.com/font-awesome/4.4.0/css/font-awesome.min.css">\n'
          '<div class="animation"><img id="_anim_img0a1b"><div class="anim-buttons">'
          '<button><i class="fa fa-play"></i></button></div></div>')


def small_notebook():
    nb = nbformat.v4.new_notebook()
    nb.cells = [
        nbformat.v4.new_markdown_cell("Inline $u^* = [m g/2, m g/2]^\\top$, a [link](https://example.org), and\n"
                                      "$$K = -(R + B^\\top P B)^{-1} B^\\top P A,\\qquad \\operatorname{atan2}(y, x)$$"),
        nbformat.v4.new_code_cell("display(eq)", outputs=[
            nbformat.v4.new_output("display_data", data={"text/latex": SYMPY_MATRIX, "text/plain": "Eq(...)"}),
            nbformat.v4.new_output("display_data", data={"image/png": "iVBORw0KGgo=", "text/plain": "<Figure>"},
                                   metadata={"image/png": {"alt": 'Figure: path, y [m] against x [m] "quoted"'}}),
            nbformat.v4.new_output("display_data", data={"text/html": JSHTML, "text/plain": "<HTML>"}),
        ]),
    ]
    return nb


def test_tex_to_mathml():
    inline = html_report.tex_to_mathml(r"\dot v_x = -(u_1+u_2)\sin\theta")
    assert inline.startswith('<math display="inline">') and "xmlns" not in inline
    block = html_report.tex_to_mathml(r"\operatorname{atan2}(a, b)", display=True)
    assert 'display="block"' in block and "<mi>atan2</mi>" not in block.replace('mathvariant="normal"', "")
    matrix = html_report.latex_output_to_mathml(SYMPY_MATRIX)
    assert "<mtable>" in matrix and "$" not in matrix and "displaystyle" not in matrix.replace('displaystyle="true"', "")


def test_export_renders_math_and_fetches_nothing():
    page = html_report.export_html(small_notebook(), {"metadata": {"name": "small"}})
    assert html_report.remote_resources(page) == []
    assert "\\displaystyle" not in page and "\\begin{matrix}" not in page
    assert page.count("<math") == 3 and "<mtable>" in page
    assert "MathJax" not in page and "require.js" not in page and "font-awesome" not in page
    assert '<a href="https://example.org">link</a>' in page  # a link is not a resource


def test_export_writes_alt_text():
    from bs4 import BeautifulSoup

    soup = BeautifulSoup(html_report.export_html(small_notebook()), features="html.parser")
    assert [img.get("alt") for img in soup.find_all("img")] == [
        'Figure: path, y [m] against x [m] "quoted"', html_report.ANIMATION_ALT]


@pytest.mark.parametrize("snippet", [
    '<script src="https://cdn.example.org/a.js"></script>',
    '<script src="//cdn.example.org/a.js"></script>',
    '<link rel="stylesheet" href="http://example.org/a.css">',
    '<img src="https://example.org/a.png">',
    '<img srcset="a.png 1x, https://example.org/b.png 2x">',
    '<style>@import url("https://fonts.example.org/css");</style>',
    "<style>@font-face { src: url(//fonts.example.org/a.woff2); }</style>",
    '<div style="background: url(https://example.org/bg.png)"></div>',
    '<script>import("https://cdn.example.org/mermaid.esm.min.mjs")</script>',
])
def test_remote_resources_are_found(snippet):
    assert html_report.remote_resources(f"<html><body>{snippet}</body></html>")


def test_links_data_uris_and_comments_are_not_resources():
    page = ('<a href="https://example.org">x</a><img src="data:image/png;base64,AA"><img src="#x">'
            "<style>/* see https://example.org */ .a { background: url(data:image/png;base64,AA) }</style>"
            "<script>var x = 1; // a comment\n</script>")
    assert html_report.remote_resources(page) == []


def test_command_line_exports_a_stored_notebook(tmp_path):
    path = tmp_path / "small.ipynb"
    nbformat.write(small_notebook(), path)
    assert html_report.main([str(path), "--no-execute"]) == 0
    page = (tmp_path / "small.html").read_text(encoding="utf-8")
    assert html_report.remote_resources(page) == [] and "<math" in page
