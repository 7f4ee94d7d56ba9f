"""The shipped experiment configs as a user meets them: ``planecal run NAME`` prints lines of at
most 100 columns, its header and footnotes included (each config resumed from its committed rows
in results/, so nothing is computed again), and README's config table is what
``planecal configs`` lists."""

from __future__ import annotations

import contextlib
import io
import re
import shutil
from pathlib import Path

import pytest

from planecal import cli
from planecal.experiments import runner, summary
from planecal.experiments.config import load_config, shipped_configs
from planecal.experiments.runs import RunsFile

ROOT = Path(__file__).parents[1]
RESULTS = ROOT / "results"
README = ROOT / "README.md"
TABLE = re.compile(
    r"<!-- planecal configs: begin -->\n(.*?)<!-- planecal configs: end -->", re.DOTALL
)


def printed(argv: list[str]) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert cli.main(argv) == 0
    return out.getvalue()


# Run for real (each a few seconds, drawing its figures); the others' output is formatted by the
# same functions from their committed rows, so that the file stays fast.
RUN = ("efficiency", "paper_simulation", "runtime_scaling")


@pytest.mark.parametrize("name", sorted(shipped_configs()))
def test_every_line_planecal_run_prints_fits_100_columns(name, tmp_path, monkeypatch):
    """The real output of ``planecal run NAME --out runs/NAME`` on the config's committed rows
    (nothing computed again): the header, the summary table, its footnotes and the files
    written; for the configs not in RUN, or whose committed rows no longer cover them, the same
    lines from the functions that print them, on the rows that do."""
    config = load_config(name)
    stored = RunsFile(RESULTS / name / "runs.csv").frame()
    wanted = {t.row_id(s) for t in config.trials() for s in t.solvers}
    frame = stored[stored["row_id"].isin(wanted)]
    if name in RUN and len(frame) == len(wanted):
        monkeypatch.chdir(tmp_path)
        (tmp_path / "runs" / name).mkdir(parents=True)
        shutil.copy(RESULTS / name / "runs.csv", tmp_path / "runs" / name / "runs.csv")
        text = printed(["run", name, "--out", f"runs/{name}", "--no-progress"])
        assert " 0 row(s) run in " in f" {text.splitlines()[-1]}"  # nothing computed again
    else:
        figures = [f"runs/{name}/figures/{f}.png" for f in config.report.figures]
        text = "\n".join(
            [
                runner.header_text(config, len(frame), f"runs/{name}/runs.csv"),
                summary.summary_text(frame, config, f"runs/{name}", config.report.tables, figures),
                runner.footer_text(0, 0.04, len(figures), f"runs/{name}"),
            ]
        )
    assert f"{len(frame)} already in runs/{name}/runs.csv" in " ".join(text.split())
    lines = text.splitlines()
    assert any(line.startswith("setting  ") and "back-end" in line for line in lines), text
    assert len(lines) > 2 + len(frame.groupby(["setting_id", "solver"]))  # a line per row at least
    too_long = [line for line in lines if len(line) > summary.WIDTH]
    assert not too_long, "\n".join(too_long)


def configs_listed() -> list[tuple[str, str]]:
    """(name, question) of each config ``planecal configs`` lists, its wrapped lines joined."""
    entries: list[list[str]] = []
    for line in printed(["configs"]).splitlines()[1:]:
        name, _, text = line.strip().partition("  ")
        if line.startswith("  ") and not line.startswith("   "):
            entries.append([name, text.strip()])
        else:
            entries[-1][1] += " " + line.strip()
    return [(name, text) for name, text in entries]


def readme_table(configs: list[tuple[str, str]]) -> str:
    rows = [f"| `{name}` | {question} |" for name, question in configs]
    return "\n".join(["| config | question |", "|---|---|", *rows]) + "\n"


def test_the_readme_lists_the_configs_that_planecal_configs_lists():
    """README's table between its ``planecal configs`` markers is generated from the command's
    output: every shipped config, with the question it lists, in its order."""
    configs = configs_listed()
    assert [name for name, _ in configs] == sorted(shipped_configs())
    found = TABLE.search(README.read_text())
    assert found, "README.md has no table between <!-- planecal configs: begin/end --> markers"
    assert found.group(1) == readme_table(configs), (
        "README's config table differs from `planecal configs`; the table it lists is:\n"
        + readme_table(configs)
    )
