"""Export a notebook to one HTML file that needs no network to display.

nbconvert's ``lab`` template loads MathJax, require.js and (through matplotlib's
JavaScript animation player) the Font Awesome icon font from the network;
offline, every formula shows as raw TeX. The :class:`OfflineHTMLExporter`
here instead

* renders the math at export time: ``$...$`` and ``$$...$$`` in markdown
  cells and ``text/latex`` outputs (sympy's ``$\\displaystyle ...$``) become
  MathML (:mod:`latex2mathml`), which browsers render natively;
* drops the remote ``<script>`` and ``<link>`` tags (MathJax, require.js,
  Mermaid, Font Awesome) and draws the animation player's buttons with plain
  Unicode characters instead of the icon font;
* writes each image's alternative text from the output's metadata
  (``metadata["image/png"]["alt"]``, set in the kernel by
  :func:`analysis.enable_figure_alt_text`) and gives every animation a
  description.

Images and animations are embedded (base64 data URIs and inline JavaScript),
as with the stock exporter. Ordinary hyperlinks (``<a href="https://...">``)
are kept: a browser fetches nothing for them until they are clicked.

The main job, from the repository root::

    python -m planar_quadrotor.html_report project1.ipynb            # executes, writes project1.html
    python -m planar_quadrotor.html_report executed.ipynb --no-execute --output report.html
"""
from __future__ import annotations

import argparse
import html
import re
import sys
import time
from pathlib import Path

try:
    import nbformat
    from jinja2 import DictLoader, pass_context
    from latex2mathml.converter import convert as _latex2mathml
    from nbconvert.exporters import HTMLExporter
    from nbconvert.filters.markdown_mistune import IPythonRenderer, MarkdownWithMath
    from nbconvert.preprocessors import Preprocessor
    from traitlets import default
except ImportError as missing:  # a plain `pip install .` has the runtime dependencies only
    raise ImportError(f"html_report needs the 'notebook' extra: pip install \".[notebook]\" (or -r requirements.txt); "
                      f"missing: {missing.name}") from missing

from . import quadrotor  # noqa: E402  (the animation player's offline style)

__all__ = ["ANIMATION_ALT", "TEMPLATE", "execute", "export_html", "latex_output_to_mathml", "main", "MathMLRenderer",
           "OfflineHTMLExporter", "OfflineOutputsPreprocessor", "remote_resources", "tex_to_mathml"]

ANIMATION_ALT = ("Animation of the planar quadrotor along this cell's trajectory "
                 "(JavaScript player: one frame per image; use the buttons below to play or step)")

_MATH_NS = ' xmlns="http://www.w3.org/1998/Math/MathML"'  # a namespace name, not a resource; HTML needs none
_OPERATORNAME = re.compile(r"\\operatorname\{([^{}]*)\}")
_FONT_AWESOME = re.compile(r"<link[^>]*font-awesome[^>]*>", re.IGNORECASE)
_ANIMATION_IMG = re.compile(r'<img id="_anim_img')

_MATH_CSS = """
math { font-family: "Latin Modern Math", "STIX Two Math", "DejaVu Math TeX Gyre", math; font-size: 1.1em; }
math[display="block"] { display: block math; margin: 0.6em 0; overflow-x: auto; overflow-y: hidden; }
.jp-RenderedMathML { padding: 0.3em 0; overflow-x: auto; }
"""

TEMPLATE = """{%- extends 'index.html.j2' -%}
{%- block html_head_js_requirejs -%}{%- endblock html_head_js_requirejs -%}
{%- block html_head_js_mathjax -%}
<style type="text/css">""" + _MATH_CSS + quadrotor.PLAYER_CSS + """</style>
{%- endblock html_head_js_mathjax -%}
{%- block html_head_js_mermaidjs -%}{%- endblock html_head_js_mermaidjs -%}
{% block data_png scoped %}
{%- set alt = output | get_metadata('alt', 'image/png') -%}
{%- if alt is none -%}{{ super() }}
{%- else -%}{{ super() | replace('<img ', '<img alt="' ~ (alt | escape_html) ~ '" ', 1) }}
{%- endif -%}
{% endblock data_png %}
{% block data_latex scoped %}
<div class="jp-RenderedLatex jp-RenderedMathML jp-OutputArea-output {{ extra_class }}" data-mime-type="text/latex">
{{ output.data['text/latex'] | latex_output_to_mathml }}
</div>
{%- endblock data_latex %}
"""


