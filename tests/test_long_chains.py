"""The calibration summary on long chains: at most SHOWN_DIRECTIONS unidentifiable directions, each
by its largest terms, every line within 100 columns, the full list in the report; and its counts
(identified / weakly identified / unidentifiable) the number of directions it lists and what
``planecal identifiability`` says on the same files, on a 7-joint arm imported from URDF."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from test_small_data import long_chain, table_case
from urdf_cases import joint, urdf

import planecal
from planecal import cli
from planecal.calibration import findings, report
from planecal.calibration.advice import tip_effect, workspace_jacobian
from planecal.models.build import build_problem
from planecal.models.identifiability import (
    SHOWN_DIRECTIONS,
    SHOWN_TERMS,
    analyze,
    short_direction,
)
from planecal.models.simulate import SimulatedPlane, SimulationSpec
from planecal.models.simulate import simulate as simulate_spec

WIDTH = 100
COUNTS = re.compile(
    r"identified (\d+) of the (\d+) robot parameters' directions, (\d+) weakly identified, "
    r"(\d+) unidentifiable"
)
HEADING = re.compile(r"^(\d+) unidentifiable directions?\b")
MORE = re.compile(r"^  … and (\d+) more")
HALF_PI = np.pi / 2
PLANES = """planes:
  X: {normal: [1, 0, 0], offset: 600.0}
  Y: {normal: [0, 1, 0], offset: 300.0}
  Z: {normal: [0, 0, 1], offset: 100.0}
  Z2: {normal: [0, 0, 1], offset: 250.0}
gauges:
  - {planes: [Z, Z2], distance: 150.0}
