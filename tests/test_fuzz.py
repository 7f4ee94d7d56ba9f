"""Fuzzing the loaders and the command line (hypothesis, derandomised so every run tries the same
cases): any value in any field of robot.yaml / planes.yaml, any bytes spliced into any file, any
touches.csv cell.  The contract: a file is loaded or refused with one InputError line of bounded
length; ``planecal predict`` exits 0 or 2, and on 2 prints one stderr line and writes nothing."""

from __future__ import annotations

import contextlib
import io
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planecal import cli
from planecal.models.data import load_planes, load_touches
from planecal.models.errors import InputError
from planecal.models.robots import load_robot

ROBOT = {
    "name": "r",
    "convention": "dh",
    "length_unit": "mm",
    "angle_unit": "rad",
    "links": [
        {"a": 100.0, "d": 50.0, "alpha": 1.5707963267948966, "theta": 0.0, "limits": [-3.0, 3.0]},
        {"a": 200.0, "d": 0.0, "alpha": 0.0, "theta": 0.1, "limits": [-3.0, 3.0]},
    ],
    "tool": {"x": 0.0, "y": 0.0, "z": 10.0},
}
PLANES = {
    "planes": {
        "X": {"normal": [1.0, 0.0, 0.0]},
        "Z": {"normal": [0.0, 0.0, 1.0], "offset": 5.0},
        "T": {},
    },
    "gauges": [{"planes": ["Z", "T"], "distance": 20.0}],
}
TOUCHES = "plane,q1,q2\n" + "".join(
    f"{p},{0.1 * k},{-0.2 * k}\n" for p in "XZT" for k in range(1, 4)
)
FUZZ = settings(
    max_examples=120,
    deadline=None,  # no wall-time assertion: a slow machine must not fail a correct loader
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)
MAX_MESSAGE = 2500

scalars = (
    st.none()
    | st.booleans()
    | st.integers()
    | st.integers(min_value=10**300, max_value=10**400)
    | st.floats()
    | st.text(max_size=12)
    | st.sampled_from(["$\\frac$", "1e999", "*x", "&", ".nan", "mm"])
)
values = st.recursive(
    scalars,
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=8,
)


def paths_of(node, prefix=()):
    """Every key path into a nested dict/list document."""
    yield prefix
    items = (
        node.items()
        if isinstance(node, dict)
        else enumerate(node)
        if isinstance(node, list)
        else ()
    )
    for key, child in items:
        yield from paths_of(child, (*prefix, key))


def copied(node):
    """A deep copy of a YAML document, its mappings' keys in order as ``yaml.safe_dump`` writes
    them (sorted), as a dump and reload of it would give, without the YAML round trip's cost."""
    if isinstance(node, dict):
        return {key: copied(node[key]) for key in sorted(node)}
    if isinstance(node, list):
        return [copied(item) for item in node]
    return node


def set_at(document, path, value):
    if not path:
        return value
    out = copied(document)
    node = out
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return out


@st.composite
def mutated(draw, document):
    """A YAML text: ``document`` with one to three
    fields set to any value, or any bytes spliced in."""
    if draw(st.booleans()):
        for _ in range(draw(st.integers(1, 3))):
            path = draw(st.sampled_from(list(paths_of(document))[1:]))
            document = set_at(document, path, draw(values))
        return yaml.safe_dump(document).encode()
    return splice(draw, yaml.safe_dump(document).encode())


def splice(draw, data: bytes) -> bytes:
    at = draw(st.integers(0, len(data)))
    cut = draw(st.integers(0, 8))
    return data[:at] + draw(st.binary(max_size=12)) + data[at + cut :]


def assert_loads_or_refuses(name: str, data: bytes, load) -> None:
    """``load(path)`` of ``data`` written as ``name``
    returns, or raises one bounded InputError line."""
    with tempfile.TemporaryDirectory() as folder, warnings.catch_warnings():
        warnings.simplefilter("error")  # a warning on the way is a failure too
        path = Path(folder) / name
        path.write_bytes(data)
        try:
            load(path)
        except InputError as exc:
            assert "\n" not in str(exc) and len(str(exc)) < MAX_MESSAGE


@FUZZ
@given(text=mutated(ROBOT))
def test_robot_loader(text):
    assert_loads_or_refuses("robot.yaml", text, load_robot)


@FUZZ
@given(text=mutated(PLANES))
def test_planes_loader(text):
    assert_loads_or_refuses("planes.yaml", text, load_planes)


@st.composite
def touches_files(draw):
    data = TOUCHES.encode()
    if draw(st.booleans()):
        return splice(draw, data)
    lines = TOUCHES.splitlines()
    row = draw(st.integers(0, len(lines) - 1))
    cells = lines[row].split(",")
    cells[draw(st.integers(0, len(cells) - 1))] = draw(
        st.text(max_size=30)
        | st.sampled_from(["nan", "-inf", "1e308", "1" * 400, '"', "a,b", "\r"])
    )
    lines[row] = ",".join(cells)
    return ("\n".join(lines) + "\n").encode()


