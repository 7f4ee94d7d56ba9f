"""Errors in the library's terms: the public API called with bad arguments raises a PlanecalError
whose message names the parameter (``noise``, ``free``, ``solver``) and no command-line flag; the
command line names the flags instead, from the one table of :func:`planecal.cli.flags_of`."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import numpy as np
import pytest
from urdf_cases import arm_6r

import planecal
from planecal import cli
from planecal.calibration.flow import ImplausibleResultError
from planecal.experiments.engines import dask_security
from planecal.experiments.runner import run_experiment
from planecal.models.corrections import corrections, ur_calibration
from planecal.models.data import Gauge, PlaneSet, PlaneSpec
from planecal.models.design import plan_touches
from planecal.models.errors import PlanecalError
from planecal.models.noise import NoiseModel
from planecal.models.simulate import paper_spec, simulate
from planecal.models.urdf import read_chain
from planecal.solvers import SolverError, UnknownSolverError, get_solver

ROOT = Path(__file__).resolve().parents[1]
FLAG = re.compile(r"(?<![\w-])--[a-z]")
NOISE = NoiseModel(encoder=1e-5, retract_step=0.1)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """A small PUMA calibration (gauge, 12 touches a plane) as the user's three files, loaded."""
    ds = simulate(paper_spec(gauge=True, encoder_noise=1e-5, touches_per_plane=12, seed=3))
    paths = ds.write(tmp_path_factory.mktemp("api_errors"))
    robot = planecal.load_robot(paths["robot.yaml"])
    planes = planecal.load_planes(paths["planes.yaml"])
    return robot, planes, planecal.load_touches(paths["touches.csv"], robot, planes), paths


def placed_planes() -> PlaneSet:
    planes = {"X": ([1, 0, 0], 500.0), "Y": ([0, 1, 0], 500.0), "Z": ([0, 0, 1], 0.0)}
    planes["Z2"] = ([0, 0, 1], 200.0)
    return PlaneSet(
        {k: PlaneSpec(k, np.array(n, float), c) for k, (n, c) in planes.items()},
        [Gauge("Z", "Z2", 200.0)],
    )


def calibrate(**options):
    return lambda robot, planes, touches, tmp: planecal.calibrate(robot, planes, touches, **options)


_REFUSALS: dict[str, PlanecalError] = {}


def refused_calibrate(**options):
    """``calibrate(**options)``, for inputs it refuses: the fit runs once per inputs (the same
    objects, the module's fixture) and later calls raise the same refusal again; a refused fit
    is the slow path, its cause diagnosed by refits, and two tests check this one.  A fit that
    is not refused returns its calibration."""

    def call(robot, planes, touches, tmp):
        key = repr((id(robot), id(planes), id(touches), sorted(options.items())))
        if key in _REFUSALS:
            raise _REFUSALS[key]
        try:
            return planecal.calibrate(robot, planes, touches, **options)
        except PlanecalError as refusal:
            _REFUSALS[key] = refusal
            raise

    return call


def simulate_planes(**options):
    """``planecal.simulate`` of the placed planes (their true normals and offsets) with
    ``options``."""
    return lambda robot, *_: planecal.simulate(robot, placed_planes(), **options)


def plan(touches=30, **options):
    return lambda robot, *_: planecal.plan(robot, placed_planes(), touches, **options)


def identifiability(**options):
    return lambda robot, planes, touches, tmp: planecal.identifiability(
        robot, planes, touches, **options
    )


def written(name: str, text: str, load):
    """``load`` of a file ``name`` holding ``text``, written in the test's directory."""

    def call(robot, planes, touches, tmp):
        (tmp / name).write_text(text)
        return load(tmp / name, robot, planes)

    return call


def experiment(config: str):
    """``run_experiment`` of the TOML text ``config``, written as bad.toml."""

    def call(robot, planes, touches, tmp):
        (tmp / "bad.toml").write_text(config)
        return run_experiment(tmp / "bad.toml", tmp / "runs", progress=False)

    return call


def urdf_file(tmp) -> Path:
    path = tmp / "arm.urdf"
    path.write_text(arm_6r())
    return path


