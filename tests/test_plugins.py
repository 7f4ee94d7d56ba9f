"""Plug-in back-ends: a separate package's entry point in the ``planecal.solvers`` group.

The trf back-end of tests/plugins, installed by pip into a folder of its own (conftest.py), is
usable from ``--solver``, :func:`planecal.calibrate` and an experiment config (the shared
correctness test runs it in test_solvers.py); its listing in docs/backends.md is its source.
Broken plug-ins come from a hand-written ``*.dist-info``: each is reported by name, with its
package, when asked for, and skipped from listings with one warning.
"""

import csv
import os
import re
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import planecal
from planecal import cli, solvers
from planecal.experiments.config import load_config
from planecal.models.build import build_problem
from planecal.models.errors import InputError
from planecal.models.simulate import paper_spec, simulate
from planecal.solvers import REGISTRY, PluginError, Solver, SolverError, Status, register
from planecal.solvers.lm import LevenbergMarquardt

ROOT = Path(__file__).parent.parent
TRF = ROOT / "tests" / "plugins" / "planecal_trf"
BUILT_IN = [n for n in solvers.available() if REGISTRY[n].__module__.startswith("planecal.")]

FAKE_MODULE = """
from planecal.solvers import Outcome, Solver, Status, register

NOT_A_SOLVER = len


@register
class Nominal(Solver):
    name = "nominal"
    defaults = {"max_iterations": 1}

    def _solve(self, problem, state):
        return Outcome(problem.x0, Status.CONVERGED, "the nominal model", 0)


class Misnamed(Solver):
    name = "something-else"


class Shadow(Solver):
    name = "lm"
"""
# entry point -> (object reference, what the report of a broken one names)
FAKE_POINTS = {
    "nominal": ("planecal_fake", None),  # a module that registers its back-end on import
    "missing": ("planecal_fake_missing:Solver", "ModuleNotFoundError"),
    "notasolver": ("planecal_fake:NOT_A_SOLVER", "is not a subclass of planecal.solvers.Solver"),
    "misnamed": ("planecal_fake:Misnamed", "is named 'something-else', not 'misnamed'"),
    "twin": ("planecal_fake:Nominal", "more than one package registers that name"),
}


def write_distribution(folder: Path, name: str, points: dict[str, str]) -> None:
    """A distribution's metadata as pip would install it: enough for importlib.metadata."""
    info = folder / f"{name.replace('-', '_')}-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 1.0\n")
    lines = [f"{point} = {target}" for point, target in points.items()]
    (info / "entry_points.txt").write_text("[planecal.solvers]\n" + "\n".join(lines) + "\n")


@pytest.fixture
def fake_plugins(tmp_path, on_path) -> Path:
    """Package planecal-fake (FAKE_POINTS and ``lm``, a built-in's name) and planecal-twin (a
    second ``twin``) discoverable for one test."""
    (tmp_path / "planecal_fake.py").write_text(FAKE_MODULE)
    points = {name: target for name, (target, _) in FAKE_POINTS.items()}
    write_distribution(tmp_path, "planecal-fake", {**points, "lm": "planecal_fake:Shadow"})
    write_distribution(tmp_path, "planecal-twin", {"twin": "planecal_fake:Nominal"})
    on_path(tmp_path)
    return tmp_path


@pytest.fixture(scope="module")
def paper_files(paper_data_gauge, tmp_path_factory):
    return paper_data_gauge, paper_data_gauge.write(tmp_path_factory.mktemp("paper"))


def test_a_plugin_loads_only_when_named_or_listed(trf_plugin):
    assert "trf" in REGISTRY and "planecal_trf" not in sys.modules  # known, not imported
    solver = solvers.get_solver("trf", max_iterations=50)
    assert type(solver).__module__ == "planecal_trf" and solver.options["max_iterations"] == 50
    assert solvers.available() == [*BUILT_IN, "trf"]


