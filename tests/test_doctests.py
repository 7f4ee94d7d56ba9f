"""The Examples of the public API's docstrings and the session of docs/api.md run as written:
every docstring example of the modules that define ``planecal``'s names (one test per docstring)
and every ``python`` block of docs/api.md (one session); and each public function documents its
Parameters, Returns, Raises and Examples (numpydoc)."""

from __future__ import annotations

import doctest
import importlib
import inspect
import re
from pathlib import Path

import pytest

import planecal

# The modules that define the public names (planecal._EXPORTS), and planecal itself.
MODULES = sorted({"planecal", *planecal._EXPORTS.values()})
FLAGS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE
API_MD = Path(__file__).resolve().parents[1] / "docs" / "api.md"
BLOCK = re.compile(r"^```python\n(.*?)^```$", re.M | re.S)


def docstring_tests() -> dict[str, doctest.DocTest]:
    finder = doctest.DocTestFinder(exclude_empty=True)
    found = {}
    for name in MODULES:
        module = importlib.import_module(name)
        for test in finder.find(module):
            if test.examples and test.name not in found:
                found[test.name] = test
    return found


TESTS = docstring_tests()


def test_every_public_name_is_exported_and_has_examples():
    assert set(planecal.__all__) == {"__version__", *planecal._EXPORTS}
    for name in planecal._EXPORTS:
        assert getattr(planecal, name).__doc__, name
    documented = {test.name.rsplit(".", 1)[-1] for test in TESTS.values()}
    functions = [n for n in planecal._EXPORTS if inspect.isfunction(getattr(planecal, n))]
    assert functions and set(functions) <= documented, set(functions) - documented


@pytest.mark.parametrize("name", sorted(TESTS))
def test_docstring_examples_run_as_written(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # an example that writes a relative path writes it here
    runner = doctest.DocTestRunner(optionflags=FLAGS)
    test = TESTS[name]
    test.globs = dict(test.globs)  # a fresh namespace each run
    printed: list[str] = []
    outcome = runner.run(test, out=printed.append)
    assert outcome.attempted > 0 and outcome.failed == 0, "".join(printed)


@pytest.mark.parametrize(
    "name", [n for n in sorted(planecal._EXPORTS) if inspect.isfunction(getattr(planecal, n))]
)
def test_public_functions_have_numpydoc_sections(name):
    text = inspect.getdoc(getattr(planecal, name))
    missing = [
        section
        for section in ("Parameters", "Returns", "Raises", "Examples")
        if f"\n{section}\n{'-' * len(section)}\n" not in text
    ]
    assert not missing, (name, missing)


@pytest.mark.parametrize("method", ["findings", "summary", "report", "save", "to_dict"])
def test_calibrations_methods_have_numpydoc_sections(method):
    text = inspect.getdoc(getattr(planecal.Calibration, method))
    for section in ("Parameters", "Returns", "Raises", "Examples"):
        assert f"\n{section}\n{'-' * len(section)}\n" in text, (method, section)


def session_of(text: str) -> str:
    """The ``python`` blocks of a Markdown text, every other line blanked (so a failure's line
    numbers are the file's and no prose is read as an example's output)."""
    kept = [" " * len(line) for line in text.splitlines()]
    for block in BLOCK.finditer(text):
        first = text.count("\n", 0, block.start(1))
        for k, line in enumerate(block.group(1).splitlines()):
            kept[first + k] = line
    return "\n".join(line if line.strip() else "" for line in kept) + "\n"


def test_docs_api_md_walks_a_session_that_runs_as_written(tmp_path, monkeypatch):
    text = API_MD.read_text()
    code = "\n".join(block.group(1) for block in BLOCK.finditer(text))
    for step in (
        "load_robot(",
        "simulate(",
        "load_touches(",
        "calibrate(",
        ".summary()",
        ".report(",
        ".save(",
        ".to_dict()",
        "predict(",
    ):
        assert step in code, step
    monkeypatch.chdir(tmp_path)  # the session writes its files here
    test = doctest.DocTestParser().get_doctest(session_of(text), {}, "docs/api.md", str(API_MD), 0)
    printed: list[str] = []
    outcome = doctest.DocTestRunner(optionflags=FLAGS).run(test, out=printed.append)
    assert outcome.attempted >= 30 and outcome.failed == 0, "".join(printed)
    assert (tmp_path / "report" / "report.md").is_file() and (
        tmp_path / "calibrated.yaml"
    ).is_file()
