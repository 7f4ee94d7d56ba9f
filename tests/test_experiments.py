"""The experiment runner end to end: configs, rows, resume, failing back-ends, tables, figures,
and the metrics the runner adds (Table 3, held-out deviation, Cramér–Rao efficiency)."""

import csv
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from planecal import cli, solvers
from planecal.experiments import metrics, tables, trials
from planecal.experiments.config import load_config
from planecal.models.build import build_problem
from planecal.models.errors import InputError
from planecal.models.kinematics import forward_kinematics
from planecal.models.noise import NoiseModel
from planecal.models.simulate import paper_spec, simulate
from planecal.solvers.base import REGISTRY, Outcome, Solver, Status

TINY = """
name = "tiny"
touches_per_plane = 12
test_touches_per_plane = 6
test_configurations = 20
seeds = {seeds}

[solvers.lm]
[solvers.lstsq]
{extra}

[variants.aligned]
formulation = "aligned-difference"

[variants.gauge]
formulation = "point-to-plane"
planes = [
    {{label = "X", normal = [1, 0, 0], offset = 500.0}},
    {{label = "Y", normal = [0, 1, 0], offset = 500.0}},
    {{label = "Z", normal = [0, 0, 1], offset = 0.0}},
    {{label = "Z2", normal = [0, 0, 1], offset = 200.0}},
]
gauges = [{{first = "Z", second = "Z2", distance = 200.0}}]

[report]
tables = ["accuracy", "runtime", "parameters", "table3"]
figures = ["fig3", "fig4"]
"""
# the same without figures, for the tests of rows and tables (drawing is most of a tiny run)
NO_FIGURES = TINY.replace('figures = ["fig3", "fig4"]\n', "")