def retouched_tool(robot):
    """The robot with its tool moved."""
    moved = robot.parameters.copy()
    moved[robot.parameter_names.index("tool_x")] += 1.0
    return robot.with_parameters(moved)


# (a call of the public API with one bad argument, what its message must name)
BAD_CALLS = {
    "unknown solver": (calibrate(solver="newton9"), ["solver", "'newton9'"]),
    "unknown formulation": (calibrate(formulation="plane-fit"), ["formulation", "'plane-fit'"]),
    "iteration cap below 1": (calibrate(max_iterations=0), ["max_iterations"]),
    "prior and ridge": (calibrate(prior=True, ridge=1.0), ["prior=True", "ridge"]),
    "negative ridge": (calibrate(ridge=-1.0), ["ridge"]),
    "negative noise": (calibrate(noise=-1.0), ["noise"]),
    "noise with a noise model": (
        calibrate(noise=0.1, noise_model=NOISE),
        ["field 'noise'", "noise_model"],
    ),
    "noise of residuals that are not lengths": (
        calibrate(formulation="normal-consistency", prior=True, noise=0.1),
        ["field 'noise'", "formulation='point-to-plane'"],
    ),
    "unknown free parameter": (calibrate(free=["a1", "zz9"]), ["field 'free'", "zz9"]),
    "free parameter twice": (
        calibrate(free=["a2", "d3", "a2"]),
        ["field 'free'", "a2 named more than once"],
    ),
    "free not a set": (calibrate(free="bogus"), ["free", "'bogus'"]),
    "free not names": (calibrate(free=3), ["field 'free'", "got 3"]),
    "free empty": (calibrate(free=[]), ["field 'free'", "got []"]),
    "ridge not a number": (calibrate(ridge="big"), ["field 'ridge'", "'big'"]),
    "ridge of a held parameter": (calibrate(ridge={"zz9": 1.0}), ["field 'ridge'", "'zz9'"]),
    "ridge negative in a mapping": (calibrate(ridge={"a2": -1.0}), ["field 'ridge['a2']'"]),
    "prior not a bool": (calibrate(prior="yes"), ["field 'prior'", "'yes'"]),
    "noise not a number": (calibrate(noise="0.1"), ["field 'noise'", "'0.1'"]),
    "noise not finite": (calibrate(noise=float("nan")), ["field 'noise'", "nan"]),
    "accept_implausible not a bool": (
        calibrate(accept_implausible=1),
        ["field 'accept_implausible'"],
    ),
    "iteration cap not an integer": (calibrate(max_iterations=2.5), ["field 'max_iterations'"]),
    "simulate too few touches": (simulate_planes(touches=2), ["field 'touches'", "got 2"]),
    "simulate negative noise": (simulate_planes(noise=-1.0), ["field 'noise'"]),
    "simulate tell": (simulate_planes(tell="everything"), ["field 'tell'", "'everything'"]),
    "simulate errors": (simulate_planes(errors=(1.0,)), ["field 'errors'", "two numbers"]),
    "simulate negative error": (simulate_planes(errors=(-1.0, 0.01)), ["field 'errors'"]),
    "simulate seed": (simulate_planes(seed=-1), ["field 'seed'"]),
    "simulate untold planes": (
        lambda r, p, t, tmp: planecal.simulate(r, p),
        ["field 'planes'", "true normal and offset"],
    ),
    "plan no touches": (plan(0), ["field 'touches'", "got 0"]),
    "plan criterion": (plan(criterion="Q", candidates=100), ["field 'criterion'", "'Q'"]),
    "plan candidates": (plan(candidates=5), ["field 'candidates'", "5 candidates"]),
    "plan seed": (plan(seed=-2), ["field 'seed'"]),
    "plan untold planes": (
        lambda r, p, t, tmp: planecal.plan(r, p, 30, candidates=100),
        ["field 'planes.X'", "normal and (approximate) offset"],
    ),
    "identifiability formulation": (
        identifiability(formulation="plane-fit"),
        ["field 'formulation'", "'plane-fit'"],
    ),
    "identifiability noise": (identifiability(noise=-1.0), ["field 'noise'"]),
    "identifiability rank tolerance": (
        identifiability(rank_tolerance=2.0),
        ["field 'rank_tolerance'", "between 0 and 1"],
    ),
    "predict columns": (
        lambda r, *_: planecal.predict(r, np.zeros((2, 5))),
        ["field 'q'", "(2, 5)"],
    ),
    "predict not finite": (lambda r, *_: planecal.predict(r, [np.nan] * 6), ["field 'q'"]),
    "predict ragged": (lambda r, *_: planecal.predict(r, [[0.0] * 6, [0.0] * 5]), ["field 'q'"]),
    "predict words": (lambda r, *_: planecal.predict(r, ["a"] * 6), ["field 'q'"]),
    "malformed robot file": (
        written(
            "robot.yaml",
            "name: r\nlinks: [{a: 1, d: x, alpha: 0, theta: 0}]\n",
            lambda path, *_: planecal.load_robot(path),
        ),
        ["robot.yaml:2", "field 'links[0].d'", "'x'"],
    ),
    "robot file not a mapping": (
        written("robot.yaml", "- 1\n", lambda path, *_: planecal.load_robot(path)),
        ["robot.yaml:1", "mapping"],
    ),
    "zero plane normal": (
        written(
            "planes.yaml",
            "planes:\n  X: {normal: [0, 0, 0]}\n",
            lambda path, *_: planecal.load_planes(path),
        ),
        ["planes.yaml:2", "field 'planes.X.normal'", "not all zero"],
    ),
    "unknown planes key": (
        written(
            "planes.yaml",
            "planes:\n  X: {normal: [1, 0, 0], ofset: 3}\n",
            lambda path, *_: planecal.load_planes(path),
        ),
        ["planes.yaml", "ofset"],
    ),
    "touch reading not a number": (
        written(
            "touches.csv",
            "plane,q1,q2,q3,q4,q5,q6\nX,1,2,3,4,5,abc\n",
            lambda path, robot, _: planecal.load_touches(path, robot),
        ),
        ["touches.csv:2", "field 'q6'", "'abc'"],
    ),
    "touches on an unknown plane": (
        written(
            "touches.csv",
            "plane,q1,q2,q3,q4,q5,q6\n" + "W,1,2,3,4,5,6\n" * 3,
            lambda path, robot, planes: planecal.load_touches(path, robot, planes),
        ),
        ["touches.csv:2", "'W'"],
    ),
    "missing touches file": (
        lambda r, p, t, tmp: planecal.load_touches(tmp / "none.csv", r),
        ["none.csv", "cannot read"],
    ),
    "experiment seeds": (
        experiment('name = "x"\nrobot = "puma560-paper"\nseeds = "many"\n[solvers.lm]\n'),
        ["bad.toml", "field 'seeds'", "'many'"],
    ),
    "experiment unknown key": (
        experiment('name = "x"\nrobot = "puma560-paper"\nseeds = 2\nsede = 1\n[solvers.lm]\n'),
        ["bad.toml", "field 'sede'", "unknown key"],
    ),
    "experiment unknown solver": (
        experiment('name = "x"\nrobot = "puma560-paper"\nseeds = 2\n[solvers.newton9]\n'),
        ["bad.toml", "field 'solvers.newton9'", "'newton9'"],
    ),
    "experiment not TOML": (experiment('name = "x\n'), ["bad.toml", "not valid TOML"]),
    "experiment unknown config": (
        lambda *_: run_experiment("no-such-config", progress=False),
        ["no-such-config", "shipped"],
    ),
    "iteration cap reached": (
        calibrate(max_iterations=1, free="identifiable"),
        ["raise it with `max_iterations`", "`max_iterations=4`"],
    ),
    "touch noise declared too low": (
        refused_calibrate(noise=1e-4),
        ["declared with `noise`", "accept_implausible=True"],
    ),
    "unknown built-in robot": (
        lambda *_: planecal.load_robot("no-such-robot"),
        ["no-such-robot", "built-in"],
    ),
    "missing planes file": (
        lambda r, p, t, tmp: planecal.load_planes(tmp / "no.yaml"),
        ["no.yaml"],
    ),
    "touches of another robot": (
        lambda r, p, t, tmp: planecal.load_touches(t.source, planecal.load_robot("planar3"), p),
        ["touches.csv"],
    ),
    "build_problem free": (
        lambda r, p, t, tmp: planecal.build_problem(r, p, t, free="bogus"),
        ["field 'free'"],
    ),
    "build_problem formulation": (
        lambda r, p, t, tmp: planecal.build_problem(r, p, t, formulation="plane-fit"),
        ["field 'formulation'"],
    ),
    "get_solver name": (lambda *_: get_solver("newton9"), ["solver 'newton9'"]),
    "get_solver option": (lambda *_: get_solver("lm", bogus=1), ["bogus"]),
    "get_solver option value": (
        lambda *_: get_solver("lm", max_iterations=0),
        ["field 'lm.max_iterations'"],
    ),
    "negative encoder noise": (lambda *_: NoiseModel(encoder=-1.0), ["field 'encoder'"]),
    "negative probe step": (lambda *_: NoiseModel(retract_step=-0.1), ["field 'retract_step'"]),
    "noise model of zeros": (
        lambda *_: NoiseModel(),
        ["`encoder`", "`retract_step`", "`repeatability`"],
    ),
    "plan_touches too few touches": (
        lambda r, p, t, tmp: plan_touches(r, placed_planes(), 10, NOISE, candidates=100),
        ["field 'count'"],
    ),
    "plan_touches criterion": (
        lambda r, p, t, tmp: plan_touches(r, placed_planes(), 20, NOISE, criterion="Z"),
        ["field 'criterion'", "'Z'"],
    ),
    "plan_touches candidates": (
        lambda r, p, t, tmp: plan_touches(r, placed_planes(), 20, NOISE, candidates=10),
        ["field 'candidates'"],
    ),
    "corrections of another model": (
        lambda r, p, t, tmp: corrections(r, planecal.load_robot("ur5")),
        ["field 'nominal'"],
    ),
    "UR corrections of a modified-DH robot": (
        lambda r, p, t, tmp: ur_calibration(
            planecal.load_robot("puma560-craig"),
            retouched_tool(planecal.load_robot("puma560-craig")),
        ),
        ["field 'calibrated'", "this robot is mdh", "convention 'dh'"],
    ),
    "URDF base link": (
        lambda r, p, t, tmp: read_chain(urdf_file(tmp), "no_link", "tool"),
        ["field 'base_link'", "'no_link'"],
    ),
    "URDF base is tip": (
        lambda r, p, t, tmp: read_chain(urdf_file(tmp), "base_link", "base_link"),
        ["`base_link` and `tip_link`"],
    ),
    "tls scheduler without files": (
        lambda *_: dask_security("tls://host:8786", None, None, None),
        ["field 'scheduler'", "`ca_file`", "`cert`"],
    ),
    "tls files for a tcp scheduler": (
        lambda r, p, t, tmp: dask_security("tcp://host:8786", str(t.source), None, None),
        ["field 'scheduler'", "`ca_file`"],
    ),
    "experiment out empty": (
        lambda *_: run_experiment("efficiency", "", progress=False),
        ["field 'out'"],
    ),
    "experiment jobs": (lambda *_: run_experiment("efficiency", jobs=0), ["field 'jobs'"]),
    "experiment device": (
        lambda r, p, t, tmp: run_experiment("efficiency", tmp / "runs", device="gpu"),
        ["field 'device'", "`device`"],
    ),
}


