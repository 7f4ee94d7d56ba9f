"""Hostile input and output safety: every bad file or option is refused with exit 2 and
exactly one stderr line naming the file, line and field, with no warning before it, before any
back-end solve or kinematics pass, writing nothing and leaving the inputs as they were; outputs
never overwrite an input, and a failed write (unwritable place, full disk) leaves no partial
output behind, after no more work than the command does when the write succeeds."""

from __future__ import annotations

import errno
import os
import re
import shutil
import stat
import subprocess
import sys
import warnings
from collections import Counter

import numpy as np
import pytest

from planecal import cli
from planecal.models import kinematics
from planecal.models.data import load_planes
from planecal.models.files import write_atomically
from planecal.solvers.base import Solver

INPUTS = ("robot.yaml", "planes.yaml", "touches.csv")
NO_WORK = Counter()  # no back-end solve, no kinematics pass
BOMB = "".join(f"{b}: &{b} [{', '.join([f'*{a}'] * 9)}]\n" for a, b in zip("abcdefg", "bcdefgh"))


@pytest.fixture(scope="module")
def case_files(paper_data, tmp_path_factory):
    return paper_data.write(tmp_path_factory.mktemp("hostile"))


def copy_inputs(case_files, folder):
    for name in INPUTS:
        shutil.copy(case_files[name], folder / name)
    return {name: folder / name for name in INPUTS}


def replace(old: str, new: str):
    def edit(data: bytes) -> bytes:
        assert old.encode() in data, old
        return data.replace(old.encode(), new.encode(), 1)

    return edit


def run_cli(argv, capsys):
    """``planecal ARGV`` in-process: (exit code, stdout, stderr, warnings that reached the user,
    the work done: a Counter of back-end solves and kinematics passes, each pass one call of the
    generator every forward-kinematics and Jacobian function draws its chains from)."""
    work, solve_once, chains = Counter(), Solver.solve_once, kinematics._chains

    def counted_solve(self, problem):
        work["solves"] += 1
        return solve_once(self, problem)

    def counted_chains(*args, **kwargs):
        work["kinematics passes"] += 1
        return chains(*args, **kwargs)

    with pytest.MonkeyPatch.context() as patch, warnings.catch_warnings(record=True) as seen:
        patch.setattr(Solver, "solve_once", counted_solve)
        patch.setattr(kinematics, "_chains", counted_chains)
        warnings.simplefilter("always")
        code = cli.main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err, seen, work


def assert_refused(code, err, seen, work, command, expected, most=NO_WORK):
    """Exit 2, one short line naming ``expected``, no warning, and no more work than ``most`` (by
    default none: refused before solving or evaluating anything)."""
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith(f"planecal {command}: error: "), err
    assert "Traceback" not in err and not seen, (err, seen)
    assert work <= most and len(err) < 2500, (work, most, len(err))
    for text in expected:
        assert text in err, (text, err)


