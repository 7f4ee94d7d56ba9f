"""Three-way identifiability (identified / weakly identified / unidentifiable) and Hayati's beta for
near-parallel consecutive axes, as calibrate applies them."""

import numpy as np
import pytest
from test_long_chains import logical_lines

from planecal import cli
from planecal.calibration.flow import calibrate
from planecal.models.build import build_problem
from planecal.models.identifiability import (
    _format_direction,
    classify,
    identifiable_problem,
    robot_block,
)
from planecal.models.kinematics import forward_kinematics, make_robot
from planecal.models.parallel_axes import near_parallel_joints, with_beta
from planecal.models.priors import PriorScales
from planecal.models.robots import load_robot
from planecal.models.simulate import paper_spec, simulate
from planecal.solvers import get_solver

RECALIBRATION_TOLERANCE = 1.0  # mm: the acceptance


@pytest.fixture(scope="module")
def few_touches():
    """PUMA with a gauge, 15 touches per plane, realistic encoder noise and probe repeatability."""
    return simulate(
        paper_spec(
            gauge=True, touches_per_plane=15, encoder_noise=1e-4, probe_repeatability=0.02, seed=0
        )
    )


def lengths(robot) -> dict[str, float]:
    return {
        n: v
        for n, v, is_length in zip(robot.parameter_names, robot.parameters, robot.is_length)
        if is_length
    }


def largest_move(before, after) -> tuple[str, float]:
    old, new = lengths(before), lengths(after)
    name = max(old, key=lambda n: abs(new[n] - old[n]))
    return name, new[name] - old[name]


def test_near_parallel_joints_in_both_conventions():
    assert [
        (j.row, j.joints, j.held) for j in near_parallel_joints(load_robot("puma560-paper"))
    ] == [(2, (2, 3), "d2")]
    assert [j.held for j in near_parallel_joints(load_robot("ur5"))] == ["d2", "d3"]
    # modified DH: row i twists joint i-1's axis into joint i's; the first joint's d is held
    links = [
        dict(alpha=0.0),
        dict(alpha=-np.pi / 2),
        dict(a=431.8, d=149.1, alpha=np.pi - 0.01),
        dict(a=20.3, d=433.1, alpha=-np.pi / 2),
        dict(alpha=0.1),
    ]
    mdh = make_robot("arm", "mdh", links)
    assert [(j.row, j.joints, j.held) for j in near_parallel_joints(mdh)] == [
        (3, (2, 3), "d2")
    ]  # 0.1 rad: kept DH
    assert (
        near_parallel_joints(mdh, PriorScales(angle=0.034))[-1].row == 5
    )  # the threshold is 3 prior scales
    switched = with_beta(mdh, near_parallel_joints(mdh))
    assert switched.parameter_names.count("beta3") == 1 and len(switched.parameter_names) == 21
    q = np.random.default_rng(0).uniform(-np.pi, np.pi, (20, 5))
    np.testing.assert_allclose(
        forward_kinematics(switched, q), forward_kinematics(mdh, q), atol=1e-12
    )


def test_recalibrating_a_calibrated_puma_moves_no_length_by_a_millimetre(few_touches):
    ds = few_touches
    # a robot calibrated in plain DH, as before Hayati's beta: axes 2 and 3 now slightly
    # non-parallel
    first = get_solver("lm").solve(build_problem(ds.nominal, ds.planes, ds.touches)).robot
    assert 1e-4 < abs(first.alpha[1]) < 0.06
    # plain DH again: d2 and d3 both look identifiable and swing by tens to hundreds of mm
    plain = (
        get_solver("lm")
        .solve(identifiable_problem(first, ds.planes, ds.touches, "point-to-plane")[0])
        .robot
    )
    assert abs(largest_move(first, plain)[1]) > 10.0
    again = calibrate(first, ds.planes, ds.touches)
    assert [j.held for j in again.hayati] == ["d2"] and "d2" not in again.problem.free_names
    name, move = largest_move(first, again.result.robot)
    assert abs(move) < RECALIBRATION_TOLERANCE, (name, move)
    # and a robot calibrated with Hayati's beta (it carries beta2) is a fixed point
    once = calibrate(ds.nominal, ds.planes, ds.touches).result.robot
    assert np.isfinite(once.beta[1])
    name, move = largest_move(once, calibrate(once, ds.planes, ds.touches).result.robot)
    assert abs(move) < RECALIBRATION_TOLERANCE, (name, move)