@pytest.mark.parametrize("name", BAD_CALLS)
def test_a_bad_argument_is_named_in_the_librarys_terms(name, inputs, tmp_path):
    call, named = BAD_CALLS[name]
    robot, planes, touches, _ = inputs
    with pytest.raises(PlanecalError) as raised:
        call(robot, planes, touches, tmp_path)
    message = str(raised.value)
    assert not FLAG.search(message), message
    for text in named:
        assert text in message, message


@pytest.fixture(scope="module")
def calibration(inputs):
    """The small calibration, knowing its input files (the outputs are checked against them)."""
    robot, planes, touches, paths = inputs
    files = {"robot": "robot.yaml", "touches": "touches.csv", "planes": "planes.yaml"}
    sources = {role: str(paths[name]) for role, name in files.items()}
    return planecal.calibrate(robot, planes, touches, sources=sources)


def a_file(tmp: Path) -> Path:
    (tmp / "taken").write_text("")
    return tmp / "taken"


# (a bad call of a Calibration's method, what its message must name)
BAD_METHOD_CALLS = {
    "findings folds": (lambda c, tmp: c.findings(folds=1), ["field 'folds'", "got 1"]),
    "summary folds": (lambda c, tmp: c.summary(folds=-2), ["field 'folds'", "got -2"]),
    "to_dict folds": (lambda c, tmp: c.to_dict(folds=True), ["field 'folds'", "got True"]),
    "save folds": (lambda c, tmp: c.save(tmp / "out.yaml", folds=1), ["field 'folds'"]),
    "report into a file": (
        lambda c, tmp: c.report(a_file(tmp)),
        ["field 'directory'", "is not a directory"],
    ),
    "report to no path": (lambda c, tmp: c.report(" "), ["field 'directory'", "is empty"]),
    "save onto an input": (
        lambda c, tmp: c.save(c.sources["touches"]),
        ["field 'path'", "is the touches file", "overwrite the input"],
    ),
    "save onto a directory": (lambda c, tmp: c.save(tmp), ["field 'path'", "is a directory"]),
    "report below a file": (
        lambda c, tmp: c.report(a_file(tmp) / "sub"),
        ["field 'directory'", "is not a directory"],
    ),
    "save below a file": (
        lambda c, tmp: c.save(a_file(tmp) / "sub" / "r.yaml"),
        ["field 'path'", "is not a directory"],
    ),
}