# file: (edit of its bytes, strings the one-line message must contain)
BAD_FILES = {
    "robot not UTF-8": (
        "robot.yaml",
        lambda b: b.replace(b"puma", b"pu\xffma", 1),
        ["robot.yaml:1", "not UTF-8", "0xff"],
    ),
    "touches not UTF-8": (
        "touches.csv",
        lambda b: b.replace(b"X,", b"X\xfe,", 3),
        ["touches.csv:2", "not UTF-8"],
    ),
    "planes not UTF-8": ("planes.yaml", lambda b: b + b"# \xc3\n", ["planes.yaml:8", "not UTF-8"]),
    "gauges a boolean": (
        "planes.yaml",
        lambda b: b + b"gauges: true\n",
        ["field 'gauges'", "list of gauges"],
    ),
    "angle unit a list": (
        "robot.yaml",
        replace("angle_unit: deg", "angle_unit: [deg]"),
        ["field 'angle_unit'"],
    ),
    "normal of words": (
        "planes.yaml",
        replace("[1.0, 0.0, 0.0]", "[a, b, c]"),
        ["planes.yaml:3", "field 'planes.X.normal'"],
    ),
    "links a scalar": (
        "robot.yaml",
        lambda b: b.split(b"links:")[0] + b"links: 5\n",
        ["field 'links'"],
    ),
    "integer of 500 digits": (
        "robot.yaml",
        replace("a: 431.8", "a: 1" + "0" * 500),
        ["robot.yaml:7", "field 'links[1].a'"],
    ),
    "integer of 5000 digits": (
        "robot.yaml",
        replace("a: 431.8", "a: 1" + "0" * 5000),
        ["robot.yaml", "4300 digits"],
    ),
    "nested 5000 deep": (
        "robot.yaml",
        replace("name: puma560-paper", "name: " + "[" * 5000 + "]" * 5000),
        ["robot.yaml:1", "nested more than"],
    ),
    "all link lengths 0": (
        "robot.yaml",
        lambda b: b"name: z\nlinks:\n" + b"  - {a: 0, d: 0, alpha: 1}\n" * 6,
        ["field 'links'", "tip never leaves"],
    ),
    "length near 1e308": (
        "robot.yaml",
        replace("a: 431.8", "a: 1.7e+308"),
        ["field 'links[1].a'", "magnitude"],
    ),
    "reading near 1e308": (
        "touches.csv",
        lambda b: re.sub(rb"\nX,[^,]*,", b"\nX,1.7e308,", b, count=1),
        ["touches.csv:2", "field 'q1'", "magnitude"],
    ),
    "CSV field over 131072 characters": (
        "touches.csv",
        lambda b: b.replace(b"\nX,", b'\nX,"' + b"1" * 140_000 + b'",', 1),
        ["touches.csv:2", "field larger than field limit"],
    ),
    "limits with a NaN": (
        "robot.yaml",
        replace("limits: [-160.0, 160.0]", "limits: [.nan, 1]"),
        ["robot.yaml:6", "field 'links[0].limits[0]'"],
    ),
    "limits of booleans": (
        "robot.yaml",
        replace("limits: [-160.0, 160.0]", "limits: [false, true]"),
        ["field 'links[0].limits[0]'", "got False"],
    ),
    "length unit a list": (
        "robot.yaml",
        replace("length_unit: mm", "length_unit: [mm]"),
        ["field 'length_unit'"],
    ),
    "length unit a number": (
        "robot.yaml",
        replace("length_unit: mm", "length_unit: 5"),
        ["field 'length_unit'"],
    ),
    "name a list": ("robot.yaml", replace("name: puma560-paper", "name: [a, b]"), ["field 'name'"]),
    "duplicate key": (
        "robot.yaml",
        replace("name: puma560-paper", "name: a\nname: b"),
        ["robot.yaml:2", "duplicate key 'name'"],
    ),
    "duplicate plane": (
        "planes.yaml",
        replace("  Y:", "  X:"),
        ["planes.yaml:4", "duplicate key 'X'"],
    ),
    "multi-line YAML error": (
        "robot.yaml",
        replace("links:", "links: [\n  - {a: 1"),
        ["robot.yaml:", "not valid YAML"],
    ),
    "alias bomb in the name": (
        "robot.yaml",
        lambda b: (
            b"a: &a [x, x, x, x, x, x, x, x, x]\n"
            + BOMB.encode()
            + b.replace(b"name: puma560-paper", b"name: *h")
        ),
        ["robot.yaml:", "past 100000 nodes"],
    ),
    "alias bomb in a gauge": (
        "planes.yaml",
        lambda b: (
            b"a: &a [x, x, x, x, x, x, x, x, x]\n"
            + BOMB.encode()
            + b
            + b"gauges:\n  - {planes: [X, *h], distance: 1}\n"
        ),
        ["planes.yaml:", "past 100000"],
    ),
    "recursive alias": (
        "robot.yaml",
        replace("name: puma560-paper", "name: &r [*r]"),
        ["refers to itself"],
    ),
}