"""


def panda() -> str:
    """A Franka-Panda-like 7R arm: joint origins and limits as its URDF, a fixed flange link."""
    j = [
        ("link0", (0, 0, 0.333), (0, 0, 0), (-2.8973, 2.8973)),
        ("link1", (0, 0, 0), (-HALF_PI, 0, 0), (-1.7628, 1.7628)),
        ("link2", (0, -0.316, 0), (HALF_PI, 0, 0), (-2.8973, 2.8973)),
        ("link3", (0.0825, 0, 0), (HALF_PI, 0, 0), (-3.0718, -0.0698)),
        ("link4", (-0.0825, 0.384, 0), (-HALF_PI, 0, 0), (-2.8973, 2.8973)),
        ("link5", (0, 0, 0), (HALF_PI, 0, 0), (-0.0175, 3.7525)),
        ("link6", (0.088, 0, 0), (HALF_PI, 0, 0), (-2.8973, 2.8973)),
    ]
    joints = [
        joint(f"joint{k + 1}", "revolute", parent, f"link{k + 1}", xyz, rpy, limits=limits)
        for k, (parent, xyz, rpy, limits) in enumerate(j)
    ]
    return urdf(
        "panda", [*joints, joint("flange", "fixed", "link7", "link8", (0, 0, 0.107), (0, 0, 0))]
    )


def logical_lines(text: str) -> list[str]:
    """The summary's lines as written before wrapping at WIDTH columns: a line indented two
    columns past the one before it, and no list item ('- ', '… '), continues that one."""
    lines: list[tuple[int, str]] = []
    for line in text.splitlines():
        indent = len(line) - len(line.lstrip(" "))
        item = line.lstrip(" ").startswith(("- ", "… "))
        if lines and indent == lines[-1][0] + 2 and not item:
            lines[-1] = (lines[-1][0], f"{lines[-1][1]} {line.strip()}")
        else:
            lines.append((indent, line))
    return [line for _, line in lines]


def listed_directions(lines: list[str]) -> tuple[int, list[str], int]:
    """The summary's unidentifiable directions: the count its heading gives, the lines shown, and
    how many more it says there are."""
    start = next(k for k, line in enumerate(lines) if HEADING.match(line))
    count = int(HEADING.match(lines[start]).group(1))
    shown, more = [], 0
    for line in lines[start + 1 :]:
        if line.startswith("  - "):
            shown.append(line[4:])
        elif MORE.match(line):
            more = int(MORE.match(line).group(1))
            break
        elif not line.startswith("    "):  # neither an item nor its continuation
            break
    return count, shown, more


def terms(text: str) -> int:
    """The terms a summary line shows of a direction (its '+ … (N terms)' not counted)."""
    return len(re.split(r" [+-] ", text.split(" + … (")[0]))


@pytest.fixture(scope="module")
def chain():
    """The 15-joint chain touching one table of unknown pose 25 times (MAP fit of every parameter:
    most of its 63 parameters' directions are unidentifiable, each a long combination)."""
    ds = table_case(25, 4)
    calibration = planecal.calibrate(ds.nominal, ds.planes, ds.touches, prior=True)
    return findings.build(calibration, refit=False)


def test_a_long_chain_summary_shows_a_few_short_directions_and_the_report_all(chain, tmp_path):
    text = report.summary(chain)
    lines = text.splitlines()
    assert max(len(line) for line in lines) <= WIDTH
    count, shown, more = listed_directions(lines)
    assert count == len(chain.directions) == len(chain.calibration.identifiability.unidentifiable)
    assert count > SHOWN_DIRECTIONS and len(shown) == SHOWN_DIRECTIONS
    assert len(shown) + more == count
    assert all(terms(line) <= SHOWN_TERMS for line in shown)
    assert any(line.endswith(" terms)") for line in shown)  # long combinations cut, and said so
    # the largest tip motion first; the report lists every direction in full
    effects = [d.tip_effect for d in chain.directions]
    assert effects == sorted(effects, reverse=True)
    markdown = report.write(chain, tmp_path / "r").read_text()
    assert all(f"- **{d.text}** (tip motion" in markdown for d in chain.directions)
    assert f"{count} unidentifiable directions" in markdown


def test_the_tip_effect_is_the_tip_motion_of_one_prior_scale(chain):
    c = chain.calibration
    structural = planecal.models.identifiability.structural_jacobian(c.problem_all)[0]
    workspace = workspace_jacobian(c.nominal)
    # d1 with the table's offset translates every tip: one prior scale (2 mm) moves it 2 mm
    offset = next(d.text for d in chain.directions if d.text.endswith("T offset - d1"))
    assert tip_effect(offset, c, structural, workspace) == pytest.approx(2.0, rel=1e-3)
    assert np.isnan(tip_effect("no such direction", c, structural, workspace))


def test_a_short_direction_keeps_its_largest_terms():
    text = "a1 + 0.0394 d10 + 0.166 d14 + 0.0252 T offset - 0.104 tool_x - 0.0809 tool_y"
    assert short_direction(text) == "a1 + 0.166 d14 - 0.104 tool_x + … (6 terms)"
    # a direction and its negative are one: the largest term leads with a plus
    assert short_direction("0.3 d2 + 0.1 a1 + 0.05 a4 - d3") == "d3 - 0.3 d2 - 0.1 a1 + … (4 terms)"
    for unchanged in ("d3 - d2", "theta1 + 0.0269 T tilt 1 + 0.0328 T tilt 2", "length scale (x)"):
        assert short_direction(unchanged) == unchanged


def counts_agree(files: list[str], capsys) -> tuple[int, int, int, int]:
    """Calibrate ``files`` and analyse them with ``planecal identifiability``: the summary's counts
    (returned: identified, robot parameters, weak, unidentifiable) add up, its unidentifiable
    count is that of the directions it lists (at most SHOWN_DIRECTIONS shown, the rest counted),
    and both of identifiability's outputs say the same; every line within WIDTH columns."""
    assert cli.main(["calibrate", *files]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    identified, n, weak, unidentifiable = map(int, COUNTS.search(" ".join(out.split())).groups())
    count, shown, more = listed_directions(lines)
    assert identified + weak + unidentifiable == n
    assert unidentifiable == count == len(shown) + more > 0 and len(shown) <= SHOWN_DIRECTIONS
    assert max(len(line) for line in lines) <= WIDTH
    # planecal identifiability on the same files: the same counts, and its JSON the same list
    assert cli.main(["identifiability", *files, "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert (data["n_identified"], data["n_weak"], data["n_unidentifiable"]) == (
        identified,
        weak,
        unidentifiable,
    )
    assert data["n_parameters"] == n and len(data["unidentifiable"]) == count
    assert data["n_parameters"] - data["parameter_rank"] == unidentifiable
    assert cli.main(["identifiability", *files]) == 0
    text = capsys.readouterr().out
    assert COUNTS.search(" ".join(text.split())).groups() == (
        str(identified),
        str(n),
        str(weak),
        str(unidentifiable),
    )
    listed_count, listed_shown, listed_more = listed_directions(text.splitlines())
    assert listed_count == count == len(listed_shown) + listed_more
    assert len(listed_shown) <= SHOWN_DIRECTIONS
    assert max(len(line) for line in text.splitlines()) <= WIDTH
    return identified, n, weak, unidentifiable


def test_a_urdf_arms_counts_agree_with_its_list_and_with_planecal_identifiability(tmp_path, capsys):
    (tmp_path / "panda.urdf").write_text(panda())
    (tmp_path / "truth.yaml").write_text(PLANES)
    robot, sim = tmp_path / "robot.yaml", tmp_path / "sim"
    for args in (
        ["import-urdf", tmp_path / "panda.urdf", "--base", "link0", "--tip", "link8"]
        + ["--tool", "0,0,0.1", "-o", robot],
        ["simulate", robot, "--planes", tmp_path / "truth.yaml", "--touches", "30"]
        + ["--test-touches", "0", "-o", sim],
    ):
        assert cli.main([str(a) for a in args]) == 0
    capsys.readouterr()
    files = [
        str(sim / "robot.yaml"),
        str(sim / "touches.csv"),
        "--planes",
        str(sim / "planes.yaml"),
    ]
    # 7 joints x 4 DH parameters and a 6-parameter tool frame; more directions than are shown
    _, n, _, unidentifiable = counts_agree(files, capsys)
    assert n == 34 and unidentifiable > SHOWN_DIRECTIONS


def test_counts_agree_where_calibrate_adds_hayatis_beta(tmp_path, capsys):
    """calibrate fits the PUMA's link 2 with Hayati's beta (its axes 2 and 3 are parallel) and
    holds d2; its summary still counts the robot as given, as planecal identifiability does."""
    (tmp_path / "truth.yaml").write_text(PLANES)
    sim = tmp_path / "sim"
    simulate = ["simulate", "puma560-paper", "--planes", str(tmp_path / "truth.yaml")]
    assert cli.main([*simulate, "--touches", "15", "--test-touches", "0", "-o", str(sim)]) == 0
    capsys.readouterr()
    files = [
        str(sim / "robot.yaml"),
        str(sim / "touches.csv"),
        "--planes",
        str(sim / "planes.yaml"),
    ]
    _, n, _, _ = counts_agree(files, capsys)
    assert n == len(planecal.load_robot(files[0]).parameter_names)
    assert cli.main(["calibrate", *files]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert (
        "link 2 uses Hayati's beta2" in out
        and f"of the {n + 1} parameters (with Hayati's beta2)" in out
    )


def test_every_null_direction_is_listed_once():
    """One direction per dimension of the null space, however many: the 15-joint chain's exact
    nominal model touching one table 12 times under normal-consistency leaves 40-odd."""
    spec = SimulationSpec(
        robot=long_chain(),
        planes=(SimulatedPlane("T", (0.0, 0.0, 1.0), -200.0, normal_known=False),),
        touches_per_plane=12,
        encoder_noise=1e-4,
        length_error=0.0,
        angle_error=0.0,
        seed=6,
    )
    ds = simulate_spec(spec)
    for formulation in ("normal-consistency", "point-to-plane"):
        problem = build_problem(ds.nominal, ds.planes, ds.touches, formulation, free="all")
        analysis = analyze(problem)
        texts = analysis.unidentifiable
        assert len(texts) == len(set(texts)) == analysis.n_unknowns - analysis.rank
        assert analysis.n_unidentifiable <= len(texts) and len(texts) > SHOWN_DIRECTIONS