@pytest.mark.parametrize("name", BAD_METHOD_CALLS)
def test_a_calibrations_outputs_refuse_in_the_librarys_terms(name, calibration, tmp_path):
    call, named = BAD_METHOD_CALLS[name]
    with pytest.raises(PlanecalError) as raised:
        call(calibration, tmp_path)
    message = str(raised.value)
    assert not FLAG.search(message), message
    for text in named:
        assert text in message, message
    assert not (tmp_path / "out.yaml").exists()


# (a call given the wrong kind of object, the parameter its TypeError names)
MISUSED = {
    "calibrate a robot file's name": (
        lambda r, p, t: planecal.calibrate("robot.yaml", p, t),
        "robot must be a Robot, got str",
    ),
    "calibrate planes not loaded": (
        lambda r, p, t: planecal.calibrate(r, "planes.yaml", t),
        "planes must be a PlaneSet, got str",
    ),
    "calibrate touches as an array": (
        lambda r, p, t: planecal.calibrate(r, p, t.q),
        "touches must be a TouchSet, got ndarray",
    ),
    "calibrate a noise level as the noise model": (
        lambda r, p, t: planecal.calibrate(r, p, t, noise_model=0.1),
        "noise_model must be a NoiseModel or None, got float",
    ),
    "calibrate prior scales as a number": (
        lambda r, p, t: planecal.calibrate(r, p, t, prior_scales=1.0),
        "prior_scales must be a PriorScales or None, got float",
    ),
    "predict a robot's name": (
        lambda r, p, t: planecal.predict("ur5", np.zeros(6)),
        "robot must be a Robot",
    ),
    "load_touches without the joints": (
        lambda r, p, t: planecal.load_touches(t.source),
        "load_touches needs the robot, or n_joints or columns",
    ),
}


