"""``planecal calibrate`` and ``planecal predict`` driven as a user drives them: files written by
the simulator, the command line run in a subprocess or in-process through ``planecal.cli.main``
(what the console command calls), results read back from the files the commands write."""

from __future__ import annotations

import gc
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from planecal import cli, solvers
from planecal.calibration import advice, evaluation, findings
from planecal.experiments.metrics import identifiable_position_rms
from planecal.models.build import build_problem
from planecal.models.data import load_joints, load_planes, load_touches
from planecal.models.formulations import FORMULATIONS
from planecal.models.identifiability import analyze, identifiable_problem, structural_jacobian
from planecal.models.kinematics import joint_jacobian, tip_jacobian
from planecal.models.parallel_axes import near_parallel_joints, with_beta
from planecal.models.robots import load_robot, parse_robot
from planecal.models.simulate import paper_spec, simulate

ENCODER_NOISE = 1e-5  # rad
LIMIT_FACTOR = 3.0
NO_QUANTISATION = (
    1e-6  # probe step (mm): quantisation ~1e-7 mm, far below the encoder noise's effect
)
PREDICT_TOLERANCE = 1e-6  # mm


def planecal(*args, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "planecal.cli", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=120,
    )


@pytest.fixture(scope="module")
def gauge_case(tmp_path_factory):
    """PUMA with a gauge, encoder noise as the only error source."""
    ds = simulate(
        paper_spec(gauge=True, encoder_noise=ENCODER_NOISE, probe_step=NO_QUANTISATION, seed=0)
    )
    return ds, ds.write(tmp_path_factory.mktemp("gauge"))


@pytest.fixture(scope="module")
def no_gauge_case(tmp_path_factory):
    ds = simulate(paper_spec(encoder_noise=ENCODER_NOISE, probe_step=NO_QUANTISATION, seed=0))
    return ds, ds.write(tmp_path_factory.mktemp("no_gauge"))


def hayati(robot):
    """``robot`` as calibrate parameterises it: Hayati's beta on near-parallel joints, and the d
    held at nominal there."""
    joints = near_parallel_joints(robot)
    return with_beta(robot, joints), [joint.held for joint in joints]


def encoder_noise_limit(ds, free_names) -> float:
    """The held-out position error (RMS over ``ds.test_q``, identifiable part) that encoder noise
    alone leaves in the least-squares estimate every back-end aims at, to first order.

    Linearised at the truth: a reading error dq_i moves touch i's residual by n' J_q dq_i, so
    Cov(r) = sigma_q^2 diag(|J_q' n|^2); the estimate x = -J^+ r has Cov(x) = J^+ Cov(r) J^+'; its
    tip error at a test configuration is J_t dp, of which the directions the data cannot identify
    (the null space of the all-parameter problem, planes eliminated) are removed, as
    ``identifiable_position_rms`` removes them.  It is computed from the simulator's truth only,
    independently of any back-end, and is the expected error of the exact minimiser (for unequal
    per-touch noise within a small factor of the Cramer-Rao bound); 3x leaves room for the spread
    of one noise draw and for robust or approximate back-ends, while a back-end that stops short
    (0.1 mm and more here) fails.
    """
    actual, _ = hayati(ds.actual)
    truth = build_problem(actual, ds.planes, ds.touches, "point-to-plane", free=free_names)
    J = truth.jacobian(truth.x0)
    _, Jq = joint_jacobian(actual, ds.touches.q)
    normals = np.array([ds.true_planes[label][0] for label in ds.touches.labels])
    noise = ENCODER_NOISE**2 * (np.einsum("mc,mcj->mj", normals, Jq) ** 2).sum(axis=1)
    pinv = np.linalg.pinv(J)
    cov = (pinv * noise) @ pinv.T
    scale = truth.param_scale
    cov_p = cov[: truth.n_params, : truth.n_params] * np.outer(scale, scale)

    full = build_problem(actual, ds.planes, ds.touches, "point-to-plane", free="all")
    Jf = full.jacobian(full.x0)
    Q = np.linalg.qr(Jf[:, full.n_params :])[0]
    Jp = Jf[:, : full.n_params] - Q @ (Q.T @ Jf[:, : full.n_params])
    _, s, Vt = np.linalg.svd(Jp)
    null = Vt[(s > 1e-8 * s[0]).sum() :].T * full.param_scale[:, None]
    _, Jt = tip_jacobian(actual, ds.test_q)
    Jt = Jt.reshape(-1, Jt.shape[2])
    B = np.linalg.qr(Jt @ null)[0]
    A = Jt[:, truth.free_index]
    A = A - B @ (B.T @ A)
    return float(np.sqrt(np.trace(A @ cov_p @ A.T) / len(ds.test_q)))