@pytest.mark.parametrize("name", BAD_FILES)
def test_bad_file_is_one_line_writes_nothing_and_leaves_the_inputs(
    name, case_files, tmp_path, capsys
):
    file, edit, expected = BAD_FILES[name]
    paths = copy_inputs(case_files, tmp_path)
    paths[file].write_bytes(edit(paths[file].read_bytes()))
    before = {p: p.read_bytes() for p in paths.values()}
    (tmp_path / "report").mkdir()
    (tmp_path / "report" / "report.md").write_text("an earlier report\n")
    code, _, err, seen, work = run_cli(
        [
            "calibrate",
            paths["robot.yaml"],
            paths["touches.csv"],
            "--planes",
            paths["planes.yaml"],
            "-o",
            tmp_path / "out.yaml",
            "--report",
            tmp_path / "report",
        ],
        capsys,
    )
    assert_refused(code, err, seen, work, "calibrate", [file, *expected])
    assert {p: p.read_bytes() for p in paths.values()} == before
    assert not (tmp_path / "out.yaml").exists()
    assert sorted(os.listdir(tmp_path / "report")) == ["report.md"]
    assert (tmp_path / "report" / "report.md").read_text() == "an earlier report\n"
    assert sorted(os.listdir(tmp_path)) == sorted([*INPUTS, "report"])  # no temporary left behind


@pytest.mark.parametrize(
    "values, offset", [([1e200, 0, 0], 2.0), ([1e-200, 0, 0], 2e-200), ([3e307, 4e307, 0], 1.0)]
)
def test_a_normal_of_any_magnitude_is_its_direction(tmp_path, values, offset):
    """A normal's length cancels (the offset is in its units): it must neither overflow nor
    underflow to zero in the norm."""
    path = tmp_path / "planes.yaml"
    path.write_text(
        f"planes:\n  X: {{normal: [{', '.join(map(repr, values))}], offset: {offset!r}}}\n"
    )
    plane = load_planes(path).planes["X"]
    direction = np.array(values) / max(map(abs, values))
    length = np.linalg.norm(direction) * max(map(abs, values))
    np.testing.assert_allclose(plane.normal, direction / np.linalg.norm(direction), rtol=1e-15)
    assert plane.offset == pytest.approx(offset / length, rel=1e-12)


@pytest.mark.parametrize("name", ["a$\\frac$b", "$x^$", "50% _under_ \\n"])
def test_tex_like_names_are_drawn_literally(name, case_files, tmp_path, capsys):
    paths = copy_inputs(case_files, tmp_path)
    text = paths["robot.yaml"].read_text().replace("name: puma560-paper", f"name: '{name}'")
    paths["robot.yaml"].write_text(text)
    planes = paths["planes.yaml"].read_text().replace("  X:", f"  '{name}':")
    paths["planes.yaml"].write_text(planes)
    touches = paths["touches.csv"].read_text().replace("\nX,", f'\n"{name}",')
    paths["touches.csv"].write_text(touches)
    code, out, err, _, _ = run_cli(
        [
            "calibrate",
            paths["robot.yaml"],
            paths["touches.csv"],
            "--planes",
            paths["planes.yaml"],
            "--report",
            tmp_path / "report",
            "--folds",
            "0",
        ],
        capsys,
    )
    assert code == 0, err
    assert sorted(os.listdir(tmp_path / "report")) == ["errors.png", "report.md", "residuals.png"]
    assert name in (tmp_path / "report" / "report.md").read_text()


@pytest.mark.parametrize("role", INPUTS)
def test_output_onto_an_input_is_refused(role, case_files, tmp_path, capsys):
    paths = copy_inputs(case_files, tmp_path)
    before = paths[role].read_bytes()
    code, _, err, seen, work = run_cli(
        [
            "calibrate",
            paths["robot.yaml"],
            paths["touches.csv"],
            "--planes",
            paths["planes.yaml"],
            "-o",
            tmp_path / "." / role,
        ],
        capsys,
    )
    assert_refused(code, err, seen, work, "calibrate", ["--output", "overwrite the input"])
    assert paths[role].read_bytes() == before


def test_predict_output_onto_its_joints_or_an_empty_name_is_refused(case_files, tmp_path, capsys):
    joints = tmp_path / "joints.csv"
    shutil.copy(case_files["test_joints.csv"], joints)
    before = joints.read_bytes()
    for output, expected in ((joints, "overwrite the input"), ("", "is empty")):
        code, out, err, seen, work = run_cli(
            ["predict", case_files["robot.yaml"], joints, "-o", output], capsys
        )
        assert_refused(code, err, seen, work, "predict", ["--output", expected])
        assert out == "" and joints.read_bytes() == before
    code, _, err, seen, work = run_cli(
        [
            "calibrate",
            case_files["robot.yaml"],
            case_files["touches.csv"],
            "--planes",
            case_files["planes.yaml"],
            "--report",
            "",
        ],
        capsys,
    )
    assert_refused(code, err, seen, work, "calibrate", ["--report", "is empty"])