@pytest.mark.parametrize("name", MISUSED)
def test_a_misused_call_names_the_parameter(name, inputs):
    call, message = MISUSED[name]
    robot, planes, touches, _ = inputs
    with pytest.raises(TypeError) as raised:
        call(robot, planes, touches)
    assert message in str(raised.value) and not FLAG.search(str(raised.value))


def test_the_refusals_are_the_error_types_a_caller_catches(inputs):
    robot, planes, touches, _ = inputs
    with pytest.raises(UnknownSolverError):
        planecal.calibrate(robot, planes, touches, solver="newton9")
    with pytest.raises(SolverError, match="iteration cap"):
        planecal.calibrate(robot, planes, touches, max_iterations=1, free="identifiable")
    with pytest.raises(ImplausibleResultError):
        refused_calibrate(noise=1e-4)(robot, planes, touches, None)


# -- the command line's terms -------------------------------------------------------------------


def calibrate_cli(paths, capsys, *extra) -> tuple[int, str]:
    files = [str(paths["robot.yaml"]), str(paths["touches.csv"]), "--planes"]
    code = cli.main(["calibrate", *files, str(paths["planes.yaml"]), *extra])
    return code, capsys.readouterr().err


@pytest.mark.parametrize(
    "extra, flags",
    [
        (["--prior", "--ridge", "1"], ["field '--ridge'", "give --prior or --ridge, not both"]),
        (
            ["--noise", "0.05", "--encoder-noise", "0.003"],
            ["field '--noise'", "--noise is the readings' sigma", "--encoder-noise / --probe-step"],
        ),
        (["--max-iterations", "0"], ["field '--max-iterations'"]),
        (["--solver", "newton9"], ["--solver: unknown solver 'newton9'"]),
        (
            ["--max-iterations", "1", "--free", "identifiable"],
            ["raise it with --max-iterations", "e.g. --max-iterations 4"],
        ),
        (["--noise", "0.0001"], ["declared with --noise", "--accept-implausible keeps it"]),
        (["--noise", "-1"], ["field '--noise'", "must be > 0"]),
        (["--ridge", "-1"], ["field '--ridge'", "must be >= 0"]),
        (["--free", " , "], ["field '--free'", "needs 'auto', 'identifiable', 'all'"]),
        (["--free", "a1,zz9"], ["field '--free'", "zz9"]),
        (["--formulation", "plane-fit"], ["field '--formulation'", "'plane-fit'"]),
        (["--folds", "1"], ["field '--folds'", "at least 2, got 1"]),
        (["--encoder-noise", "-1"], ["field '--encoder-noise'", "must be >= 0"]),
        (["--prior-length", "0"], ["field '--prior-length'", "must be > 0"]),
        (["-o", "{touches}"], ["field '--output'", "overwrite the input"]),
        (["--report", "{touches}"], ["field '--report'", "is not a directory"]),
    ],
    ids=[
        "prior and ridge",
        "noise and a noise flag",
        "cap",
        "solver",
        "cap reached",
        "refused",
        "negative noise",
        "negative ridge",
        "free names nothing",
        "unknown free parameter",
        "formulation",
        "folds",
        "negative encoder noise",
        "zero prior scale",
        "output onto an input",
        "report onto a file",
    ],
)
def test_the_command_line_names_the_flags(extra, flags, inputs, capsys):
    paths = inputs[3]
    extra = [word.format(touches=paths["touches.csv"]) for word in extra]
    code, err = calibrate_cli(paths, capsys, *extra)
    assert code == 2 and err.count("\n") == 1, err
    for text in flags:
        assert text in err, err
    assert "`" not in err, err  # every parameter named came out as its flag