def read_truth(paths):
    truth = yaml.safe_load(Path(paths["truth.yaml"]).read_text())
    return parse_robot(truth["actual_robot"], file=str(paths["truth.yaml"])), truth


@pytest.mark.parametrize("solver", solvers.available())
def test_every_backend_calibrates_to_the_encoder_noise_limit(solver, gauge_case, tmp_path, capsys):
    ds, paths = gauge_case
    nominal, held = hayati(load_robot(paths["robot.yaml"]))
    assert held == ["d2"]  # PUMA's parallel axes 2 and 3: link 2 gets Hayati's beta2
    planes = load_planes(paths["planes.yaml"])
    touches = load_touches(
        paths["touches.csv"], n_joints=6, planes=planes, angle_unit=nominal.angle_unit
    )
    problem = identifiable_problem(nominal, planes, touches, "point-to-plane", held=held)[0]
    reason = solvers.get_solver(solver).unsupported_reason(problem)
    if reason:
        pytest.skip(reason)
    out = tmp_path / "calibrated.yaml"
    code = cli.main(
        [
            "calibrate",
            *map(str, (paths["robot.yaml"], paths["touches.csv"])),
            *("--planes", str(paths["planes.yaml"]), "--solver", solver, "-o", str(out)),
        ]
    )
    printed = capsys.readouterr()
    assert code == 0, printed.err
    assert "converged" in printed.out and "held at nominal: d1, d2, alpha6" in printed.out

    calibrated = load_robot(out)
    actual, _ = read_truth(paths)
    test_q = load_joints(paths["test_joints.csv"], n_joints=6, angle_unit="rad")
    problem_all = build_problem(nominal, planes, touches, "point-to-plane", free="all")
    error = identifiable_position_rms(problem_all, calibrated, actual, test_q)
    before = identifiable_position_rms(problem_all, nominal, actual, test_q)
    limit = encoder_noise_limit(ds, problem.free_names)
    assert limit < 0.05 and before > 100 * limit
    assert error < LIMIT_FACTOR * limit, f"{solver}: {error:.4g} mm vs limit {limit:.4g} mm"
    # same schema, convention and units; parameters the data cannot identify stay at nominal
    written, given = (
        yaml.safe_load(out.read_text()),
        yaml.safe_load(Path(paths["robot.yaml"]).read_text()),
    )
    provenance = written.pop(
        "provenance"
    )  # what produced the file: version, command, input hashes, fit
    assert provenance["fit"]["solver"] == solver and provenance["fit"]["status"] == "converged"
    assert (
        provenance["inputs"]["touches"]["hash"].startswith("sha256:")
        and "calibrate" in provenance["command"]
    )
    prediction = written.pop("prediction")  # what predict --planes needs: noise, planes, cov
    assert set(prediction["planes"]) == set(touches.plane_labels)
    assert len(prediction["sd"]) == len(prediction["unknowns"])
    assert all(plane["fitted"] == ["offset"] for plane in prediction["planes"].values())
    assert {k: v for k, v in written.items() if k != "links"} == {
        k: v for k, v in given.items() if k != "links"
    }
    assert [set(link) for link in written["links"]] == [
        set(link) | ({"beta"} if k == 1 else set()) for k, link in enumerate(given["links"])
    ]
    assert [link["limits"] for link in written["links"]] == [
        link["limits"] for link in given["links"]
    ]
    for name in ("d1", "d2", "alpha6"):
        j = nominal.parameter_names.index(name)
        assert calibrated.parameters[j] == nominal.parameters[j]


