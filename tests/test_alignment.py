"""Held-out position metrics that cannot flatter: the joint alignment over
exactly what plane data cannot fix (fitted on configurations apart from the
test set) ignores any move along those directions and sees every
identifiable error; raw errors and per-class parameter errors beside it."""

import numpy as np
import pytest

from planecal import solvers
from planecal.experiments import metrics
from planecal.models.identifiability import identifiable_problem
from planecal.models.simulate import paper_spec, simulate


def fitted(gauge: bool):
    ds = simulate(
        paper_spec(
            gauge=gauge, seed=5, touches_per_plane=25, encoder_noise=1e-5, test_configurations=60
        )
    )
    problem, full, _ = identifiable_problem(ds.nominal, ds.planes, ds.touches, "point-to-plane")
    return ds, full, solvers.get_solver("lm").solve(problem).robot


def moved(robot, **changes):
    p = robot.parameters.copy()
    names = robot.parameter_names
    for name, delta in changes.items():
        p[names.index(name)] += delta
    return robot.with_parameters(p)


def scaled(robot, s):
    return robot.with_parameters(np.where(robot.is_length, s * robot.parameters, robot.parameters))


@pytest.mark.parametrize("gauge", [False, True])
def test_moving_along_an_unidentifiable_direction_leaves_the_metric_unchanged(gauge):
    ds, full, estimate = fitted(gauge)

    def score(robot):
        return metrics.identifiable_position_rms(full, robot, ds.actual, ds.test_q, ds.align_q)

    base = score(estimate)
    assert 1e-3 < base < 0.05
    moves = [
        moved(estimate, d1=5.0),
        moved(estimate, d1=-5.0),
        moved(estimate, d2=3.0, d3=-3.0),
        moved(estimate, alpha6=0.05),
    ]
    if not gauge:  # the length scale is free only without a gauge
        moves += [scaled(estimate, 0.97), scaled(estimate, 1.05)]
    for robot in moves:
        assert score(robot) == pytest.approx(base, rel=1e-6, abs=1e-9)


def test_an_identifiable_error_raises_the_metric():
    """With a gauge, shrinking every length by 3 % is an error the data fix: it shows, as does an
    error of one identifiable parameter; the raw and scale figures beside it see the shrink."""
    ds, full, estimate = fitted(gauge=True)

    def score(robot):
        return metrics.identifiable_position_rms(full, robot, ds.actual, ds.test_q, ds.align_q)

    base = score(estimate)
    assert score(scaled(estimate, 0.97)) > 100 * base
    assert score(moved(estimate, a2=0.5)) > 5 * base
    shrunk = scaled(estimate, 0.97)
    assert metrics.length_scale_error(shrunk, ds.actual, ds.test_q) == pytest.approx(
        -0.03, abs=1e-3
    )
    raw = metrics.translation_removed_rms(estimate, ds.actual, ds.test_q, ds.align_q)
    assert metrics.translation_removed_rms(shrunk, ds.actual, ds.test_q, ds.align_q) > 10 * raw
    # d1 is a pure translation along z: removing the translation removes it from the raw error too
    assert metrics.translation_removed_rms(
        moved(estimate, d1=5.0), ds.actual, ds.test_q, ds.align_q
    ) == pytest.approx(raw, rel=1e-9)


def test_exact_identification_scores_at_the_floor():
    """Noise-free paper data, the paper's aligned differences: the alignment leaves nothing
    (the old metric's ~1e-3 mm floor came from its own linearisation)."""
    ds = simulate(paper_spec(seed=0, probe_step=1e-9, test_configurations=60))
    problem, full, _ = identifiable_problem(ds.nominal, ds.planes, ds.touches, "aligned-difference")
    estimate = solvers.get_solver("lm").solve(problem).robot
    assert (
        metrics.identifiable_position_rms(full, estimate, ds.actual, ds.test_q, ds.align_q) < 2e-4
    )


def test_parameter_error_per_class_in_length_units_and_mrad():
    ds, full, _ = fitted(gauge=True)
    errors = metrics.identifiable_parameter_error(full, moved(ds.actual, a2=0.2), ds.actual)
    assert errors["param_error_lengths"] == pytest.approx(0.2, rel=0.05)  # a2 is identifiable
    assert errors["param_error_angles"] < 1e-3 * errors["param_error_lengths"] * 1e3
    errors = metrics.identifiable_parameter_error(full, moved(ds.actual, alpha2=1e-3), ds.actual)
    assert errors["param_error_angles"] == pytest.approx(1.0, rel=0.05)  # mrad
    assert errors["param_error_lengths"] < 0.05