def test_plan_and_simulate_name_their_flags(tmp_path, capsys):
    """The plan's and the simulation's refusals name the commands' flags (``touches``, which the
    library's planner calls ``count``, as --touches)."""
    planes = tmp_path / "planes.yaml"
    planes.write_text(
        "planes:\n  X: {normal: [1, 0, 0], offset: 500}\n  Y: {normal: [0, 1, 0], offset: 500}\n"
        "  Z: {normal: [0, 0, 1], offset: 0}\n"
    )
    common = ["puma560-paper", "--planes", str(planes)]
    cases = [
        (["plan", *common, "--touches", "5", "-o", str(tmp_path / "p.csv")], "field '--touches'"),
        (
            ["plan", *common, "--touches", "30", "--candidates", "5", "-o", str(tmp_path / "p")],
            "field '--candidates'",
        ),
        (["plan", *common, "--touches", "30", "-o", str(planes)], "field '--output'"),
        (["simulate", *common, "--touches", "2", "-o", str(tmp_path / "s")], "field '--touches'"),
        (
            ["simulate", *common, "--touches", "5", "--noise", "-1", "-o", str(tmp_path / "s")],
            "field '--noise'",
        ),
    ]
    for argv, named in cases:
        assert cli.main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and named in err and "`" not in err, (argv, err)
    assert not list(tmp_path.glob("p*.csv")) and not (tmp_path / "s").exists()