def test_few_touches_hold_the_weakly_identified_parameters(few_touches, paper_data_gauge):
    ds = few_touches
    c = calibrate(ds.nominal, ds.planes, ds.touches, free="identifiable")
    assert c.weak, (
        "15 touches per plane with 0.1 mm noise leave some directions weaker than the prior"
    )
    for w in c.weak:
        assert w.sigma > w.prior and w.name not in c.problem.free_names
    assert c.classification.weak == [] and c.classification.n_identified == c.problem.n_params
    # freeing them back shows why: their directions are weak at the fit's noise
    free = c.problem.free_names + [w.name for w in c.weak]
    wider = build_problem(c.nominal, ds.planes, ds.touches, free=free)
    x = get_solver("lm").solve(wider).x
    weak = classify(robot_block(wider, x), c.judged_noise.sigma).weak
    assert weak and all(w.sigma > 1 for w in weak)
    # the default may choose a MAP fit for so few touches: then the prior damps them, and says so
    auto = calibrate(ds.nominal, ds.planes, ds.touches)
    if auto.problem.ridge.any():
        assert auto.weak == [] and auto.classification.weak
    # enough touches: nothing is weak
    assert (
        calibrate(paper_data_gauge.nominal, paper_data_gauge.planes, paper_data_gauge.touches).weak
        == []
    )


def test_the_summary_lists_weak_parameters_and_counts_only_what_is_identified(
    few_touches, tmp_path, capsys
):
    paths = few_touches.write(tmp_path / "puma")
    inputs = [
        str(paths["robot.yaml"]),
        str(paths["touches.csv"]),
        "--planes",
        str(paths["planes.yaml"]),
    ]
    assert cli.main(["calibrate", *inputs, "--free", "identifiable"]) == 0
    out = capsys.readouterr().out
    assert (
        "Hayati: axes of joints 2 and 3 are near-parallel" in out and "d2 is held at nominal" in out
    )
    line = next(text for text in logical_lines(out) if text.startswith("weakly identified"))
    assert "held at nominal:" in line and " > prior 2 mm" in line
    ur5 = simulate(
        paper_spec(robot="ur5", gauge=True, touches_per_plane=15, encoder_noise=1e-4, seed=0)
    )
    paths = ur5.write(tmp_path / "ur5")
    assert (
        cli.main(
            [
                "calibrate",
                str(paths["robot.yaml"]),
                str(paths["touches.csv"]),
                "--planes",
                str(paths["planes.yaml"]),
                "--free",
                "all",
            ]
        )
        == 0
    )
    out = "\n".join(logical_lines(capsys.readouterr().out))
    assert "identified 27 parameters" not in out
    # counted on the robot as given, as planecal identifiability counts them: d4 - d2 and d4 - d3
    # of the parallel axes among its 7 unidentifiable directions; the fit holds d2 and d3 (Hayati)
    assert (
        "identified 20 of the 27 robot parameters' directions, 0 weakly identified, "
        "7 unidentifiable (the robot as given"
        in out
        and "fitted 27 of the 29 parameters (with Hayati's beta2, beta3): 5 of their directions "
        "unidentifiable"
        in out
    )


def test_direction_text_never_writes_a_coefficient_of_one():
    assert _format_direction(np.array([0.99995, -1.0, 1e-9]), ["d2", "d3", "a1"]) == "d3 - d2"
    assert _format_direction(np.array([0.5, 1.0, 0.01]), ["a5", "d5", "a1"], 0.05) == "0.5 a5 + d5"


def test_the_counts_of_the_robot_as_given_take_the_calibrations_linearisation(
    few_touches, monkeypatch
):
    """A PUMA calibrated with Hayati's beta added on joints 2-3: the summary's three-way counts
    are of the robot as given (no beta), whose all-free problem at nominal is the calibration's
    less the beta columns; they take its triangle, so no QR pass over the touches runs, and count
    what a fresh analysis of the robot as given counts."""
    from planecal.calibration import findings
    from planecal.models.problem import Problem

    data = few_touches
    calibration = calibrate(data.nominal, data.planes, data.touches)
    assert any(joint.added_beta for joint in calibration.hayati)
    passes, factor = [], Problem._factor
    monkeypatch.setattr(
        Problem,
        "_factor",
        lambda self, x, triangular: passes.append(triangular) or factor(self, x, triangular),
    )
    counted, source = findings.three_way(calibration)
    assert True not in passes
    monkeypatch.undo()
    fresh, fresh_source = findings.robot_three_way(
        findings.given_robot(calibration),
        data.planes,
        data.touches,
        calibration.problem.formulation,
        priors=calibration.prior_scales,
    )
    assert source == fresh_source
    assert counted.counts_text() == fresh.counts_text()
    assert (counted.minimal_set, counted.unidentifiable) == (
        fresh.minimal_set,
        fresh.unidentifiable,
    )
    assert counted.noise == pytest.approx(fresh.noise, rel=1e-9)
    assert np.allclose(counted.singular_values, fresh.singular_values, rtol=1e-9)
