"""Fuzzing import-urdf and export (hypothesis, derandomised so every run tries the same cases):
any value in any attribute of a URDF, elements removed or repeated, links rewired, any bytes
spliced in.  The contract, through the command line: exit 0 or 2; on 2 one stderr line that
starts with the command's name, nothing written and the inputs untouched; on 0 a robot file
with finite numbers, or a URDF that parses again."""

from __future__ import annotations

import contextlib
import copy
import io
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from lxml import etree

from planecal import cli
from planecal.models.robots import load_robot, save_robot
from planecal.models.urdf import chain_to_robot, read_chain, read_urdf

DATA = Path(__file__).resolve().parent / "data"
URDF = (DATA / "ur_like.urdf").read_bytes()
FUZZ = settings(
    max_examples=120,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)
MAX_MESSAGE = 2500
ATTRIBUTES = ("xyz", "rpy", "lower", "upper", "link", "name", "type")
HOSTILE = st.sampled_from(
    [
        "nan",
        "inf",
        "-inf",
        "1e400",
        "1e300",
        "0 0 0",
        "0 0",
        "0 0 1 0",
        "nan 0 1",
        "0 0 inf",
        "",
        " ",
        "1_0",
        "0x10",
        "&amp;",
        "world",
        "tool0",
        "shoulder_link",
        "fixed",
        "floating",
        "continuous",
        "prismatic",
        "3 -3",
    ]
) | st.text(max_size=12)


def elements_with(root, attribute: str):
    return [e for e in root.iter() if isinstance(e.tag, str) and e.get(attribute) is not None]


@st.composite
def urdfs(draw) -> bytes:
    """The UR-like URDF with one to three attribute values, elements or bytes changed."""
    choice = draw(st.sampled_from(["attribute", "element", "splice", "truncate"]))
    if choice == "splice":
        at, cut = draw(st.integers(0, len(URDF))), draw(st.integers(0, 16))
        return URDF[:at] + draw(st.binary(max_size=16)) + URDF[at + cut :]
    if choice == "truncate":
        return URDF[: draw(st.integers(0, len(URDF) - 1))]
    root = etree.fromstring(URDF)
    for _ in range(draw(st.integers(1, 3))):
        if choice == "attribute":
            attribute = draw(st.sampled_from([a for a in ATTRIBUTES if elements_with(root, a)]))
            element = draw(st.sampled_from(elements_with(root, attribute)))
            value = draw(HOSTILE)
            element.set(attribute, "".join(c for c in value if c.isprintable()))
        else:
            parents = [e for e in [root, *root.findall("joint")] if len(e)]
            parent = draw(st.sampled_from(parents))
            child = draw(st.sampled_from(list(parent)))
            if draw(st.booleans()):
                parent.remove(child)
            else:
                child.addnext(copy.deepcopy(child))
    return etree.tostring(root.getroottree(), xml_declaration=True, encoding="utf-8")


def run(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


def assert_refused_or_done(code: int, err: str, command: str) -> None:
    assert code in (0, 2), err
    if code == 2:
        assert err.count("\n") == 1 and err.startswith(f"planecal {command}: error: "), err
        assert len(err) < MAX_MESSAGE


@pytest.mark.filterwarnings("error")
@FUZZ
@given(data=urdfs(), convention=st.sampled_from(["dh", "mdh"]))
def test_import_urdf_command(data, convention):
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        urdf, out = folder / "robot.urdf", folder / "robot.yaml"
        urdf.write_bytes(data)
        base = ["import-urdf", urdf, "--base", "world", "--tip", "tool0"]
        code, _, err = run([*base, "--convention", convention, "-o", out])
        assert_refused_or_done(code, err, "import-urdf")
        assert urdf.read_bytes() == data
        if code == 2:
            assert sorted(p.name for p in folder.iterdir()) == ["robot.urdf"]
        else:
            robot = load_robot(out)
            assert np.isfinite(robot.parameters).all() and ".nan" not in out.read_text()


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    """A robot file imported from the UR-like URDF with every parameter moved a little."""
    folder = tmp_path_factory.mktemp("calibrated")
    urdf = folder / "ur_like.urdf"
    urdf.write_bytes(URDF)
    nominal = chain_to_robot(read_chain(urdf, "world", "tool0"), probe=(0.0, 0.0, 0.05))
    rng = np.random.default_rng(7)
    scale = np.where(nominal.is_length, 0.5, 0.002)
    robot = nominal.with_parameters(nominal.parameters + rng.normal(0, 1, scale.size) * scale)
    save_robot(robot, folder / "cal.yaml")
    return (folder / "cal.yaml").read_bytes()


@pytest.mark.filterwarnings("error")
@settings(FUZZ, max_examples=60)
@given(data=urdfs(), form=st.sampled_from(["urdf", "json", "ur"]))
def test_export_command(calibrated, data, form):
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        cal, urdf, out = folder / "cal.yaml", folder / "robot.urdf", folder / "out"
        cal.write_bytes(calibrated)
        urdf.write_bytes(data)
        code, _, err = run(["export", cal, "--urdf", urdf, "--format", form, "-o", out])
        assert_refused_or_done(code, err, "export")
        assert urdf.read_bytes() == data and cal.read_bytes() == calibrated
        expected = ["cal.yaml", "robot.urdf"] + (["out"] if code == 0 else [])
        assert sorted(p.name for p in folder.iterdir()) == sorted(expected)
        if code == 0 and form == "urdf":
            read_urdf(out)


def test_the_urdf_fuzzed_is_valid(calibrated, tmp_path):
    """The fuzzing starts from a URDF that imports and a calibration that exports into it, so
    it probes the line between written and refused."""
    urdf = tmp_path / "robot.urdf"
    urdf.write_bytes(URDF)
    robot = tmp_path / "robot.yaml"
    assert run(["import-urdf", urdf, "--base", "world", "--tip", "tool0", "-o", robot])[0] == 0
    (tmp_path / "cal.yaml").write_bytes(calibrated)
    out = tmp_path / "out.urdf"
    assert run(["export", tmp_path / "cal.yaml", "--urdf", urdf, "-o", out])[0] == 0
    assert read_urdf(out).joints.keys() >= read_urdf(urdf).joints.keys()