def test_plan_and_run_name_their_flags(tmp_path, capsys):
    assert cli.main(["run", "efficiency", "--out", str(tmp_path), "--device", "gpu"]) == 2
    err = capsys.readouterr().err
    assert "field '--device': --device must be cpu, cuda or cuda:N" in err, err
    argv = ["run", "efficiency", "--out", str(tmp_path), "--scheduler", "tcp://host:1"]
    assert cli.main([*argv, "--tls-cert", __file__]) == 2
    err = capsys.readouterr().err
    assert "--tls-ca-file, --tls-cert and --tls-key secure a tls:// scheduler" in err, err


def command_parsers(command: str | None = None) -> dict:
    """Each command's parser (``command``'s only, where given) by name."""
    return cli.build_parser(command)._subparsers._group_actions[0].choices


def test_flag_terms_maps_parameters_to_the_commands_flags():
    table = cli.flags_of(command_parsers("calibrate")["calibrate"])
    assert table["noise"] == "--noise" and table["max_iterations"] == "--max-iterations"
    assert table["noise_model"] == "--encoder-noise / --probe-step / --repeatability"
    assert table["encoder"] == "--encoder-noise" and table["retract_step"] == "--probe-step"
    assert "ca_file" not in table  # run's, not calibrate's
    text = (
        "use `solver='lm'`, raise `max_iterations` (e.g. `max_iterations=400`), give `prior=True`, "
        "`free=['a1', 'd2']`; keep `# angle_unit: deg` and `unknown_name` as they are"
    )
    assert cli.flag_terms(text, table) == (
        "use --solver lm, raise --max-iterations (e.g. --max-iterations 400), give --prior, "
        "--free a1,d2; keep `# angle_unit: deg` and `unknown_name` as they are"
    )


def test_every_parameter_alias_is_a_flag_of_some_command():
    """The aliases of :data:`cli.PARAMETER_FLAGS` name destinations that exist (the table cannot
    rot silently when a flag is renamed)."""
    tables = [cli.flags_of(command) for command in command_parsers().values()]
    for name, dests in cli.PARAMETER_FLAGS.items():
        assert any(name in table for table in tables), (name, dests)


# -- no flag in a library message ---------------------------------------------------------------

# The command line's own report and summary (their prose describes the command's options), and a
# Dask command's flag.
NAMES_FLAGS = {"planecal/calibration/report.py"}
OTHER_PROGRAMS = ("dask-worker --nworkers",)


def message_strings(path: Path):
    """(line, text) of each string in ``path`` that is not a docstring."""
    tree = ast.parse(path.read_text(), str(path))
    docstrings = {
        id(node.body[0].value)
        for node in ast.walk(tree)
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef)
        and node.body
        and isinstance(node.body[0], ast.Expr)
        and isinstance(node.body[0].value, ast.Constant)
    }
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            if id(node) not in docstrings:
                yield node.lineno, node.value


def test_no_library_message_names_a_flag():
    found = []
    for folder in ("models", "solvers", "planecal/calibration", "experiments"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            relative = path.relative_to(ROOT).as_posix()
            if relative in NAMES_FLAGS:
                continue
            for line, text in message_strings(path):
                if FLAG.search(text) and not any(other in text for other in OTHER_PROGRAMS):
                    found.append(f"{relative}:{line}: {text!r}")
    for name in ("__init__.py", "api.py"):
        for line, text in message_strings(ROOT / "planecal" / name):
            if FLAG.search(text):
                found.append(f"planecal/{name}:{line}: {text!r}")
    assert not found, "\n".join(found)
