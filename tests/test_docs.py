"""docs/performance.md, docs/robustness.md and the README's results block are what the benchmarks' JSON says.

``scripts/make_docs.py --check`` regenerates them in memory and compares: a page edited by hand, or
a JSON regenerated without the pages, fails here.
"""
import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def make_docs():
    spec = importlib.util.spec_from_file_location("make_docs", ROOT / "scripts" / "make_docs.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_generated_pages_are_current():
    assert make_docs().main(["--check"]) == 0


def test_every_number_of_the_robustness_page_comes_from_its_json():
    docs = make_docs()
    report = docs.load("robustness.json")
    page = docs.robustness(report)
    for name, row in report["controllers"].items():
        assert f"| {name} | **{row['success_rate']:.0%}** |" in page
    edited = dict(report, controllers={k: dict(v, success_rate=0.123) for k, v in report["controllers"].items()})
    assert docs.robustness(edited) != page  # the page follows the JSON