def test_report_finds_the_false_triggers_and_cross_validates(tmp_path):
    ds = simulate(
        paper_spec(
            gauge=True,
            encoder_noise=ENCODER_NOISE,
            probe_step=NO_QUANTISATION,
            false_trigger_rate=0.03,
            seed=1,
        )
    )
    paths = ds.write(tmp_path / "case")
    _, truth = read_truth(paths)
    assert truth["false_triggers"]
    report = tmp_path / "report"
    run = planecal(
        "calibrate",
        paths["robot.yaml"],
        paths["touches.csv"],
        "--planes",
        paths["planes.yaml"],
        "--report",
        report,
        "--folds",
        4,
    )
    assert run.returncode == 0, run.stderr
    summary = run.stdout.replace("\n  ", " ")  # a line over 100 columns continues indented
    flagged = re.search(r"candidate false triggers \(CSV line: [^)]*\): (.*)", summary).group(1)
    lines = sorted(int(m) for m in re.findall(r"(\d+): ", flagged))
    assert lines == [
        i + 2 for i in truth["false_triggers"]
    ]  # touch i is on CSV line i + 2 (header first)

    text = (report / "report.md").read_text()
    for heading in (
        "## Back-end",
        "## Plane residuals",
        "## Cross-validated residuals on held-out touches",
        "## Identified parameter errors",
        "## Identifiability",
        "## Touches with the largest residuals",
    ):
        assert heading in text
    assert len(re.findall(r"^\| [1-4] \| \d+ \| \d+ \| converged \|", text, re.M)) == 4
    held = re.search(r"Held-out RMS: before ([\d.]+) mm, after ([\d.]+) mm", text)
    assert float(held.group(2)) < 0.1 * float(held.group(1))
    assert (
        "**alpha6**" in text and "tool:" in text
    )  # the wrist direction, and its fix: a tool offset
    assert "**d1 + Z offset**" in text and "measure the offset of plane Z or Z2" in text
    for figure in ("residuals.png", "errors.png"):
        assert (report / figure).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f"]({figure})" in text


def test_report_advises_a_gauge_when_the_scale_is_unobservable(no_gauge_case, tmp_path, capsys):
    _, paths = no_gauge_case
    code = cli.main(
        [
            "calibrate",
            str(paths["robot.yaml"]),
            str(paths["touches.csv"]),
            "--planes",
            str(paths["planes.yaml"]),
            "--report",
            str(tmp_path / "r"),
            "--folds",
            "0",
        ]
    )
    assert code == 0
    assert "length scale NOT observable" in capsys.readouterr().out
    text = (tmp_path / "r" / "report.md").read_text()
    assert "a gauge, a second plane parallel to X" in text and "scale reference: d4" in text


def test_without_report_no_refits_run_and_the_summary_counts_the_outliers(
    tmp_path, capsys, monkeypatch
):
    ds = simulate(
        paper_spec(
            gauge=True,
            encoder_noise=ENCODER_NOISE,
            probe_step=NO_QUANTISATION,
            false_trigger_rate=0.03,
            seed=1,
        )
    )
    paths = ds.write(tmp_path / "case")

    def no_refit(*args):
        raise AssertionError("a refit ran without --report")

    monkeypatch.setattr(findings, "_refit", no_refit)
    code = cli.main(
        [
            "calibrate",
            str(paths["robot.yaml"]),
            str(paths["touches.csv"]),
            "--planes",
            str(paths["planes.yaml"]),
        ]
    )
    out = capsys.readouterr().out
    assert code == 0
    counted = re.search(
        r"(\d+) touch\(es\) lie more than 4 robust sigmas off their plane in this fit: --report "
        r"screens them",
        out,
    )
    assert counted and int(counted.group(1)) >= ds.false_trigger.sum() // 2, out
    assert "candidate false triggers" not in out


