"""Fuzzing ``planecal plan`` and ``planecal simulate`` through the command line (hypothesis,
derandomised so every run tries the same cases): any mix of valid, negative, huge, non-finite and
malformed values for their options, and outputs that are the inputs, their folder, an existing
file or empty.  The contract: exit 0 with the outputs written, or exit 2 with one line on stderr
(``planecal CMD: error: ...``, usage or traceback never), nothing written and the inputs
untouched."""

from __future__ import annotations

import contextlib
import functools
import io
import tempfile
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from planecal import cli
from planecal.models.robots import load_robot, save_robot
from planecal.models.simulate import FILES

FUZZ = settings(
    max_examples=80,
    deadline=None,  # no wall-time assertion: a slow machine must not fail a correct command
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)
MAX_MESSAGE = 2500
PLANES = {
    "planes": {
        "X": {"normal": [1.0, 0.0, 0.0], "offset": 500.0},
        "Y": {"normal": [0.0, 1.0, 0.0], "offset": 500.0},
        "Z": {"normal": [0.0, 0.0, 1.0], "offset": 0.0},
    }
}
UNPLACED = {"planes": {"X": {"normal": [1.0, 0.0, 0.0]}, "Z": {"normal": [0.0, 0.0, 1.0]}}}
FAR = {"planes": {"X": {"normal": [1.0, 0.0, 0.0], "offset": 1e5}}}
PLANE_FILES = {"placed": PLANES, "without offsets": UNPLACED, "out of reach": FAR}

# Option values: valid ones (kept small, so that a case runs in well under a second), and the
# negative, huge, non-finite and malformed ones every option must refuse in one line.
BAD_NUMBERS = ["-1", "nan", "inf", "-inf", "1e308", "1e999", "", "abc", "0x10", "1,2", " "]
HUGE = ["1000000000", "10" * 20]
SIMULATE = {
    "--touches": (["3", "5", "12"], ["0", "2", "-3", "100001", *HUGE, "x", "1.5"]),
    "--test-touches": (["0", "2", "5"], ["-1", "99998", *HUGE, "1.5"]),
    "--errors": (
        ["2,0.02", "0,0", "0.5,0.001", "1e11,0.02"],
        ["2,4", "-1,0.02", "2,-0.1", "nan,1", "1e308,1", "2", "2,0.02,1", "a,b", "", ",", "inf,0"],
    ),
    "--noise": (["0", "1e-4", "0.05"], ["0.2", "1e12", *BAD_NUMBERS]),
    "--seed": (["0", "7", "123456789"], ["-1", "1e3", "99999999999999999999", "x"]),
    "--tell": (["normals", "all", "nothing"], ["some", ""]),
}
PLAN = {
    "--touches": (["23", "30", "60"], ["0", "9", "-1", "20000", *HUGE, "x"]),
    "--criterion": (["A", "D", "E", "I", "G"], ["F", ""]),
    "--seed": SIMULATE["--seed"],
    "--encoder-noise": (["0", "1e-4"], BAD_NUMBERS),
    "--probe-step": (["0.1", "0"], BAD_NUMBERS),
    "--repeatability": (["0.01", "0"], BAD_NUMBERS),
}
CANDIDATES = (["60", "120", "200"], ["0", "24", "-5", "1000000", *HUGE, "x"])
REQUIRED = ("--touches",)
planes_kinds = st.sampled_from(["placed"] * 6 + sorted(PLANE_FILES))
outputs = st.sampled_from(
    ["new"] * 9 + ["empty", "blank", "robot", "planes", "folder", "file", "nested"]
)


def drawn_options(draw, table: dict) -> list[str]:
    """Each option of ``table`` ({flag: (valid, bad)}) left out (a required one never), or given a
    valid value (most often), or a bad one."""
    argv = []
    for flag, (valid, bad) in table.items():
        kinds = ["valid"] * 4 + ["bad"] + ([] if flag in REQUIRED else ["default"])
        kind = draw(st.sampled_from(kinds))
        if kind != "default":
            argv += [flag, draw(st.sampled_from(valid if kind == "valid" else bad))]
    return argv