@FUZZ
@given(data=touches_files())
def test_touches_loader(data):
    planes = load_planes_text(yaml.safe_dump(PLANES))
    assert_loads_or_refuses(
        "touches.csv", data, lambda path: load_touches(path, n_joints=2, planes=planes)
    )


def load_planes_text(text: str):
    with tempfile.TemporaryDirectory() as folder:
        (Path(folder) / "planes.yaml").write_text(text)
        return load_planes(Path(folder) / "planes.yaml")


@pytest.mark.filterwarnings("error")
@settings(FUZZ, max_examples=60)
@given(robot=mutated(ROBOT), joints=touches_files())
def test_predict_command(robot, joints):
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        (folder / "robot.yaml").write_bytes(robot)
        (folder / "joints.csv").write_bytes(joints)
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = cli.main(
                [
                    "predict",
                    str(folder / "robot.yaml"),
                    str(folder / "joints.csv"),
                    "-o",
                    str(folder / "tips.csv"),
                ]
            )
        assert code in (0, 2)
        if code == 2:
            assert err.getvalue().count("\n") == 1 and err.getvalue().startswith(
                "planecal predict: error: "
            )
            assert len(err.getvalue()) < MAX_MESSAGE and not (folder / "tips.csv").exists()
        assert sorted(p.name for p in folder.iterdir()) == sorted(
            ["robot.yaml", "joints.csv"] + (["tips.csv"] if code == 0 else [])
        )


CONFIG = b"""name = "fuzz"
touches_per_plane = 8
seeds = 2
[[planes]]
label = "X"
normal = [1, 0, 0]
offset = 500.0
[[planes]]
label = "Z"
normal = [0, 0, 1]
offset = 0.0
[[planes]]
label = "Y"
normal = [0, 1, 0]
offset = 500.0
[solvers.lm]
[sweep]
"noise.encoder" = [0.0, 1e-5]
"""


@settings(FUZZ, max_examples=60)
@given(
    text=st.text(max_size=300),
    failed=st.lists(st.text(max_size=80), min_size=1, max_size=3),
    lengths=st.lists(st.floats(-1e6, 1e6), min_size=2, max_size=2),
)
def test_written_robot_files_read_back_as_written(text, failed, lengths):
    """Whatever text a provenance or a failed check carries (quotes, control characters, long
    lines the emitter folds) and whatever lengths: the file ``save_robot`` writes (libyaml's
    emitter) reads back to the same values, and links stay one flow line each."""
    from planecal.models.robots import save_robot
    from planecal.models.yamlio import read_yaml

    document = copied(ROBOT)
    document["links"][0]["a"], document["links"][1]["d"] = lengths
    with tempfile.TemporaryDirectory() as folder:
        (Path(folder) / "given.yaml").write_text(yaml.safe_dump(document))
        robot = load_robot(Path(folder) / "given.yaml")
    provenance = {"command": text, "inputs": {"touches.csv": text[::-1]}}
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "robot.yaml"
        save_robot(robot, path, plausibility=failed, provenance=provenance)
        lines = path.read_text().splitlines()
        back, reloaded = read_yaml(path), load_robot(path)
    assert sum(line.startswith("- {a: ") for line in lines) == robot.n_joints
    assert back["provenance"]["command"] == text
    assert back["provenance"]["inputs"]["touches.csv"] == text[::-1]
    assert back["plausibility"]["failed"] == failed
    assert (back["links"][0]["a"], back["links"][1]["d"]) == tuple(lengths)
    np.testing.assert_array_equal(reloaded.parameters, robot.parameters)


@FUZZ
@given(data=st.data())
def test_config_loader(data):
    from planecal.experiments.config import load_config

    assert_loads_or_refuses("config.toml", splice(data.draw, CONFIG), load_config)


def test_the_files_fuzzed_are_valid(tmp_path):
    """The fuzzing starts from valid files, so it probes the line between loaded and refused."""
    from planecal.experiments.config import load_config

    (tmp_path / "config.toml").write_bytes(CONFIG)
    assert len(load_config(tmp_path / "config.toml").settings) == 2
    (tmp_path / "robot.yaml").write_text(yaml.safe_dump(ROBOT))
    assert load_robot(tmp_path / "robot.yaml").n_joints == 2
    (tmp_path / "touches.csv").write_text(TOUCHES)
    assert (
        len(
            load_touches(
                tmp_path / "touches.csv",
                n_joints=2,
                planes=load_planes_text(yaml.safe_dump(PLANES)),
            )
        )
        == 9
    )
