"""The :class:`planecal.Calibration` a notebook gets from :func:`planecal.calibrate`: its robot, its
summary, report, robot file and plain data are what ``planecal calibrate`` prints and writes for
the same files (the command is a thin layer over them), up to the date and the timings."""

from __future__ import annotations

import json
import math
import re
import shlex

import numpy as np
import pytest
import yaml

import planecal
from planecal import cli
from planecal.models.simulate import paper_spec, simulate

NUMBER = r"\d[\d.]*(?:e[+-]?\d+)?"
TIMING = re.compile(NUMBER + r" s\b")  # "0.0142 s", "9.71e-07 s"
TIMED_ROW = re.compile(rf"^(\| lm \| \w+ \| \d+ \| ){NUMBER} \| {NUMBER} \|", re.M)  # report's
DATE = re.compile(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d[+-]\d\d:\d\d")


def untimed(text: str) -> str:
    """``text`` with its dates and timings (setup, solve) as placeholders."""
    text = TIMED_ROW.sub(r"\1<t> | <t> |", TIMING.sub("<t> s", text))
    return DATE.sub("<date>", text)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """The simulated files, the command's stdout and outputs for them, and the Calibration of
    the same files from the API (its sources the paths the command was given)."""
    tmp = tmp_path_factory.mktemp("calibration_object")
    data = simulate(paper_spec(gauge=True, encoder_noise=1e-5, seed=2))
    paths = {name: str(path) for name, path in data.write(tmp / "files").items()}
    files = [paths["robot.yaml"], paths["touches.csv"], "--planes", paths["planes.yaml"]]
    outputs = ["-o", str(tmp / "cli.yaml"), "--report", str(tmp / "cli_report"), "--folds", "0"]
    argv = ["calibrate", *files, *outputs]
    return data, paths, argv, tmp


def run_command(argv, capsys) -> str:
    capsys.readouterr()
    assert cli.main(argv) == 0
    return capsys.readouterr().out


@pytest.fixture(scope="module")
def calibration(session):
    data, paths, _, _ = session
    robot = planecal.load_robot(paths["robot.yaml"])
    planes = planecal.load_planes(paths["planes.yaml"])
    touches = planecal.load_touches(paths["touches.csv"], robot, planes)
    sources = {role: paths[f"{role}.{ext}"] for role, ext in SOURCES}
    return planecal.calibrate(robot, planes, touches, sources=sources)


SOURCES = (("robot", "yaml"), ("touches", "csv"), ("planes", "yaml"))


def test_the_calibrated_robot_is_the_actual_one_where_the_touches_see_it(session, calibration):
    data = session[0]
    robot = calibration.robot
    assert isinstance(robot, planecal.Robot) and robot.name == data.nominal.name
    assert calibration.result.ok and calibration.plausibility.passed
    # the held-out tips: the calibrated robot predicts the actual one's far better than nominal
    actual = planecal.predict(data.actual, data.test_q)
    before = np.linalg.norm(planecal.predict(data.nominal, data.test_q) - actual, axis=1)
    after = np.linalg.norm(planecal.predict(robot, data.test_q) - actual, axis=1)
    assert before.mean() > 1.0 and after.mean() < 0.05 * before.mean()
    # a2 (well identified) as the actual robot's
    assert abs(robot.a[1] - data.actual.a[1]) < 0.05 < abs(data.nominal.a[1] - data.actual.a[1])
    assert repr(calibration).startswith(f"Calibration('{robot.name}' from ")


def test_summary_report_and_file_are_what_the_command_prints_and_writes(
    session, calibration, capsys
):
    _, _, argv, tmp = session
    stdout = run_command(argv, capsys)
    command = shlex.join(["planecal", *argv])
    output, report_dir = str(tmp / "cli.yaml"), str(tmp / "cli_report")

    summary = calibration.summary(0, refit=True, output=output, report_dir=report_dir)
    # the command prints the same text, each parameter it names as the flag that sets it
    flags = cli.parse(argv).flags
    assert untimed(stdout) == untimed(cli.flag_terms(summary, flags)) + "\n"
    assert all(len(line) <= 100 for line in summary.splitlines())

    written = calibration.save(tmp / "api.yaml", command=command)
    assert written == tmp / "api.yaml"
    ours = yaml.safe_load(untimed(written.read_text()))
    theirs = yaml.safe_load(untimed((tmp / "cli.yaml").read_text()))
    assert ours == theirs and ours["provenance"]["command"] == command
    back = planecal.load_robot(written)
    # the file is in degrees: x * 180/pi written exactly, read back * pi/180, one rounding each way
    np.testing.assert_array_max_ulp(back.parameters, calibration.robot.parameters, maxulp=2)

    report = calibration.report(tmp / "api_report", folds=0, command=command)
    assert report == tmp / "api_report" / "report.md"
    names = sorted(p.name for p in report.parent.iterdir())
    assert names == sorted(p.name for p in (tmp / "cli_report").iterdir())
    assert names == ["errors.png", "report.md", "residuals.png"]
    assert untimed(report.read_text()) == untimed((tmp / "cli_report" / "report.md").read_text())


def test_the_plain_data_is_json_and_says_what_the_summary_says(calibration):
    record = calibration.to_dict()
    text = json.dumps(record, allow_nan=False)  # no NaN or infinity: JSON's own values only
    assert json.loads(text) == record
    assert record["status"] == "converged" and record["solver"] == "lm"
    ident = record["identifiability"]
    summary = calibration.summary()
    counts = (
        f"identified {ident['identified']} of the {ident['robot_parameters']} robot parameters' "
        f"directions, {ident['weak']} weakly identified, {ident['unidentifiable']} unidentifiable"
    )
    assert counts in summary.replace("\n  ", " ")
    listed = [line[4:] for line in summary.splitlines() if line.startswith("  - ")]
    assert ident["unidentifiable_directions"] == listed and len(listed) == ident["unidentifiable"]
    robot, nominal = calibration.robot, calibration.nominal
    rows = {row["name"]: row for row in record["parameters"]}
    assert list(rows) == nominal.parameter_names
    to_deg = 180.0 / math.pi  # the PUMA's file writes its angles in degrees
    for name, value, is_length in zip(
        robot.parameter_names, robot.parameters, robot.is_length, strict=True
    ):
        row = rows[name]
        shown = value if is_length else value * to_deg
        assert row["unit"] == ("mm" if is_length else "deg"), row
        assert math.isclose(row["calibrated"], shown, rel_tol=1e-9, abs_tol=1e-9), row
        assert (row["std"] is None) == (not row["identified"]), row  # NaN became None
    held = set(ident["held_at_nominal"])
    assert held == {name for name, row in rows.items() if not row["free"]}
    assert all(rows[name]["error"] == 0 for name in held)


def test_findings_are_computed_once_per_setting(calibration):
    assert calibration.findings(0, refit=False) is calibration.findings(0, refit=False)
    rows = calibration.parameters()
    assert [row.name for row in rows] == calibration.nominal.parameter_names
    assert [row.name for row in rows if row.identified] == [
        row.name for row in calibration.findings(0, refit=False).parameters if row.identified
    ]