def write_config(tmp_path, text, name="tiny.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def run(config, out, *extra) -> int:
    return cli.main(["run", str(config), "--out", str(out), "--no-progress", *extra])


def read_rows(out) -> list[dict]:
    with open(Path(out) / "runs.csv", newline="") as handle:
        return list(csv.DictReader(handle))


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """The tiny config (2 variants x 2 seeds x lm, lstsq) run once."""
    tmp = tmp_path_factory.mktemp("tiny")
    config = write_config(tmp, TINY.format(seeds=2, extra=""))
    out = tmp / "out"
    assert run(config, out) == 0
    return config, out


def test_run_writes_one_scored_row_per_setting_seed_and_backend(tiny_run):
    _, out = tiny_run
    rows = read_rows(out)
    assert len(rows) == 2 * 2 * 2 and len({r["row_id"] for r in rows}) == 8
    assert {(r["variant"], r["seed"], r["solver"]) for r in rows} == {
        (v, s, b) for v in ("aligned", "gauge") for s in "01" for b in ("lm", "lstsq")
    }
    assert {r["status"] for r in rows} == {"converged"}
    for r in rows:
        # 0.1 mm probe quantisation: the fit reaches the data's floor, far below the 10 mm before
        assert float(r["position_rms"]) < 0.5 and float(r["heldout_rms_after"]) < 0.1
        assert float(r["heldout_rms_before"]) > 1.0 and float(r["cal_rms_before"]) > 1.0
        assert float(r["after_avg_dx"]) < float(r["before_avg_dx"]) / 20
        assert (
            float(r["crb_trace"]) > 0 and float(r["setup_time"]) >= 0 and int(r["iterations"]) >= 1
        )
    gauge = [r for r in rows if r["variant"] == "gauge"]
    assert all(r["gauges"] == "Z-Z2:200" and r["n_planes"] == "4" for r in gauge)
    # the two back-ends of one trial saw the same simulated data: the same truth and free set
    for seed in "01":
        pair = [r for r in gauge if r["seed"] == seed]
        assert (
            pair[0]["induced"] == pair[1]["induced"] and pair[0]["free_set"] == pair[1]["free_set"]
        )


def test_tables_and_figures_are_written(tiny_run):
    config, out = tiny_run
    for name in ("accuracy", "runtime", "parameters", "table3"):
        for ext in ("md", "csv", "tex"):
            assert (out / "tables" / f"{name}.{ext}").stat().st_size > 100
    accuracy = pd.read_csv(out / "tables" / "accuracy.csv")
    assert list(zip(accuracy["variant"], accuracy["solver"])) == [
        ("aligned", "lm"),
        ("aligned", "lstsq"),
        ("gauge", "lm"),
        ("gauge", "lstsq"),
    ]
    assert (accuracy["converged"] == "2/2").all()
    assert (accuracy["efficiency"] > 0).all()  # 0.1 mm probe quantisation: noise, so an efficiency
    table3 = pd.read_csv(out / "tables" / "table3.csv")
    assert table3["solver"].iloc[0].startswith("paper") and table3["before dx"].iloc[0] == 1.210
    parameters = pd.read_csv(out / "tables" / "parameters.csv")
    held = parameters.set_index("parameter")["gauge identified"]
    assert np.isnan(held["d1"]) and np.isnan(held["alpha6"]) and np.isfinite(held["a2"])
    report = (out / "report.md").read_text()
    assert "## Accuracy per back-end" in report and "figures/fig3_gauge.png" in report
    for name in ("fig3_aligned", "fig3_gauge", "fig4_aligned", "fig4_gauge"):
        assert (out / "figures" / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_efficiency_is_left_out_where_the_setting_is_noise_free(tmp_path):
    frame = pd.DataFrame(
        {"param_error": [1e-3, 2e-3], "param_error_rel": [1e-5, 2e-5]}
    )  # induced error 100
    assert tables.efficiency(frame.assign(crb_trace=[2e-6, 3e-6])) == pytest.approx(1.0)
    assert np.isnan(
        tables.efficiency(frame.assign(crb_trace=[1e-11, 1e-11]))
    )  # below 1e-12 * 100^2
    # end to end: no noise (probe step 1e-6 mm), so no
    # efficiency in the table, and a footnote saying why
    config = write_config(
        tmp_path, NO_FIGURES.format(seeds=1, extra="[noise]\nprobe_step = 1e-6\n")
    )
    out = tmp_path / "out"
    assert run(config, out) == 0
    assert all(float(r["crb_trace"]) > 0 for r in read_rows(out))
    accuracy = pd.read_csv(out / "tables" / "accuracy.csv")
    assert accuracy["efficiency"].isna().all() and accuracy["param error (rel)"].notna().all()
    text = (out / "tables" / "accuracy.md").read_text()
    header, _, *rows = [
        [cell.strip() for cell in line.split("|")[1:-1]]
        for line in text.splitlines()
        if line.startswith("|")
    ]
    assert len(rows) == 4 and {row[header.index("efficiency")] for row in rows} == {"–"}, text
    assert "– where the setting is noise-free" in text


def test_rerun_resumes_after_an_interruption(tmp_path, monkeypatch):
    config = write_config(tmp_path, TINY.format(seeds=2, extra=""))
    out = tmp_path / "out"
    real, done = trials.result_parts, []

    def interrupted(batch, results):  # every part of a task's rows, solved one by one or in a batch
        if len(done) == 4:
            raise KeyboardInterrupt
        done.extend(results)
        return real(batch, results)

    monkeypatch.setattr(trials, "result_parts", interrupted)
    assert run(config, out) == 130  # Ctrl-C after four of the eight rows
    assert len(read_rows(out)) == 4
    with open(out / "runs.csv", "a") as handle:  # and a row torn by a crash mid-write
        handle.write("aligned,puma560-paper,X Y Z,,3,12,6")
    first = (out / "runs.csv").read_text().splitlines()[:5]
    monkeypatch.setattr(trials, "result_parts", real)
    config.write_text(NO_FIGURES.format(seeds=2, extra=""))  # the report is not in a row's id
    assert run(config, out) == 0
    rows = read_rows(out)
    assert len(rows) == 8 and len({r["row_id"] for r in rows}) == 8
    assert (out / "runs.csv").read_text().splitlines()[:5] == first  # done rows kept, not re-run
    # more seeds later, and no figures: only the new rows run
    bigger = write_config(tmp_path, NO_FIGURES.format(seeds=3, extra=""))
    assert run(bigger, out) == 0
    rows = read_rows(out)
    assert len(rows) == 12 and len({r["row_id"] for r in rows}) == 12


def test_rows_solved_under_other_back_end_defaults_run_again(tmp_path, monkeypatch, capsys):
    """A row's id covers the options a back-end runs with, its defaults included: after a
    default changes, a rerun into the same folder solves the rows again and tables only those."""
    config = write_config(tmp_path, NO_FIGURES.format(seeds=1, extra=""))
    out = tmp_path / "out"
    assert run(config, out) == 0
    before = {r["row_id"] for r in read_rows(out)}
    lm = REGISTRY["lm"]
    monkeypatch.setattr(
        lm, "defaults", {**lm.defaults, "max_iterations": lm.defaults["max_iterations"] + 1}
    )
    assert run(config, out) == 0
    rows = read_rows(out)
    again = {r["row_id"] for r in rows} - before
    assert (
        len(rows) == 6
        and {r["solver"] for r in rows if r["row_id"] in again} == {"lm"}
        and len(again) == 2
    )
    assert "2 row(s) of" in capsys.readouterr().out  # the old lm rows, left out of the tables


class Exploding(Solver):
    name = "exploding"
    defaults = {}

    def _solve(self, problem, state):
        raise FloatingPointError("the test back-end blew up")


class PointToPlaneOnly(Solver):
    name = "p2p-only"
    formulations = ("point-to-plane",)
    defaults = {}

    def _solve(self, problem, state):
        return Outcome(problem.x0, Status.CONVERGED, "nominal", 0)


class NotInstalled(Solver):
    name = "not-installed"
    requires = ("no_such_module_planecal",)
    defaults = {}


def test_failing_and_unsupported_backends_are_rows_not_crashes(tmp_path, monkeypatch):
    for cls in (Exploding, PointToPlaneOnly, NotInstalled):
        monkeypatch.setitem(REGISTRY, cls.name, cls)
    extra = (
        '[solvers.exploding]\n[solvers."p2p-only"]\n[solvers."not-installed"]\n'
        '[solvers.lstsq_all]\nbackend = "lstsq"\n'
    )
    text = NO_FIGURES.format(seeds=1, extra=extra).replace(
        'formulation = "aligned-difference"', 'formulation = "aligned-difference"\nfree = "all"'
    )
    out = tmp_path / "out"
    assert run(write_config(tmp_path, text), out) == 0
    rows = {(r["variant"], r["solver"]): r for r in read_rows(out)}
    assert len(rows) == 2 * 6
    for variant in ("aligned", "gauge"):
        assert rows[variant, "exploding"]["status"] == "failed"
        assert (
            "FloatingPointError: the test back-end blew up" in rows[variant, "exploding"]["message"]
        )
        assert rows[variant, "not-installed"]["status"] == "skipped"
        assert "no_such_module_planecal" in rows[variant, "not-installed"]["message"]
    assert rows["aligned", "p2p-only"]["status"] == "skipped"
    assert "aligned-difference" in rows["aligned", "p2p-only"]["message"]
    assert rows["gauge", "p2p-only"]["status"] == "converged"
    # every parameter free, no ridge, no gauge: the lengths collapse (DESIGN §2)
    assert rows["aligned", "lstsq_all"]["status"] == "collapsed"
    assert float(rows["aligned", "lstsq_all"]["length_ratio"]) < 0.5
    assert rows["gauge", "lstsq_all"]["status"] == "converged"
    accuracy = pd.read_csv(out / "tables" / "accuracy.csv").set_index(["variant", "solver"])
    assert accuracy.loc[("aligned", "exploding"), "converged"] == "0/1"
    assert accuracy.loc[("aligned", "not-installed"), "converged"] == "skipped"


@pytest.mark.parametrize(
    "text, field",
    [
        ("touches_per_plan = 40", "touches_per_plan"),
        ('touches_per_plane = "forty"', "touches_per_plane"),
        ("touches_per_plane = 2", "touches_per_plane"),
        ('formulation = "eq7"', "formulation"),
        ('robot = "puma999"', "robot"),
        ("seeds = 0", "seeds"),
        ("[noise]\nencodr = 1e-5", "noise.encodr"),
        ("[noise]\nprobe_step = 0.0", "noise.probe_step"),
        ("[solvers.newton]", "solvers.newton"),
        ('[solvers.lm]\nbackend = "newton"', "solvers.lm.backend"),
        ("[solvers.lm]\nmax_iter = 5", "solvers.lm"),
        ("[sweep]\nplanes = [1, 2]", "sweep.planes"),
        ("[sweep]\nnoise.encoder = 1e-5", "sweep.noise.encoder"),
        ('[sweep]\nridge = [0, "big"]', "sweep.ridge[1]"),
        ('[[planes]]\nlabel = "X"\nnormal = [1, 0]\noffset = 1.0', "planes[0].normal"),
        (
            '[[planes]]\nlabel = "X"\nnormal = [1, 0, 0]\noffset = 500.0\n'
            "normal_known = false\noffset_known = true",
            "planes[0].offset_known",
        ),
        ('[[gauges]]\nfirst = "X"\nsecond = "Z"\ndistance = 1.0', "gauges[0]"),
        ('[[gauges]]\nfirst = "Z"\nsecond = "Q"\ndistance = 1.0', "gauges[0]"),
        ("[variants.a]\nridge = 1.0\n[sweep]\nridge = [0.0, 1.0]", "variants.a.ridge"),
        ('[report]\nfigures = ["fig9"]', "report.figures"),
        ('[report]\ntables = ["noise"]', "report.noise_axis"),
    ],
)
def test_config_errors_name_the_file_and_the_key(tmp_path, text, field):
    if "[solvers" not in text:  # top-level keys go before the first table, tables after it
        text = "[solvers.lm]\n" + text if text.startswith("[") else text + "\n[solvers.lm]\n"
    path = write_config(tmp_path, text, "bad.toml")
    with pytest.raises(InputError) as info:
        load_config(path)
    assert str(path) in str(info.value) and f"field '{field}'" in str(info.value)


@pytest.mark.parametrize(
    "path",
    sorted((Path(__file__).parents[1] / "experiments" / "configs").glob("*.toml")),
    ids=lambda p: p.stem,
)
def test_shipped_configs_are_valid(path):
    config = load_config(path)
    assert config.trials() and config.solvers and config.description


def test_config_sweeps_cross_variants_and_their_own_sweeps(tmp_path):
    path = write_config(
        tmp_path,
        """
seeds = [3, 5]
[solvers.lm]
[sweep]
noise.encoder = [0.0, 1e-5]
[variants.planes]
sweep.plane_count = [1, 2, 3]
[variants.ridge]
formulation = "aligned-difference"
[variants.ridge.sweep]
ridge = [0.0, 0.1]
""",
    )
    config = load_config(path)
    combos = [
        (s.variant, s["noise.encoder"], s["plane_count"], s["ridge"]) for s in config.settings
    ]
    assert combos == [("planes", e, n, 0.0) for e in (0.0, 1e-5) for n in (1, 2, 3)] + [
        ("ridge", e, 3, r) for e in (0.0, 1e-5) for r in (0.0, 0.1)
    ]
    assert config.seeds == (3, 5) and len(config.trials()) == 20
    assert config.swept == ("noise.encoder", "plane_count", "ridge")
    assert config.report.noise_axis == "noise.encoder"
    assert len({s.setting_id for s in config.settings}) == 10


SMALL = """
touches_per_plane = 8
test_configurations = 20
formulation = "aligned-difference"
seeds = 2
[solvers.lm]
[solvers.lstsq]
[report]
tables = ["accuracy"]
"""


def test_cli_subprocess_runs_trials_in_parallel_like_a_serial_run(tmp_path):
    """``planecal run --jobs 2`` (as ``python -m experiments.cli``, from this checkout), its
    output piped: the summary on stdout, a progress line per completed trial on stderr."""
    config = write_config(tmp_path, SMALL)
    root = Path(__file__).parents[1]
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "planecal.cli",
            "run",
            str(config),
            "--out",
            str(tmp_path / "parallel"),
            "--jobs",
            "2",
            "--progress-every",
            "0",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=root,
        env={**os.environ, "PYTHONPATH": str(root)},
    )
    assert done.returncode == 0, done.stderr
    assert "back-end  converged  position" in done.stdout and "tables/accuracy.md" in done.stdout
    progress = [line for line in done.stderr.splitlines() if line.startswith("tiny: ")]
    assert len(progress) == 2, done.stderr
    assert re.fullmatch(r"tiny: 2/4 rows \(50 %\), \d+ s elapsed, ETA \d+ s", progress[0])
    assert re.fullmatch(r"tiny: 4/4 rows \(100 %\), \d+ s elapsed", progress[1])
    assert run(config, tmp_path / "serial") == 0
    timing = {"build_time", "setup_time", "solve_time"}
    parallel = sorted(
        (r["row_id"], {k: v for k, v in r.items() if k not in timing})
        for r in read_rows(tmp_path / "parallel")
    )
    serial = sorted(
        (r["row_id"], {k: v for k, v in r.items() if k not in timing})
        for r in read_rows(tmp_path / "serial")
    )
    assert len(parallel) == 4 and [p[0] for p in parallel] == [s[0] for s in serial]
    for (_, p), (_, s) in zip(parallel, serial):
        assert p["status"] == s["status"] and p["induced"] == s["induced"]
        assert float(p["position_rms"]) == pytest.approx(float(s["position_rms"]), rel=1e-6)


def test_cli_reports_a_config_error_in_one_line(tmp_path, capsys):
    path = write_config(tmp_path, "[solvers.newton]\n", "bad.toml")
    assert run(path, tmp_path / "out") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "bad.toml" in err and "solvers.newton" in err


# -- metrics ------------------------------------------------------------------------------------


def test_table3_measures_test_touches_against_the_calibrated_planes():
    """With the truth as the 'calibrated' model and noise-free probing, the after-statistics are
    zero and the before-statistics are the nominal model's deviations from the true planes."""
    ds = simulate(
        paper_spec(seed=2, touches_per_plane=10, test_touches_per_plane=10, probe_step=1e-9)
    )
    reference = metrics.reference_planes(ds.actual, ds.touches, ds.planes)
    for label, (normal, offset) in ds.true_planes.items():
        np.testing.assert_allclose(reference[label][0], normal)
        assert reference[label][1] == pytest.approx(offset, abs=1e-6)
    stats = metrics.table3_statistics(ds.nominal, ds.actual, ds.test_touches, reference)
    assert max(stats[f"after_max_d{a}"] for a in "xyz") < 1e-6
    tips = forward_kinematics(ds.nominal, ds.test_touches.q)
    on_x = ds.test_touches.labels == "X"
    dx = np.abs(tips[on_x, 0] - 500.0)
    assert stats["before_avg_dx"] == pytest.approx(dx.mean(), abs=1e-6)
    assert stats["before_stdev_dx"] == pytest.approx(dx.std(ddof=1), abs=1e-6)
    assert stats["before_max_dx"] == pytest.approx(dx.max(), abs=1e-6)
    rms_after, max_after = metrics.heldout_deviation(ds.actual, ds.test_touches, reference)
    assert rms_after < 1e-6 and max_after < 1e-6


def test_cramer_rao_bound_matches_monte_carlo_noise():
    """Encoder noise added to one exactly representable data set: Gauss-Newton weighted by the
    noise model (the efficient estimator here) reaches the bound on the mean squared
    identifiable parameter error."""
    base = simulate(paper_spec(gauge=True, seed=0, touches_per_plane=15))
    free = build_problem(base.nominal, base.planes, base.touches, "point-to-plane").free_names
    ds = simulate(
        paper_spec(gauge=True, seed=1, touches_per_plane=15, probe_step=1e-9, perturbed=tuple(free))
    )
    full = build_problem(ds.nominal, ds.planes, ds.touches, "point-to-plane", free="all")
    sigma = 1e-4
    normals = {k: n for k, (n, _) in ds.true_planes.items()}
    noise = NoiseModel(sigma, 1e-10)
    crb = metrics.cramer_rao_trace(full, ds.actual, ds.touches, ds.planes, normals, noise)
    weight = 1 / np.sqrt(
        metrics.touch_noise_variance(
            ds.actual, ds.touches, np.array([normals[label] for label in ds.touches.labels]), noise
        )
    )
    assert weight.max() > 3 * weight.min()  # the encoder noise reaches the planes unequally
    rng = np.random.default_rng(0)
    errors = []
    for _ in range(300):
        noisy = type(ds.touches)(
            ds.touches.labels, ds.touches.q + rng.normal(0, sigma, ds.touches.q.shape)
        )
        problem = build_problem(ds.nominal, ds.planes, noisy, "point-to-plane", free=free)
        x = problem.x0
        for _ in range(4):
            r, J = problem.residual_jacobian(x)
            x = x + np.linalg.lstsq(weight[:, None] * J, -weight * r, rcond=None)[0]
        errors.append(
            metrics.identifiable_parameter_error(full, problem.robot_at(x), ds.actual)[
                "param_error"
            ]
        )
    assert 0.85 < crb / np.mean(np.square(errors)) < 1.2


def test_scale_is_matched_exactly_where_no_gauge_fixes_it():
    """Without a gauge an identification is the truth up to scale (and d1, the d2/d3 split,
    alpha6); the identifiable metrics are then zero, the scale error is reported apart."""
    nominal = simulate(paper_spec(seed=0, touches_per_plane=3)).nominal
    # a minimal identifiable set holding d3 (nominal 0, so the scaled truth keeps it) and d4
    free = [n for n in nominal.parameter_names if n not in ("d1", "d3", "d4", "alpha6")]
    ds = simulate(
        paper_spec(seed=1, touches_per_plane=20, probe_step=1e-9, perturbed=(*free, "d4"))
    )
    problem = build_problem(ds.nominal, ds.planes, ds.touches, "aligned-difference", free=free)
    full = build_problem(ds.nominal, ds.planes, ds.touches, "aligned-difference", free="all")
    result = solvers.get_solver("lm").solve(problem)
    assert (
        metrics.identifiable_parameter_error(full, result.robot, ds.actual)["param_error_rel"]
        < 1e-8
    )
    assert metrics.identifiable_position_rms(full, result.robot, ds.actual, ds.test_q) < 1e-8
    scale = metrics.length_scale_error(result.robot, ds.actual, ds.test_q)
    d4 = ds.nominal.parameter_names.index("d4")
    assert scale == pytest.approx(
        ds.nominal.parameters[d4] / ds.actual.parameters[d4] - 1, rel=1e-6
    )
    expected = metrics.induced_in_free_set(full, ds.actual.parameters - ds.nominal.parameters, free)
    np.testing.assert_allclose(expected, result.robot.parameters - ds.nominal.parameters, atol=1e-7)


# -- formatting ---------------------------------------------------------------------------------


def test_markdown_and_latex_formatters():
    frame = pd.DataFrame(
        {"solver": ["lm", "a_b"], "error (mm)": [0.01234567, float("nan")], "n": [3, 40]}
    )
    assert tables.markdown(frame).splitlines() == [
        "| solver | error (mm) |   n |",
        "|:-------|-----------:|----:|",
        "| lm     |    0.01235 |   3 |",
        "| a_b    |          – |  40 |",
    ]
    assert tables.markdown(pd.DataFrame({"|d|": ["a|b"]})).splitlines()[2] == "| a\\|b  |"
    tex = tables.latex(frame, "A & B")
    assert r"\begin{tabular}{lrr}" in tex and r"a\_b & -- & 40 \\" in tex and "% A \\& B" in tex