def test_covariance_is_sigma2_inverse_gram_and_the_ridge_sandwich():
    ds = simulate(paper_spec(gauge=True, encoder_noise=ENCODER_NOISE, touches_per_plane=15, seed=2))
    for ridge in (None, 0.5):
        problem = build_problem(ds.nominal, ds.planes, ds.touches, "point-to-plane", ridge=ridge)
        x = solvers.get_solver("lm").solve(problem).x
        cov, sigma, dof = evaluation.covariance(problem, x)
        r, J = problem.residual_jacobian(x)
        inverse = np.linalg.inv(J.T @ J + np.diag(problem.ridge))
        assert dof == len(r) - problem.n_unknowns and sigma**2 == pytest.approx(r @ r / dof)
        np.testing.assert_allclose(cov, sigma**2 * inverse @ J.T @ J @ inverse, rtol=1e-6, atol=0)
    full = build_problem(ds.nominal, ds.planes, ds.touches, "point-to-plane", free="all")
    cov, _, _ = evaluation.covariance(full, full.x0)
    infinite = {full.unknown_names[j] for j in np.flatnonzero(np.isinf(np.diag(cov)))}
    assert {"d1", "d2", "d3", "alpha6"} <= infinite and "a2" not in infinite


def test_direction_coefficients_are_exact_not_the_rounded_text():
    ds = simulate(paper_spec(robot="ur5", touches_per_plane=20, seed=0))
    problem = build_problem(ds.nominal, ds.planes, ds.touches, "point-to-plane", free="all")
    structural = structural_jacobian(problem)[0]
    text = "0.00667 alpha6 + tool_y"  # 1/150 rounded to 3 digits by the analysis
    assert text in analyze(problem).unidentifiable

    def residual(coefficients):
        v = np.zeros(problem.n_unknowns)
        for name, c in coefficients.items():
            j = problem.unknown_names.index(name)
            v[j] = c / problem.scale[j]
        return np.linalg.norm(structural @ v) / (np.linalg.norm(structural, 2) * np.linalg.norm(v))

    exact = advice.direction_coefficients(text, problem, structural)
    assert set(exact) == {"alpha6", "tool_y"} and exact["tool_y"] == 1.0
    assert exact["alpha6"] == pytest.approx(0.00667, rel=1e-3)
    assert residual(exact) < 1e-12 < 1e-6 < residual({"alpha6": 0.00667, "tool_y": 1.0})
    assert advice.direction_coefficients("d4 - d2", problem, structural) == pytest.approx(
        {"d4": 1.0, "d2": -1.0}
    )
    for not_a_direction in ("a2", "d4 - zz9", "length scale (all lengths)", "two words here"):
        assert advice.direction_coefficients(not_a_direction, problem, structural) is None


# -- identifiability ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "extra, expected",
    [
        (["--formulation", "plane-fit"], ["field '--formulation'", "'plane-fit'", *FORMULATIONS]),
        (["--rank-tolerance", "0"], ["field '--rank-tolerance'", "between 0 and 1", "got 0.0"]),
        (["--rank-tolerance=-1e-6"], ["field '--rank-tolerance'", "got -1e-06"]),
        (["--rank-tolerance", "1"], ["field '--rank-tolerance'", "got 1.0"]),
        (["--rank-tolerance", "nan"], ["field '--rank-tolerance'", "got nan"]),
    ],
)
def test_identifiability_bad_option_is_one_line(extra, expected, gauge_case, capsys):
    _, paths = gauge_case
    code = cli.main(
        [
            "identifiability",
            str(paths["robot.yaml"]),
            str(paths["touches.csv"]),
            "--planes",
            str(paths["planes.yaml"]),
            *extra,
        ]
    )
    err = capsys.readouterr().err
    assert (
        code == 2 and err.count("\n") == 1 and err.startswith("planecal identifiability: error: ")
    ), err
    for text in expected:
        assert text in err, (text, err)