def run(argv: list[str]) -> tuple[int, str, str]:
    """``planecal ARGV`` in this process: its exit code, stdout and stderr."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = cli.main(argv)
        except SystemExit as stop:  # argparse's own exits
            code = stop.code
    return code, out.getvalue(), err.getvalue()


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder``, by relative path, with its bytes."""
    return {
        str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
    }


@functools.cache
def robot_file() -> bytes:
    """The built-in PUMA as ``save_robot`` writes it (written once, copied into every case)."""
    with tempfile.TemporaryDirectory() as name:
        save_robot(load_robot("puma560-paper"), Path(name) / "robot.yaml")
        return (Path(name) / "robot.yaml").read_bytes()


def inputs_in(folder: Path, planes: str) -> tuple[Path, Path]:
    """A robot file and a planes file (``PLANE_FILES[planes]``) in ``folder``."""
    robot, planes_path = folder / "robot.yaml", folder / "planes.yaml"
    robot.write_bytes(robot_file())
    planes_path.write_text(yaml.safe_dump(PLANE_FILES[planes]))
    (folder / "existing.csv").write_text("plane,q1\n")
    return robot, planes_path


def output_path(kind: str, folder: Path, robot: Path, planes: Path, name: str) -> str:
    return {
        "new": str(folder / "out" / name),
        "empty": "",
        "blank": "  ",
        "robot": str(robot),
        "planes": str(planes),
        "folder": str(folder),
        "file": str(folder / "existing.csv"),
        "nested": str(folder / "existing.csv" / name),
    }[kind]


def assert_contract(command: str, code, out: str, err: str, before: dict, after: dict):
    """Exit 0 (what it wrote named on stdout) or 2 with one bounded stderr line, nothing written
    and the inputs as they were."""
    assert code in (0, 2), (code, err)
    assert "Traceback" not in err and "usage:" not in err, err
    if code == 2:
        assert err.count("\n") == 1 and err.startswith(f"planecal {command}: error: "), err
        assert len(err) < MAX_MESSAGE
        assert after == before, "a refused command wrote or changed files"
    else:
        assert out.startswith(("wrote ", "planned ")), out
        assert {k: after[k] for k in before} == before, "an input was changed"
        if command == "plan":  # its summary's lines wrap at 100 columns
            assert all(len(line) <= 100 for line in out.splitlines()), out


@FUZZ
@given(data=st.data())
@example(data=None)  # the classes found before, below, then hypothesis' own cases
def test_simulate_command(data):
    cases = (
        [
            ("placed", "new", ["--touches", "1000000000"]),
            ("placed", "new", ["--touches", "5", "--noise", "nan"]),
            ("placed", "new", ["--touches", "5", "--noise", "-1"]),
            ("placed", "new", ["--touches", "5", "--seed", "-1"]),
            ("placed", "new", ["--touches", "5", "--errors", "1e308,1"]),
            ("placed", "robot", ["--touches", "5"]),
            ("placed", "folder", ["--touches", "5"]),
            ("placed", "empty", ["--touches", "5"]),
            ("placed", "file", ["--touches", "5"]),
            ("placed", "new", ["--touches", "x"]),
        ]
        if data is None
        else [(data.draw(planes_kinds), data.draw(outputs), drawn_options(data.draw, SIMULATE))]
    )
    for planes_kind, output, options in cases:
        with tempfile.TemporaryDirectory() as name:
            folder = Path(name)
            robot, planes = inputs_in(folder, planes_kind)
            target = output_path(output, folder, robot, planes, "sim")
            before = snapshot(folder)
            code, out, err = run(
                ["simulate", str(robot), "--planes", str(planes), *options, "-o", target]
            )
            after = snapshot(folder)
            assert_contract("simulate", code, out, err, before, after)
            if code == 0:
                written = {str(Path(target, f).relative_to(folder)) for f in FILES}
                assert written <= set(after), sorted(after)