def test_predict_into_an_unwritable_place_or_a_full_disk_is_one_line(
    case_files, tmp_path, capsys, monkeypatch
):
    """Refused after exactly the work of printing the tips to stdout."""
    predict = ["predict", case_files["robot.yaml"], case_files["test_joints.csv"]]
    code, out, err, _, printed = run_cli(predict, capsys)
    assert code == 0 and out.startswith("x_mm,y_mm,z_mm\n") and printed["kinematics passes"], err
    (tmp_path / "a_file").write_text("")
    code, _, err, seen, work = run_cli([*predict, "-o", tmp_path / "a_file" / "tips.csv"], capsys)
    # a path below a file is refused before any work, as every output path is checked first
    assert_refused(code, err, seen, work, "predict", ["--output", "is not a directory"])

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    code, _, err, seen, work = run_cli([*predict, "-o", tmp_path / "tips.csv"], capsys)
    expected = ["tips.csv", "No space left on device"]
    assert_refused(code, err, seen, work, "predict", expected, printed)
    assert work == printed
    assert sorted(os.listdir(tmp_path)) == ["a_file"]


def test_a_failed_report_or_output_leaves_no_report(
    case_files, tmp_path, tmp_path_factory, capsys, monkeypatch
):
    """A full disk while a figure is saved, or an -o that cannot be written after the report,
    leaves no report (and an earlier one as it was); the first fails after all the work of a run
    that writes both, the second part-way through it."""
    from matplotlib.figure import Figure

    inputs = ["calibrate", case_files["robot.yaml"], case_files["touches.csv"]]
    inputs += ["--planes", case_files["planes.yaml"], "--folds", "0"]
    written = tmp_path_factory.mktemp("written")
    code, _, err, _, wrote = run_cli(
        [*inputs, "--report", written / "report", "-o", written / "out.yaml"], capsys
    )
    assert code == 0 and wrote["solves"] and wrote["kinematics passes"], err
    assert sorted(os.listdir(written)) == ["out.yaml", "report"]
    args = [*inputs, "--report", tmp_path / "report"]
    (tmp_path / "a_file").write_text("")
    code, _, err, seen, work = run_cli([*args, "-o", tmp_path / "a_file" / "out.yaml"], capsys)
    assert_refused(code, err, seen, work, "calibrate", ["--output", "is not a directory"])
    assert sorted(os.listdir(tmp_path)) == ["a_file"]

    def denied(path, text):  # a place the checks cannot foresee refusing the robot file's write
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(path))

    with monkeypatch.context() as patch:
        patch.setattr("planecal.models.robots.write_atomically", denied)
        code, _, err, seen, work = run_cli([*args, "-o", tmp_path / "out.yaml"], capsys)
    assert_refused(code, err, seen, work, "calibrate", ["--output", "cannot write"], wrote)
    assert work == wrote
    assert sorted(os.listdir(tmp_path)) == ["a_file"]

    def full_disk(self, path, **kwargs):
        open(path, "wb").close()  # the 0-byte PNG a full disk leaves
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(Figure, "savefig", full_disk)
    (tmp_path / "report").mkdir()
    (tmp_path / "report" / "report.md").write_text("earlier\n")
    code, _, err, seen, work = run_cli([*args, "-o", tmp_path / "out.yaml"], capsys)
    assert_refused(
        code, err, seen, work, "calibrate", ["--report", "No space left on device"], wrote
    )
    assert work["solves"] == wrote["solves"]  # the whole fit, then a figure's save failed
    assert sorted(os.listdir(tmp_path)) == ["a_file", "report"]
    assert os.listdir(tmp_path / "report") == ["report.md"]