def tex_to_mathml(tex, display=False):
    """MathML markup of one TeX formula.

    Parameters
    ----------
    tex : str
        The formula without delimiters, e.g. ``r"K = -(R + B^\\top P B)^{-1}"``.
    display : bool
        Block (``$$...$$``) rather than inline (``$...$``) math.

    Returns
    -------
    str
        A ``<math>`` element (no namespace attribute: HTML does not need it).
    """
    tex = _OPERATORNAME.sub(r"\\mathrm{\1}", tex)  # latex2mathml would italicize the name
    try:
        out = _latex2mathml(tex, display="block" if display else "inline")
    except Exception as exc:  # latex2mathml raises several exception types
        raise ValueError(f"cannot convert TeX to MathML: {tex!r}") from exc
    return out.replace(_MATH_NS, "")


def latex_output_to_mathml(latex):
    """MathML of a ``text/latex`` output such as sympy's ``$\\displaystyle ...$``.

    Parameters
    ----------
    latex : str or list of str
        The output's ``text/latex`` data, a formula in ``$...$``, ``$$...$$``,
        ``\\[...\\]`` or ``\\(...\\)``.

    Returns
    -------
    str
        A block ``<math>`` element.
    """
    text = "".join(latex).strip()
    for left, right in (("$$", "$$"), ("$", "$"), ("\\[", "\\]"), ("\\(", "\\)")):
        if text.startswith(left) and text.endswith(right) and len(text) >= len(left) + len(right):
            text = text[len(left):len(text) - len(right)]
            break
    return tex_to_mathml(text, display=True)


class MathMLRenderer(IPythonRenderer):
    """nbconvert's markdown renderer with math written as MathML instead of TeX for MathJax."""

    def block_math(self, body):  # noqa: D102 - mistune hook
        return tex_to_mathml(body, display=True)

    def inline_math(self, body):  # noqa: D102 - mistune hook
        return tex_to_mathml(body, display=False)

    def latex_environment(self, name, body):  # noqa: D102 - mistune hook
        return tex_to_mathml(f"\\begin{{{name}}}{body}\\end{{{name}}}", display=True)


class OfflineOutputsPreprocessor(Preprocessor):
    """Make HTML outputs offline: no Font Awesome link, alt text on animation frames."""

    def preprocess_cell(self, cell, resources, index):  # noqa: D102 - nbconvert hook
        for out in cell.get("outputs", []):
            data = out.get("data", {})
            if "text/html" in data:
                page = "".join(data["text/html"])
                page = _FONT_AWESOME.sub("", page)
                page = _ANIMATION_IMG.sub(f'<img alt="{html.escape(ANIMATION_ALT)}" id="_anim_img', page)
                data["text/html"] = page
        return cell, resources


class OfflineHTMLExporter(HTMLExporter):
    """HTMLExporter (``lab`` template) whose output fetches nothing from the network."""

    export_from_notebook = "HTML (offline)"

    def __init__(self, **kw):
        super().__init__(**kw)
        self.register_preprocessor(OfflineOutputsPreprocessor, enabled=True)

    @default("extra_loaders")
    def _extra_loaders_default(self):
        return [DictLoader({"offline.html.j2": TEMPLATE})]

    @default("template_file")
    def _template_file_default(self):
        return "offline.html.j2"

    @pass_context
    def markdown2html(self, context, source):
        """Markdown to HTML with the math rendered to MathML."""
        cell = context.get("cell", {})
        renderer = MathMLRenderer(
            escape=False,
            attachments=cell.get("attachments", {}),
            embed_images=self.embed_images,
            path=context.get("resources", {}).get("metadata", {}).get("path", ""),
            anchor_link_text=self.anchor_link_text,
            exclude_anchor_links=self.exclude_anchor_links,
            **self.lexer_options,
        )
        return MarkdownWithMath(renderer=renderer).render(source)

    def default_filters(self):  # noqa: D102 - adds the text/latex filter
        yield from super().default_filters()
        yield ("latex_output_to_mathml", latex_output_to_mathml)


