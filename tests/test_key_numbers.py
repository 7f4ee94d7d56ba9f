"""The numbers results/README.md quotes for the sweeps and the tip criteria are those
``python results/key_numbers.py`` prints from the committed results: each of its lines is a
bullet of the README, and the tip criteria's ratios are those of the study's own table."""

import importlib.util
from pathlib import Path

import pandas as pd
import pytest

RESULTS = Path(__file__).resolve().parents[1] / "results"


@pytest.fixture(scope="module")
def key_numbers():
    spec = importlib.util.spec_from_file_location("key_numbers", RESULTS / "key_numbers.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize(
    "section", ["noise_robustness", "design_study", "runtime_scaling", "touch_design"]
)
def test_every_key_number_line_is_quoted_in_the_readme(key_numbers, section):
    bullets = set((RESULTS / "README.md").read_text().splitlines())
    lines = getattr(key_numbers, section)()
    assert lines
    missing = [line for line in lines if f"- {line}" not in bullets]
    assert not missing, missing


def test_the_tip_criteria_line_gives_each_designs_ratios_to_random(key_numbers):
    table = pd.read_csv(RESULTS / "design_study" / "tables" / "touch_design.csv")
    (line,) = key_numbers.touch_design()
    planned = table[table["design"] != "random"]
    assert len(planned) == 5 and (table["design"] == "random").sum() == 1
    for _, row in planned.iterrows():
        assert (
            f"{row['design']}: predicted {row['predicted / random']:.2f}, realised "
            f"{row['realised / random']:.2f}, trace {row['trace / random']:.2f}"
        ) in line
    random = table[table["design"] == "random"].iloc[0]
    for design, row in planned.set_index("design").iterrows():
        for ratio, column in (
            ("trace / random", "Cramér–Rao trace"),
            ("predicted / random", "predicted tip RMS (mm)"),
            ("realised / random", "realised tip RMS (mm)"),
        ):
            assert row[ratio] == pytest.approx(row[column] / random[column], rel=1e-9), design