def test_a_free_scale_is_aligned_in_one_step_to_the_optimum(monkeypatch):
    """Without a gauge the alignment fits a length scale: in (s c, t, s) a length move is linear,
    so the first Gauss-Newton step lands on the optimum and the second confirms it; the aligned
    sum of squares is scipy's least-squares optimum over (c, t, s)."""
    from scipy.optimize import least_squares

    from planecal.experiments import alignment
    from planecal.models.kinematics import forward_kinematics

    ds, full, estimate = fitted(gauge=False)
    steps = []
    real_step = alignment._Alignment.step
    monkeypatch.setattr(
        alignment._Alignment,
        "step",
        lambda self, *args: steps.append(self.with_scale) or real_step(self, *args),
    )
    for robot in (estimate, scaled(moved(estimate, d1=5.0, d2=3.0, d3=-3.0), 1.04)):
        steps.clear()
        aligned = alignment.aligned_tips(full, robot, ds.actual, ds.align_q, ds.align_q)
        assert steps == [True, True]
        moves, _ = alignment._moves(full)
        target = forward_kinematics(ds.actual, ds.align_q)

        def residual(x, robot=robot, moves=moves, target=target):
            tips = forward_kinematics(robot, ds.align_q, robot.parameters + moves @ x[:-4])
            return (x[-1] * tips + x[-4:-1] - target).ravel()

        best = least_squares(
            residual,
            np.r_[np.zeros(moves.shape[1] + 3), 1.0],
            jac="3-point",
            x_scale="jac",
            xtol=1e-15,
            ftol=1e-15,
            gtol=1e-15,
        )
        assert np.sum((aligned - target) ** 2) == pytest.approx(2 * best.cost, rel=1e-10)


def test_min_norm_lstsq_is_numpys_lstsq_to_the_bit():
    from planecal.models.numerics import min_norm_lstsq

    rng = np.random.default_rng(7)
    for trial in range(200):
        m, n = [(600, 8), (60, 5), (4, 9), (7, 7)][trial % 4]
        A = rng.normal(size=(m, n)) * 10.0 ** rng.uniform(-6, 3)
        if trial % 3 == 0:  # exactly dependent columns: the rank cut decides
            A[:, -1] = A[:, 0] - 2.0 * A[:, 1]
        b = rng.normal(size=m)
        assert np.array_equal(min_norm_lstsq(A, b), np.linalg.lstsq(A, b, rcond=None)[0])


def test_step_matrices_place_the_translation_after_each_cases_own_moves():
    """Seven columns are four moves and a translation, or three moves, a translation and a scale:
    cases sharing a shape need not share where the translation's identity goes."""
    from types import SimpleNamespace

    from planecal.experiments import alignment

    cases = [
        SimpleNamespace(D=np.zeros((24, moves)), with_scale=scale, shape=(30, moves + 3 + scale))
        for moves, scale in ((4, False), (3, True))
    ]
    alignment._step_matrices(cases)
    for case in cases:
        moves = case.D.shape[1]
        assert np.array_equal(case.A[:, moves : moves + 3], np.tile(np.eye(3), (10, 1)))


@pytest.mark.parametrize(
    "gauge, touched",
    [
        (True, {"d1", "d2", "d3", "alpha6"}),
        (False, {"d1", "a2", "d2", "a3", "d3", "d4", "a6", "d6", "alpha6"}),
    ],
)
def test_the_alignments_moves_span_what_planes_cannot_fix_touching_only_its_parameters(
    gauge, touched
):
    """Whatever orthonormal basis of the unidentifiable directions the SVD returns (here mixed by
    a random rotation), the moves span the same space and touch only the parameters those
    directions involve (d1; the d2/d3 split; alpha6, which no tip on the last axis feels; with the
    scale free, the lengths it scales together): the alignment's passes need only their columns."""
    from planecal.experiments import alignment

    _, full, _ = fitted(gauge)
    _, null = alignment.identifiable_basis(full)
    mixed = null @ np.linalg.qr(np.random.default_rng(2).normal(size=(null.shape[1],) * 2))[0]
    moves = alignment._sparse_basis(mixed)
    assert np.linalg.matrix_rank(moves) == null.shape[1]
    assert np.allclose(null @ (null.T @ moves), moves, atol=1e-12)
    assert {full.free_names[k] for k in np.flatnonzero(moves.any(axis=1))} == touched