_CSS_COMMENT = re.compile(r"/\*.*?\*/", re.DOTALL)
_REMOTE = re.compile(r"^\s*(?:[a-z][a-z0-9+.-]*:)?//", re.IGNORECASE)  # http://, https://, //host, ftp://
_CSS_URL = re.compile(r"url\(\s*['\"]?([^'\")]*)", re.IGNORECASE)
_CSS_IMPORT = re.compile(r"@import\s+(?:url\()?\s*['\"]?([^'\")\s;]*)", re.IGNORECASE)
_URL_IN_TEXT = re.compile(r"(?:https?:)?//[a-z0-9][a-z0-9.-]*\.[a-z]{2,}[^\s'\"<>)]*", re.IGNORECASE)
_URL_ATTRIBUTES = ("src", "href", "srcset", "data", "poster", "action", "formaction", "background",
                   "xlink:href", "manifest", "ping", "cite", "longdesc", "icon")


def remote_resources(page):
    """Everything in an HTML page that a browser would fetch from the network.

    A hyperlink (``<a href=...>``) is not a resource: nothing is fetched until it is
    clicked, so links are allowed. Everything else counts: a remote (``http:``,
    ``https:``, any other scheme with ``//``, or protocol-relative ``//host``) value of a
    URL attribute of any other element (``<script src>``, ``<link href>``, ``<img src>``,
    ``srcset``, ...), ``url(...)`` and ``@import`` in style sheets and ``style``
    attributes (comments skipped), and any ``http(s)://`` or ``//host.tld`` address
    inside a ``<script>`` (it could be loaded by the script).

    Parameters
    ----------
    page : str
        HTML text.

    Returns
    -------
    list of str
        ``"<where>: <address>"`` entries; empty for a page that needs no network.
    """
    from bs4 import BeautifulSoup

    soup = BeautifulSoup(page, features="html.parser")
    found = []
    for tag in soup.find_all(True):
        for attr in _URL_ATTRIBUTES:
            if tag.name == "a" and attr in ("href", "ping"):
                continue
            value = tag.get(attr)
            if value is None:
                continue
            values = [v.split()[0] for v in str(value).split(",") if v.strip()] if attr == "srcset" else [str(value)]
            found += [f"<{tag.name} {attr}>: {v}" for v in values if _REMOTE.match(v)]
        css = [tag.get("style") or ""] + ([tag.get_text()] if tag.name == "style" else [])
        for text in css:
            text = _CSS_COMMENT.sub("", text)
            for pattern in (_CSS_URL, _CSS_IMPORT):
                found += [f"<{tag.name}> css: {v}" for v in pattern.findall(text) if not v.startswith(("data:", "#"))
                          and (_REMOTE.match(v) or pattern is _CSS_IMPORT)]
        if tag.name == "script":
            found += [f"<script>: {v}" for v in _URL_IN_TEXT.findall(tag.get_text())]
    return found


def export_html(nb, resources=None):
    """HTML text of an (executed) notebook that displays with no network.

    Parameters
    ----------
    nb : nbformat.NotebookNode
    resources : dict, optional
        nbconvert resources, e.g. ``{"metadata": {"name": "project1"}}`` (the page title).

    Returns
    -------
    str
    """
    body, _ = OfflineHTMLExporter().from_notebook_node(nb, resources=resources or {})
    return body


def execute(nb, path, timeout=300):
    """Execute ``nb`` in place in a fresh ``python3`` kernel started in folder ``path``."""
    import nbclient

    nbclient.NotebookClient(nb, kernel_name="python3", timeout=timeout,
                            resources={"metadata": {"path": str(path)}}).execute()
    return nb


def main(argv=None):
    """Command line: execute a notebook and write its offline HTML report."""
    parser = argparse.ArgumentParser(prog="python -m planar_quadrotor.html_report", description=__doc__.splitlines()[0])
    parser.add_argument("notebook", type=Path)
    parser.add_argument("--output", type=Path, help="default: the notebook's name with .html")
    parser.add_argument("--no-execute", action="store_true", help="export the stored outputs as they are")
    parser.add_argument("--timeout", type=float, default=300, help="seconds per cell")
    args = parser.parse_args(argv)

    nb = nbformat.read(args.notebook, as_version=4)
    if not args.no_execute:
        started = time.perf_counter()
        execute(nb, args.notebook.resolve().parent, args.timeout)
        print(f"executed {args.notebook} in {time.perf_counter() - started:.1f} s", file=sys.stderr)
    page = export_html(nb, {"metadata": {"name": args.notebook.stem}})
    output = args.output or args.notebook.with_suffix(".html")
    output.write_text(page, encoding="utf-8")
    print(f"wrote {output} ({len(page.encode('utf-8')) / 1e6:.2f} MB)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