@FUZZ
@given(data=st.data())
@example(data=None)
def test_plan_command(data):
    cases = (
        [
            ("placed", "new", ["--touches", "100", "--candidates", "100"]),
            ("placed", "new", ["--criterion", "D", "--touches", "20", "--candidates", "200"]),
            ("placed", "new", ["--touches", "30", "--candidates", "10" * 20]),
            ("placed", "planes", ["--touches", "30", "--candidates", "60"]),
            ("placed", "new", ["--touches", "30", "--candidates", "60", "--probe-step", "nan"]),
        ]
        if data is None
        else [
            (
                data.draw(planes_kinds),
                data.draw(outputs),
                [  # --candidates always given: the default's 1000 take long
                    *drawn_options(data.draw, PLAN),
                    "--candidates",
                    data.draw(st.sampled_from(CANDIDATES[0] * 4 + CANDIDATES[1])),
                ],
            )
        ]
    )
    for planes_kind, output, options in cases:
        with tempfile.TemporaryDirectory() as name:
            folder = Path(name)
            robot, planes = inputs_in(folder, planes_kind)
            target = output_path(output, folder, robot, planes, "plan.csv")
            before = snapshot(folder)
            code, out, err = run(
                ["plan", str(robot), "--planes", str(planes), *options, "-o", target]
            )
            after = snapshot(folder)
            assert_contract("plan", code, out, err, before, after)
            if code == 0:
                assert str(Path(target).relative_to(folder)) in after


@pytest.mark.parametrize(
    "options, expected",
    [
        (["--touches", "100", "--candidates", "100"], None),  # every candidate planned
        (
            ["--criterion", "D", "--touches", "20", "--candidates", "200"],
            "field '--touches': 20 touches cannot determine the 20 identifiable parameter "
            "combinations and 3 plane unknowns: plan at least 23",
        ),
        (
            ["--touches", "20000", "--candidates", "30000"],
            "field '--touches': must be at most 10000, got 20000",
        ),
        (
            ["--touches", "30", "--candidates", "200000"],
            "field '--candidates': must be at most 100000, got 200000",
        ),
    ],
)
def test_plan_plans_every_candidate_and_refuses_too_few_touches_or_too_many(
    tmp_path, options, expected
):
    robot, planes = inputs_in(tmp_path, "placed")
    code, out, err = run(
        ["plan", str(robot), "--planes", str(planes), *options, "-o", str(tmp_path / "p.csv")]
    )
    if expected is None:
        assert code == 0 and all(len(line) <= 100 for line in out.splitlines()), out
        assert out.replace("\n  ", " ").startswith(
            "planned 100 touches (X 34, Y 33, Z 33) from 100 candidates for criterion I, weighing "
            "by the noise model"
        )
        assert len((tmp_path / "p.csv").read_text().splitlines()) == 101
    else:
        assert code == 2 and err == f"planecal plan: error: {expected}\n"
        assert not (tmp_path / "p.csv").exists()


def test_argparse_errors_are_one_line_and_help_still_shows_the_usage(capsys):
    for argv, expected in (
        (
            ["simulate", "robot.yaml", "--planes", "p.yaml", "--touches", "abc", "-o", "o"],
            ("planecal simulate: error: argument --touches: invalid int value: 'abc'\n"),
        ),
        (
            ["plan", "r", "--planes", "p", "--touches", "3", "--criterion", "Q", "-o", "x"],
            (
                "planecal plan: error: argument --criterion: invalid choice: 'Q' (choose from 'A', "
                "'D', 'E', 'I', 'G')\n"
            ),
        ),
        (
            ["run", "--jobs", "two", "paper_simulation"],
            ("planecal run: error: argument --jobs: invalid int value: 'two'\n"),
        ),
        (
            ["simulate"],
            (
                "planecal simulate: error: the following arguments are required: robot, --planes, "
                "--touches, -o/--output\n"
            ),
        ),
        (["bogus"], None),
    ):
        code, out, err = run(argv)
        assert code == 2 and out == "" and err.count("\n") == 1, err
        if expected is None:
            assert err.startswith("planecal: error: argument COMMAND: invalid choice: 'bogus'")
        else:
            assert err == expected
    code, out, err = run(["simulate", "--help"])
    assert code == 0 and out.startswith("usage: planecal simulate") and err == ""