def test_atomic_writes_keep_the_mode_follow_symlinks_and_leave_the_umask(tmp_path, monkeypatch):
    target = tmp_path / "private.yaml"
    target.write_text("old\n")
    target.chmod(0o600)
    link = tmp_path / "link.yaml"
    link.symlink_to(target)
    monkeypatch.setattr(
        os, "umask", lambda mask: pytest.fail("write_atomically changed the process umask")
    )
    write_atomically(link, "new\n")
    assert link.is_symlink() and target.read_text() == "new\n"
    assert stat.S_IMODE(target.stat().st_mode) == 0o600
    write_atomically(tmp_path / "fresh.yaml", "x\n")
    monkeypatch.undo()
    umask = os.umask(0o022)
    os.umask(umask)
    assert stat.S_IMODE((tmp_path / "fresh.yaml").stat().st_mode) == 0o666 & ~umask
    assert sorted(os.listdir(tmp_path)) == ["fresh.yaml", "link.yaml", "private.yaml"]


def test_output_piped_into_head_ends_quietly(case_files, tmp_path):
    joints = tmp_path / "joints.csv"
    rows = case_files["test_joints.csv"].read_text().splitlines()
    joints.write_text(
        "\n".join(rows[:1] + rows[1:] * (20_000 // len(rows))) + "\n"
    )  # far more than a pipe holds
    command = (
        f"{sys.executable} -m planecal.cli predict {case_files['robot.yaml']} {joints} | head -n 2"
    )
    run = subprocess.run(["bash", "-c", command], capture_output=True, text=True, timeout=120)
    assert run.stdout.splitlines()[0] == "x_mm,y_mm,z_mm" and len(run.stdout.splitlines()) == 2
    assert run.stderr == ""


CONFIG_PLANES = "".join(
    f'[[planes]]\nlabel = "{k}"\nnormal = {n}\noffset = 1.0\n'
    for k, n in (("X", "[1e300, 1e300, 0]"), ("Y", "[0, 1, 0]"), ("Z", "[0, 0, 1]"))
)
BAD_CONFIGS = {
    "not UTF-8": (b'name = "a\xff"\n[solvers.lm]\n', ["c.toml:1", "not UTF-8"]),
    "nested 5000 deep": (
        b"x = " + b"[" * 5000 + b"]" * 5000 + b"\n",
        ["c.toml", "nested too deeply"],
    ),
    "seeds of 500 digits": (
        b"seeds = 1" + b"0" * 500 + b"\n[solvers.lm]\n",
        ["field 'seeds'", "between 1 and"],
    ),
    "integer of 5000 digits": (
        b"touches_per_plane = 1" + b"0" * 5000 + b"\n[solvers.lm]\n",
        ["4300 digits"],
    ),
    "seeds beyond any run": (
        b"seeds = 100000000000\n[solvers.lm]\n",
        ["field 'seeds'", "between 1 and 100000"],
    ),
    "name a list": (b"name = [1]\n[solvers.lm]\n", ["field 'name'"]),
    "name of 100000 characters": (
        b'name = "' + b"x" * 100_000 + b'"\n[solvers.lm]\n',
        ["field 'name'", "at most 200"],
    ),
    "length near 1e308": (
        b"length_error = 1e308\n[solvers.lm]\n",
        ["field 'length_error'", "magnitude"],
    ),
}


@pytest.mark.parametrize("name", BAD_CONFIGS)
def test_bad_config_is_one_line_and_creates_nothing(name, tmp_path, capsys, monkeypatch):
    data, expected = BAD_CONFIGS[name]
    (tmp_path / "c.toml").write_bytes(data)
    monkeypatch.chdir(tmp_path)
    code, _, err, seen, work = run_cli(["run", tmp_path / "c.toml", "--no-progress"], capsys)
    assert_refused(code, err, seen, work, "run", expected)
    assert os.listdir(tmp_path) == ["c.toml"]


def test_a_config_normal_of_any_magnitude_is_its_direction(tmp_path):
    from planecal.experiments.config import load_config

    (tmp_path / "c.toml").write_text(CONFIG_PLANES + "[solvers.lm]\n")
    plane = load_config(tmp_path / "c.toml").settings[0].planes[0]
    np.testing.assert_allclose(plane.normal, [0.5**0.5, 0.5**0.5, 0.0], rtol=1e-15)
    assert plane.offset == pytest.approx(1.0 / (2**0.5 * 1e300), rel=1e-12)