def test_importing_planecal_and_its_help_load_no_plugin(plugin_site):
    probe = (
        "import sys; from planecal import cli\n"
        "try:\n    cli.main(['--help'])\nexcept SystemExit:\n    pass\n"
        "print('planecal_trf' in sys.modules, 'scipy.optimize' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], env=with_path(plugin_site), capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[-2:] == ["False", "False"]


def test_the_solver_help_lists_the_plugins_when_printed(trf_plugin, capsys):
    with pytest.raises(SystemExit):
        cli.main(["calibrate", "--help"])
    listed = " ".join(capsys.readouterr().out.split()).split("back-end: ")[1].split(" (default")[0]
    assert listed.split(", ") == [*BUILT_IN, "trf"]


def test_calibrate_runs_a_plugin(trf_plugin, paper_files):
    data, _ = paper_files
    calibration = planecal.calibrate(data.nominal, data.planes, data.touches, solver="trf")
    assert calibration.result.ok and calibration.result.solver == "trf"


def test_the_plugin_honours_bounds(trf_plugin):
    """It declares supports_bounds: a bound at half a parameter's true error holds it there, at
    the minimum osqp (bounded too) finds."""
    probe = simulate(paper_spec(gauge=True, probe_step=1e-9))
    free = build_problem(probe.nominal, probe.planes, probe.touches).free_names
    data = simulate(paper_spec(gauge=True, probe_step=1e-9, perturbed=tuple(free)))
    half = abs(data.induced_errors["a2"]) / 2
    bounds = {"a2": (-half, half)}
    problem = build_problem(data.nominal, data.planes, data.touches, free=free, bounds=bounds)
    result = solvers.get_solver("trf").solve(problem)
    assert result.ok, result.message
    at_bound = np.sign(data.induced_errors["a2"]) * half
    assert problem.parameter_errors(result.x)["a2"] == pytest.approx(at_bound, rel=1e-6)
    osqp = solvers.get_solver("osqp").solve(problem.started_at(problem.x0))
    assert result.cost == pytest.approx(osqp.cost, rel=1e-6)


def with_path(folder: Path) -> dict[str, str]:
    """The environment with ``folder`` first on PYTHONPATH."""
    path = os.pathsep.join(filter(None, [str(folder), os.environ.get("PYTHONPATH")]))
    return {**os.environ, "PYTHONPATH": path}


def test_the_command_line_runs_a_plugin(plugin_site, paper_files, tmp_path):
    _, paths = paper_files
    files = [paths["robot.yaml"], paths["touches.csv"], "--planes", paths["planes.yaml"]]
    run = subprocess.run(
        [sys.executable, "-m", "planecal.cli", "calibrate", *map(str, files), "--solver", "trf"]
        + ["-o", str(tmp_path / "calibrated.yaml")],
        env=with_path(plugin_site),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr
    assert "trf" in run.stdout and "converged" in run.stdout
    assert (tmp_path / "calibrated.yaml").is_file()


EXPERIMENT = """
name = "plugin"
touches_per_plane = 12
test_touches_per_plane = 6
test_configurations = 20
seeds = 1

[solvers.trf]
[solvers.trf_short]
backend = "trf"
max_iterations = 3

[variants.plain]
formulation = "point-to-plane"
"""


def test_an_experiment_config_runs_a_plugin(trf_plugin, tmp_path):
    config = tmp_path / "plugin.toml"
    config.write_text(EXPERIMENT)
    assert [s.backend for s in load_config(config).solvers] == ["trf", "trf"]
    out = tmp_path / "out"
    assert cli.main(["run", str(config), "--out", str(out), "--no-progress"]) == 0
    with open(out / "runs.csv", newline="") as handle:
        status = {row["solver"]: row["status"] for row in csv.DictReader(handle)}
    assert status == {"trf": "converged", "trf_short": "max_iterations"}


def test_a_module_entry_point_that_registers_its_back_end(fake_plugins, paper_files):
    data, _ = paper_files
    problem = build_problem(data.nominal, data.planes, data.touches)
    result = solvers.get_solver("nominal").solve(problem)
    assert result.status is Status.CONVERGED and result.solver == "nominal"


@pytest.mark.parametrize("name", [name for name, (_, why) in FAKE_POINTS.items() if why])
def test_a_broken_plugin_is_reported_by_name_when_asked_for(fake_plugins, name):
    target, why = FAKE_POINTS[name]
    for _ in range(2):  # the same report on a second request
        with pytest.raises(PluginError) as info:
            solvers.get_solver(name)
        message = str(info.value)
        assert "\n" not in message and f"solver plug-in {name!r}" in message and why in message
        assert f"'{name} = {target}' of package planecal-fake 1.0" in message


def test_broken_plugins_are_skipped_from_listings_with_one_warning_each(fake_plugins):
    with pytest.warns(RuntimeWarning) as caught:
        assert solvers.available() == [*BUILT_IN, "nominal"]
    skipped = sorted(re.match(r"solver plug-in '([^']+)'", str(w.message))[1] for w in caught)
    assert skipped == ["lm", "misnamed", "missing", "notasolver", "twin"]
    assert any("'lm' is a built-in back-end's name" in str(w.message) for w in caught)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert solvers.available() == [*BUILT_IN, "nominal"]  # warned once


def test_a_plugin_cannot_shadow_a_built_in(fake_plugins):
    assert type(solvers.get_solver("lm")) is LevenbergMarquardt

    class Impostor(Solver):
        name = "lstsq"

    with pytest.raises(SolverError, match="'lstsq' is taken by planecal.solvers.lstsq"):
        register(Impostor)
    assert REGISTRY["lstsq"].__module__ == "planecal.solvers.lstsq"


def test_a_broken_plugin_named_by_the_command_line_or_a_config(fake_plugins, paper_files, capsys):
    _, paths = paper_files
    files = [paths["robot.yaml"], paths["touches.csv"], "--planes", paths["planes.yaml"]]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing lists the others: their breakage is not news
        code = cli.main(["calibrate", *map(str, files), "--solver", "missing"])
    error = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in error
    assert error.startswith("planecal calibrate: error: --solver: solver plug-in 'missing'")
    config = fake_plugins / "broken.toml"
    config.write_text(EXPERIMENT.replace("[solvers.trf]", "[solvers.missing]"))
    with pytest.raises(InputError, match="solver plug-in 'missing' .* package planecal-fake"):
        load_config(config)


def python_blocks(text: str, language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", text, flags=re.S)


def test_the_documented_back_end_is_the_plugin_package():
    doc = (ROOT / "docs" / "backends.md").read_text()
    assert (TRF / "planecal_trf.py").read_text() in python_blocks(doc, "python")
    assert (TRF / "pyproject.toml").read_text() in python_blocks(doc, "toml")
    assert len((TRF / "planecal_trf.py").read_text().splitlines()) <= 40