def test_identifiability_takes_a_valid_rank_tolerance(gauge_case, capsys):
    _, paths = gauge_case
    code = cli.main(
        [
            "identifiability",
            str(paths["robot.yaml"]),
            str(paths["touches.csv"]),
            "--planes",
            str(paths["planes.yaml"]),
            "--formulation",
            "aligned-difference",
            "--rank-tolerance",
            "1e-6",
        ]
    )
    assert code == 0 and "aligned-difference formulation" in capsys.readouterr().out


# -- predict ----------------------------------------------------------------------------------


def _rot(axis: int, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    T = np.eye(4)
    T[i, i], T[i, j], T[j, i], T[j, j] = c, -s, s, c
    return T


def _shift(x=0.0, y=0.0, z=0.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = x, y, z
    return T


def reference_tips(robot_file: dict, q_rows) -> np.ndarray:
    """Tip positions by plain 4x4 link matrices multiplied in a loop, read from the robot file."""
    unit = np.pi / 180.0 if robot_file["angle_unit"] == "deg" else 1.0
    tool = robot_file.get("tool", {})
    tips = []
    for q in q_rows:
        T = np.eye(4)
        for link, qi in zip(robot_file["links"], q):
            theta = (link.get("theta", 0.0) + qi) * unit
            alpha, beta = link["alpha"] * unit, link.get("beta", 0.0) * unit
            if robot_file["convention"] == "dh":
                A = (
                    _rot(2, theta)
                    @ _shift(z=link["d"])
                    @ _shift(x=link["a"])
                    @ _rot(0, alpha)
                    @ _rot(1, beta)
                )
            else:
                A = (
                    _rot(0, alpha)
                    @ _shift(x=link["a"])
                    @ _rot(1, beta)
                    @ _rot(2, theta)
                    @ _shift(z=link["d"])
                )
            T = T @ A
        tips.append(
            (T @ np.array([tool.get("x", 0.0), tool.get("y", 0.0), tool.get("z", 0.0), 1.0]))[:3]
        )
    return np.array(tips)


@pytest.mark.parametrize(
    "convention, angle_unit, to_file", [("dh", "deg", True), ("mdh", "rad", False)]
)
def test_predict_matches_an_independent_dh_implementation(
    convention, angle_unit, to_file, tmp_path, capsys
):
    rng = np.random.default_rng(7)
    deg = 180.0 / np.pi if angle_unit == "deg" else 1.0
    links = [
        {
            "a": float(rng.uniform(-300, 300)),
            "d": float(rng.uniform(-200, 200)),
            "alpha": float(rng.uniform(-np.pi, np.pi) * deg),
            "theta": float(rng.uniform(-0.3, 0.3) * deg),
        }
        for _ in range(5)
    ]
    links[2]["beta"] = float(0.05 * deg)  # a Hayati link (nearly parallel axes)
    robot_file = {
        "name": "test-arm",
        "convention": convention,
        "length_unit": "mm",
        "angle_unit": angle_unit,
        "links": links,
        "tool": {"x": 12.5, "y": -7.25, "z": 88.0},
    }
    (tmp_path / "robot.yaml").write_text(yaml.safe_dump(robot_file))
    q = rng.uniform(-np.pi, np.pi, (25, 5)) * deg
    rows = ["q1,q2,q3,q4,q5,note"] + [",".join(repr(float(v)) for v in row) + ",x" for row in q]
    (tmp_path / "joints.csv").write_text("\n".join(rows) + "\n")

    args = ["predict", tmp_path / "robot.yaml", tmp_path / "joints.csv"]
    args += ["-o", tmp_path / "tips.csv"] if to_file else []
    code = cli.main(list(map(str, args)))
    printed = capsys.readouterr()
    assert code == 0, printed.err
    text = (tmp_path / "tips.csv").read_text() if to_file else printed.out
    assert (
        text.splitlines()[0] == "note,x_mm,y_mm,z_mm"
    )  # the unit, and the input's other columns kept
    assert all(line.startswith("x,") for line in text.splitlines()[1:])
    predicted = np.loadtxt(text.splitlines()[1:], delimiter=",", usecols=(1, 2, 3))
    np.testing.assert_allclose(
        predicted, reference_tips(robot_file, q), rtol=0, atol=PREDICT_TOLERANCE
    )


# -- bad input ----------------------------------------------------------------------------------


def _edit_line(path: Path, line: int, edit) -> None:
    lines = path.read_text().splitlines()
    lines[line - 1] = edit(lines[line - 1])
    path.write_text("\n".join(lines) + "\n")


def _set_field(column: int, value: str):
    def edit(line):
        cells = line.split(",")
        cells[column] = value
        return ",".join(cells)

    return edit


def _keep_per_plane(count: dict):
    def edit(path: Path):
        lines = path.read_text().splitlines()
        seen = {}
        kept = [lines[0]]
        for line in lines[1:]:
            label = line.split(",")[0]
            seen[label] = seen.get(label, 0) + 1
            if seen[label] <= count.get(label, 10**9):
                kept.append(line)
        path.write_text("\n".join(kept) + "\n")

    return edit


def _tilt_gauge(path: Path):
    data = yaml.safe_load(path.read_text())
    data["gauges"] = [{"planes": ["X", "Z"], "distance": 200.0}]
    path.write_text(yaml.safe_dump(data, sort_keys=False))


# name: (files to edit -> edit, extra arguments, strings the one-line message must contain)
BAD_INPUTS = {
    "nan reading": (
        {"touches.csv": lambda p: _edit_line(p, 5, _set_field(3, "nan"))},
        [],
        ["touches.csv:5", "field 'q3'", "nan"],
    ),
    "non-numeric reading": (
        {"touches.csv": lambda p: _edit_line(p, 7, _set_field(2, "12deg"))},
        [],
        ["touches.csv:7", "field 'q2'", "not a number: '12deg'"],
    ),
    "wrong column count": (
        {"touches.csv": lambda p: _edit_line(p, 9, lambda s: s.rsplit(",", 1)[0])},
        [],
        ["touches.csv:9", "expected 7 columns"],
    ),
    "unknown plane label": (
        {"touches.csv": lambda p: _edit_line(p, 11, _set_field(0, "W"))},
        [],
        ["touches.csv:11", "field 'plane'", "'W'", "planes.yaml", "add it under 'planes:'"],
    ),
    "fewer than 3 touches on a plane": (
        {"touches.csv": _keep_per_plane({"Z2": 2})},
        [],
        ["touches.csv", "'Z2' has 2 touch(es)", "at least 3"],
    ),
    "empty touches file": (
        {"touches.csv": lambda p: p.write_text("")},
        [],
        ["touches.csv", "empty"],
    ),
    "empty planes file": (
        {"planes.yaml": lambda p: p.write_text("")},
        [],
        ["planes.yaml", "empty"],
    ),
    "gauge between non-parallel planes": (
        {"planes.yaml": _tilt_gauge},
        [],
        ["planes.yaml:", "gauges[0].planes", "not parallel"],
    ),
    "unknown solver": ({}, ["--solver", "newton9"], ["--solver", "'newton9'", "available: ", "lm"]),
    "unknown formulation": (
        {},
        ["--formulation", "plane-fit"],
        ["--formulation", "'plane-fit'", "point-to-plane"],
    ),
    "unknown free parameter": ({}, ["--free", "a1,zz9"], ["field '--free'", "zz9"]),
    "too few touches for the free parameters": (
        {"touches.csv": _keep_per_plane({"X": 3, "Y": 3, "Z": 3, "Z2": 3})},
        [],
        ["touches.csv", "record more touches"],
    ),
}


def _bad_case(case, tmp_path, name):
    _, paths = case
    edits, extra, expected = BAD_INPUTS[name]
    for file in ("robot.yaml", "planes.yaml", "touches.csv"):
        shutil.copy(paths[file], tmp_path / file)
    for file, edit in edits.items():
        edit(tmp_path / file)
    argv = [
        "calibrate",
        str(tmp_path / "robot.yaml"),
        str(tmp_path / "touches.csv"),
        "--planes",
        str(tmp_path / "planes.yaml"),
        "-o",
        str(tmp_path / "out.yaml"),
        "--report",
        str(tmp_path / "report"),
        *extra,
    ]
    return argv, expected


def _assert_refused(code, err, expected, tmp_path):
    assert code != 0
    assert err.count("\n") == 1 and err.startswith("planecal calibrate: error: "), err
    assert "Traceback" not in err
    for text in expected:
        assert text in err, (text, err)
    assert not (tmp_path / "out.yaml").exists() and not (tmp_path / "report").exists()
    assert not list(tmp_path.glob(".out.yaml.*"))  # no temporary file left behind


@pytest.mark.parametrize("name", BAD_INPUTS)
def test_bad_input_is_one_line_and_writes_nothing(name, gauge_case, tmp_path, capsys):
    argv, expected = _bad_case(gauge_case, tmp_path, name)
    code = cli.main(argv)
    _assert_refused(code, capsys.readouterr().err, expected, tmp_path)


def test_collapsing_backend_is_refused_and_writes_nothing(no_gauge_case, tmp_path, capsys):
    if "lstsq" not in solvers.available():
        pytest.skip("the lstsq back-end is not registered")
    _, paths = no_gauge_case
    out = tmp_path / "out.yaml"
    code = cli.main(
        [
            "calibrate",
            *map(
                str, (paths["robot.yaml"], paths["touches.csv"], "--planes", paths["planes.yaml"])
            ),
            *("--solver", "lstsq", "--formulation", "aligned-difference", "--free", "all"),
            *("-o", str(out), "--report", str(tmp_path / "report")),
        ]
    )
    expected = ["'lstsq' ended collapsed", "Fix:", "gauge"]
    _assert_refused(code, capsys.readouterr().err, expected, tmp_path)


@pytest.mark.parametrize("name", ["nan reading", "unknown solver"])
def test_bad_input_through_the_command_line(name, gauge_case, tmp_path):
    argv, expected = _bad_case(gauge_case, tmp_path, name)
    run = planecal(*argv)
    _assert_refused(run.returncode, run.stderr, expected, tmp_path)


def test_predict_bad_joints_file(gauge_case, tmp_path, capsys):
    _, paths = gauge_case
    joints = tmp_path / "joints.csv"
    shutil.copy(paths["test_joints.csv"], joints)
    _edit_line(joints, 4, lambda s: s.rsplit(",", 1)[0])
    code = cli.main(
        ["predict", str(paths["robot.yaml"]), str(joints), "-o", str(tmp_path / "out.yaml")]
    )
    err = capsys.readouterr().err
    assert code != 0 and "Traceback" not in err
    assert err.count("\n") == 1 and "joints.csv:4" in err and "columns" in err
    assert not (tmp_path / "out.yaml").exists()


def test_the_console_script_runs_main_then_freezes_its_objects_for_the_exit(monkeypatch, capsys):
    """``planecal`` (cli.entry) returns main's exit code, its objects then frozen so that the
    interpreter's collection at shutdown skips them."""
    monkeypatch.setattr(sys, "argv", ["planecal", "configs"])
    gc.unfreeze()
    try:
        assert cli.entry() == 0 and "paper_simulation" in capsys.readouterr().out
        assert gc.get_freeze_count() > 0
    finally:
        gc.unfreeze()


def test_a_folder_named_like_a_built_in_robot_does_not_shadow_it(tmp_path, monkeypatch, capsys):
    """Users name folders after their robots: in a working folder holding one called ``ur5``, the
    built-in ur5 still loads, and building the calibrate command's help (which lists the
    built-ins) does not trip over the folder."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "ur5").mkdir()
    assert load_robot("ur5").name == "ur5"
    with pytest.raises(SystemExit) as exit_:
        cli.main(["calibrate", "--help"])
    assert exit_.value.code == 0 and "ur5 (mm, deg)" in " ".join(capsys.readouterr().out.split())
