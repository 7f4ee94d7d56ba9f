"""Scoring, separate from solving: every back-end's result is scored by these same functions."""

from __future__ import annotations

import functools

import numpy as np

from planecal.experiments.alignment import aligned_tips, identifiable_basis, scale_observable
from planecal.models.chain import Readings
from planecal.models.data import TouchSet
from planecal.models.design import aligned_tip_sensitivity
from planecal.models.kinematics import Robot, forward_kinematics, joint_jacobian, tip_jacobian
from planecal.models.noise import NoiseModel
from planecal.models.numerics import fit_plane, project_out, rms
from planecal.models.planes import plane_groups, touch_rows
from planecal.models.problem import Problem
from planecal.models.tips import Tips, parameter_columns, plane_deviations, structure_of


def position_errors(estimated: Robot, actual: Robot, q, tips=forward_kinematics) -> np.ndarray:
    """Tip position error (m, 3) of the estimated model against the actual robot (``tips``: a
    :class:`Tips` where the metrics of one result share their passes)."""
    return tips(estimated, q) - tips(actual, q)


def identifiable_position_rms(
    problem_all: Problem, estimated: Robot, actual: Robot, q, align_q=None, tips=None, aligned=None
) -> float:
    """RMS tip position error on ``q`` after the alignment of :func:`aligned_tips` fitted on
    ``align_q`` (configurations apart from ``q``; default ``q`` itself): the part of the position
    error that calibration from these touches is answerable for.  ``tips``: a :class:`Tips`;
    ``aligned``: the aligned tips where :func:`aligned_tips_many` gave them."""
    if aligned is None:
        aligned = aligned_tips(
            problem_all, estimated, actual, q if align_q is None else align_q, q, tips
        )
    return rms(aligned - (tips or forward_kinematics)(actual, q))


def translation_removed_rms(
    estimated: Robot, actual: Robot, q, align_q, tips=forward_kinematics
) -> float:
    """RMS raw tip error on ``q`` after removing the mean translation found on ``align_q``."""
    shift = np.mean(tips(actual, align_q) - tips(estimated, align_q), axis=0)
    return rms(position_errors(estimated, actual, q, tips) + shift)


def identifiable_parameter_error(
    problem_all: Problem, estimated: Robot, actual: Robot, tips=forward_kinematics
) -> dict[str, float]:
    """Error of the identified parameters on the identifiable subspace, absolute (scaled units:
    length units, angles times reach) and relative to the size of the induced error there, and
    per class: the norm of its length components (length unit) and of its angle components
    (mrad), so that neither class hides behind the other's scale.
    ``problem_all`` must have every robot parameter free.  Where the length scale is
    unobservable the estimate's lengths are first scaled to the truth's overall scale (exactly;
    the projector removes the scale direction only to first order)."""
    V, _ = identifiable_basis(problem_all)
    P = V @ V.T
    nominal = problem_all.p0
    p = estimated.parameters.copy()
    if not scale_observable(problem_all):
        scale = 1.0 + length_scale_error(estimated, actual, problem_all.touches.q, tips)
        if scale > 0:  # (a collapsed estimate has scale 0)
            p[estimated.is_length] /= scale
    error = P @ ((p - actual.parameters) / problem_all.param_scale)
    induced = (actual.parameters - nominal) / problem_all.param_scale
    abs_err = float(np.linalg.norm(error))
    physical = error * problem_all.param_scale
    lengths = problem_all.robot.is_length
    return {
        "param_error": abs_err,
        "param_error_rel": abs_err / max(float(np.linalg.norm(P @ induced)), 1e-300),
        "param_error_lengths": float(np.linalg.norm(physical[lengths])),
        "param_error_angles": 1e3 * float(np.linalg.norm(physical[~lengths])),
    }


# -- the paper's Table 3 and held-out plane deviations ------------------------------------------
#
# Sect. 5: "Considering the positions reported by the calibrated model as the reference positions
# of the constraint planes, the accuracy comparisons based on the test points are given in
# Table 3."  So the reference of each plane is where the *calibrated* model puts it (fitted to
# the calibration touches: the known normal with the mean offset, or a best-fit plane where the
# normal is unknown); dx of a test touch on the plane perpendicular to the base x axis is the x
# component of its predicted tip minus that reference x, with the uncalibrated (before) or the
# calibrated (after) model.  Planes not perpendicular to a base axis do not enter Table 3.

AXES = "xyz"
TABLE3_STAGES = ("before", "after")
TABLE3_STATS = ("avg", "stdev", "max")


def axis_of(normal, tolerance: float = 1e-9) -> int | None:
    """Index of the base axis a unit normal is parallel to, or None."""
    normal = np.asarray(normal, dtype=float)
    k = int(np.argmax(np.abs(normal)))
    return k if abs(normal[k]) > 1 - tolerance else None


def reference_planes(
    robot: Robot, touches: TouchSet, planes, tips=forward_kinematics
) -> dict[str, tuple[np.ndarray, float]]:
    """Each touched plane ``{label: (unit normal, offset)}`` as ``robot`` places it from
    ``touches``: the known normal of ``planes`` (a PlaneSet) with the mean offset, or the
    best-fit plane where the normal is unknown."""
    tips = tips(robot, touches.q)
    out = {}
    for label in dict.fromkeys(touches.labels):
        rows = tips[touches.labels == label]
        normal = planes.planes[label].normal
        if normal is None:
            normal = fit_plane(rows)[0]
        out[label] = (np.asarray(normal, dtype=float), float((rows @ normal).mean()))
    return out


def axis_deviations(robot: Robot, touches: TouchSet, reference) -> np.ndarray:
    """Deviation of each touch's predicted tip from its reference plane, as the component along
    the plane's base axis (sign of +x/+y/+z) for aligned planes, else along the normal."""
    deviation = plane_deviations(robot, touches, reference)
    sign = np.array(
        [
            np.sign(reference[label][0][axis_of(reference[label][0])])
            if axis_of(reference[label][0]) is not None
            else 1.0
            for label in touches.labels
        ]
    )
    return deviation * sign


def table3_statistics(
    before: Robot, after: Robot, test_touches: TouchSet, reference, tips=None
) -> dict[str, float]:
    """The paper's Table 3 on test touches: avg, stdev and max of |dx|, |dy|, |dz| before and after
    calibration, against ``reference`` planes (see :func:`reference_planes`); NaN where no test
    touch lies on a plane perpendicular to that axis.  Keys ``before_avg_dx`` ...
    ``after_max_dz``."""
    out = {
        f"{stage}_{stat}_d{a}": float("nan")
        for stage in TABLE3_STAGES
        for stat in TABLE3_STATS
        for a in AXES
    }
    if not len(test_touches):
        return out
    axis = np.empty(len(test_touches), dtype=int)
    for label, rows in (tips.touch_rows if isinstance(tips, Tips) else touch_rows)(
        test_touches
    ).items():
        k = axis_of(reference[label][0])
        axis[rows] = -1 if k is None else k
    for stage, robot in zip(TABLE3_STAGES, (before, after)):
        deviation = np.abs(plane_deviations(robot, test_touches, reference, tips))
        for k, a in enumerate(AXES):
            values = deviation[axis == k]
            if len(values):
                out[f"{stage}_avg_d{a}"] = float(values.mean())
                out[f"{stage}_stdev_d{a}"] = float(values.std(ddof=1)) if len(values) > 1 else 0.0
                out[f"{stage}_max_d{a}"] = float(values.max())
    return out


def heldout_deviation(
    robot: Robot, test_touches: TouchSet, reference, tips=None
) -> tuple[float, float]:
    """RMS and max |deviation| of held-out touches from the reference planes (NaN if none)."""
    if not len(test_touches):
        return float("nan"), float("nan")
    deviation = plane_deviations(robot, test_touches, reference, tips)
    return rms(deviation), float(np.abs(deviation).max())


def length_scale_error(estimated: Robot, actual: Robot, q, tips=forward_kinematics) -> float:
    """Relative error of the overall length scale, s - 1, from the distances between the tips
    of consecutive configurations ``q``: s = sum(d_est d_act) / sum(d_act^2).  Distances ignore
    what plane data cannot fix anyway (the base height d1, the d2/d3 split, alpha6), so this is
    the scale error alone, which no plane data can fix without a gauge."""
    est, act = (
        np.linalg.norm(np.diff(tips(robot, q), axis=0), axis=1) for robot in (estimated, actual)
    )
    return float(est @ act / (act @ act) - 1.0)


def induced_in_free_set(
    problem_all: Problem, induced, free_names, iterations: int = 8
) -> np.ndarray:
    """The induced parameter errors (physical units, every parameter) expressed in the free set:
    moved along the directions the data cannot identify until the parameters held at nominal are
    zero, which is what an exact identification with that free set recovers (e.g. d2 takes up
    d2 + d3 when d3 is held).  Compare it with the identified errors, parameter by parameter.
    Where the length scale is unobservable it is applied exactly (all lengths times s) and the
    other unidentifiable directions linearly, solved by Newton's method."""
    _, null = identifiable_basis(problem_all)
    scale = problem_all.param_scale
    fixed = [j for j, name in enumerate(problem_all.free_names) if name not in set(free_names)]
    if not fixed or not null.shape[1]:
        return np.asarray(induced, dtype=float).copy()
    truth = problem_all.p0 + np.asarray(induced, dtype=float)
    is_length = problem_all.robot.is_length
    if scale_observable(problem_all):
        move = (
            null
            @ np.linalg.lstsq(
                null[fixed], -(truth - problem_all.p0)[fixed] / scale[fixed], rcond=None
            )[0]
        )
        return truth + move * scale - problem_all.p0
    ell = problem_all.length_direction()[: problem_all.n_params]
    ell /= np.linalg.norm(ell)
    u, _, _ = np.linalg.svd(null - np.outer(ell, ell @ null), full_matrices=False)
    others = u[:, : null.shape[1] - 1] * scale[:, None]  # the linear unidentifiable directions
    c, s = np.zeros(others.shape[1]), 1.0
    for _ in range(iterations):
        base = truth + others @ c
        p = np.where(is_length, s * base, base)
        f = (p - problem_all.p0)[fixed] / scale[fixed]
        J = (
            np.column_stack(
                [
                    np.where(is_length[:, None], s * others, others)[fixed],
                    np.where(is_length, base, 0.0)[fixed],
                ]
            )
            / scale[fixed, None]
        )
        step = np.linalg.lstsq(J, -f, rcond=None)[0]
        c, s = c + step[:-1], s + step[-1]
    base = truth + others @ c
    return np.where(is_length, s * base, base) - problem_all.p0


# -- statistical efficiency ---------------------------------------------------------------------
#
# The noise model is that of models.noise (encoder noise through the joint Jacobian, probe
# quantisation retract_step^2 / 12, repeatability^2), the simulator's by SimulationSpec.noise_model.
# Touches are independent, so the Fisher information of the point-to-plane model at the truth is
# F = J' W J with W = diag(1 / var_i), J the Jacobian of the signed plane distances with respect
# to [robot parameters, unknown plane parameters].  The plane parameters are nuisances: they are
# eliminated (Schur complement, i.e. projecting the whitened parameter columns off the plane
# columns).  The estimators hold the unidentifiable directions at nominal, so the bound is for the
# identifiable combinations V' theta (V the basis behind :func:`identifiable_parameter_error`,
# scaled units), with the rest held known: E |V'(theta_hat - theta)|^2 >= trace((V' F V)^-1).
# For the uniform quantisation error, which has no regular Fisher information, this is the bound
# of the Gaussian with the same variance, i.e. that of the best linear unbiased estimator.
# False triggers (outliers) are not part of the model.  The efficiency of a back-end over Monte
# Carlo seeds is this trace divided by its mean squared ``param_error`` (1 = attains the bound);
# the analytic efficiency divides it by the estimator's own predicted mean squared error
# (:func:`predicted_trace`).

ANALYTIC_MAX_TOUCHES = 5000  # the predicted covariance builds an (N x touches) noise map
AFFINE_IN_TIPS = (
    "aligned-difference",
    "point-to-plane",
    "weighted-point-to-plane",
)  # predicted_trace's


def touch_noise_variance(
    actual: Robot, touches: TouchSet, normals, noise: NoiseModel, Jq=None
) -> np.ndarray:
    """Variance of each touch's signed plane distance under ``noise``; ``normals`` (m, 3) are the
    true unit normals of the touches' planes; ``Jq``: the touches' joint Jacobian, where known."""
    if Jq is None:
        _, Jq = joint_jacobian(actual, touches.q)
    return noise.variance(Jq, normals)


def true_normals_of(touches: TouchSet, true_normals) -> np.ndarray:
    return np.array([true_normals[label] for label in touches.labels])


class Truth:
    """What the bound and the prediction of one trial share at the truth: the actual robot's tips
    and tip Jacobian on the touches (one pass) and the plane groups its problems start from;
    ``passes``: ``(tips, J, Jq)`` where :meth:`many` made them (``Jq``: the touches' joint
    Jacobian, for the noise variance; else None)."""

    def __init__(self, actual: Robot, touches: TouchSet, passes: tuple | None = None):
        self.actual, self.touches = actual, touches
        # the tip pass as the problems' own passes make it (on the touches' trig)
        self.tips, self.J, self.Jq = passes or (*tip_jacobian(actual, touches.readings), None)
        self.groups: dict[
            int, tuple
        ] = {}  # per PlaneSet (held): they depend on robot, planes and touches only

    @classmethod
    def many(cls, pairs) -> list[Truth]:
        """A :class:`Truth` of each ``(actual, touches)``, the actual robots of one structure in one
        pass of each kind, one parameter column each (the same bits as their passes alone,
        :mod:`.tips`)."""
        found: dict[int, Truth] = {}
        groups: dict[tuple, list[int]] = {}
        for k, (actual, _) in enumerate(pairs):
            groups.setdefault(structure_of(actual), []).append(k)
        for members in groups.values():
            readings = [pairs[k][1].readings for k in members]
            params, owner = parameter_columns(
                [pairs[k][0].parameters for k in members], [len(r) for r in readings]
            )
            together = Readings.joined(readings)
            tips, J = tip_jacobian(pairs[members[0]][0], together, params, owner)
            _, Jq = joint_jacobian(pairs[members[0]][0], together, params, owner)
            bounds = np.cumsum([0] + [len(r) for r in readings])
            for k, lo, hi in zip(members, bounds, bounds[1:]):
                found[k] = cls(*pairs[k], (tips[lo:hi], J[lo:hi], Jq[lo:hi]))
        return [found[k] for k in range(len(pairs))]

    def of(self, actual: Robot, touches: TouchSet) -> Truth:
        """This pass where it is of ``actual`` on ``touches``, else a new one."""
        return self if actual is self.actual and touches is self.touches else Truth(actual, touches)

    def problem(self, planes, formulation: str, free_names, ridge=None, noise=None) -> Problem:
        known = self.groups.get(id(planes))
        groups = known[0] if known else plane_groups(self.actual, planes, self.touches, self.tips)
        truth = Problem(
            self.actual,
            planes,
            self.touches,
            formulation,
            list(free_names),
            ridge,
            None,
            groups,
            noise=noise,
        )
        self.groups[id(planes)] = truth.groups, planes
        return truth

    def jacobian(self, truth: Problem) -> np.ndarray:
        """``truth.jacobian(truth.x0)`` from the shared pass (x0 moves no parameter)."""
        return truth.residual_jacobian_at_tips(truth.x0, self.tips, self.J)[1]


def cramer_rao_trace(
    problem_all: Problem,
    actual: Robot,
    touches: TouchSet,
    planes,
    true_normals,
    noise: NoiseModel,
    variance=None,
    truth_pass: Truth | None = None,
) -> float:
    """Cramér-Rao bound on E|param_error|^2 (scaled units squared) for the identifiable parameter
    combinations of ``problem_all``, from the point-to-plane Fisher information at the truth
    (``actual`` robot, ``planes`` as the user knows them: known normals/offsets, gauges).
    ``true_normals`` maps each plane label to its true unit normal; ``variance``: the touches'
    :func:`touch_noise_variance`, where known; ``truth_pass``: the trial's :class:`Truth`."""
    covariance = _cramer_rao_covariance(
        problem_all, actual, touches, planes, true_normals, noise, variance, truth_pass
    )
    return float("inf") if covariance is None else float(np.trace(covariance))


def _cramer_rao_covariance(
    problem_all, actual, touches, planes, true_normals, noise, variance=None, truth_pass=None
) -> np.ndarray | None:
    """The bound's covariance (r, r) of the identifiable combinations (:func:`cramer_rao_trace`'s
    arguments), None where the data carry no information on one of them."""
    truth_pass = truth_pass.of(actual, touches) if truth_pass else Truth(actual, touches)
    truth = truth_pass.problem(planes, "point-to-plane", actual.parameter_names)
    J = truth_pass.jacobian(truth)
    k = truth.n_params
    Jp = J[:, :k] / truth.param_scale * problem_all.param_scale
    if variance is None:
        variance = touch_noise_variance(
            actual, touches, true_normals_of(touches, true_normals), noise
        )
    weight = 1.0 / np.sqrt(variance)
    Jp = project_out(Jp * weight[:, None], J[:, k:] * weight[:, None])
    V, _ = identifiable_basis(problem_all)
    A = Jp @ V
    try:
        return np.linalg.inv(A.T @ A)
    except np.linalg.LinAlgError:  # the data carry no information on some identifiable direction
        return None


def predicted_tip_rms(
    problem_all: Problem,
    actual: Robot,
    touches: TouchSet,
    planes,
    true_normals,
    noise: NoiseModel,
    q,
    align_q,
    variance=None,
    truth_pass: Truth | None = None,
) -> float:
    """The RMS tip error on ``q`` that the Cramér-Rao bound predicts for the position metric
    (:func:`identifiable_position_rms`, aligned on ``align_q``): sqrt of the mean over ``q`` of
    trace(G_j C G_j'), C the bound's covariance (:func:`cramer_rao_trace`'s arguments) and G_j the
    first-order aligned tip error per identifiable combination at the truth
    (:func:`planecal.models.design.aligned_tip_sensitivity`); inf where C is."""
    covariance = _cramer_rao_covariance(
        problem_all, actual, touches, planes, true_normals, noise, variance, truth_pass
    )
    if covariance is None:
        return float("inf")
    V, null = identifiable_basis(problem_all)
    G = aligned_tip_sensitivity(
        actual, problem_all.param_scale, V, null, not scale_observable(problem_all), q, align_q
    )
    return float(np.sqrt(np.mean(np.einsum("nki,ij,nkj->n", G, covariance, G))))


def predicted_trace(
    problem: Problem,
    problem_all: Problem,
    actual: Robot,
    true_normals,
    noise: NoiseModel,
    variance=None,
    truth_pass: Truth | None = None,
) -> float:
    """The mean squared ``param_error`` that ``problem``'s estimator (its formulation, free set and
    ridge, linearised at the truth) predicts under ``noise``: E|V' E dx|^2 with dx = -(J'J +
    Lambda)^-1 J' M e, M the map from the touches' plane-distance noise e (standardised) to the
    residuals, E placing the free parameters among all.  Exact for any noise of those second
    moments (the estimator is linear to first order); NaN above ANALYTIC_MAX_TOUCHES touches.
    ``variance``: the touches' :func:`touch_noise_variance`, where known; ``truth_pass``: the
    trial's :class:`Truth` (on ``problem``'s touches)."""
    touches = problem.touches
    if len(touches) > ANALYTIC_MAX_TOUCHES:
        return float("nan")
    ridge = dict(zip(problem.free_names, problem.ridge[: problem.n_params]))
    truth_pass = truth_pass.of(actual, touches) if truth_pass else Truth(actual, touches)
    truth = truth_pass.problem(
        problem.planes, problem.formulation, problem.free_names, ridge, problem.noise
    )
    x = truth.x0
    tips = truth_pass.tips
    normals = true_normals_of(touches, true_normals)
    sigma = np.sqrt(
        touch_noise_variance(actual, touches, normals, noise) if variance is None else variance
    )
    plane_normals, offsets = truth.plane_state(x[truth.n_params :])
    base = truth.residual_from_tips(tips.T, plane_normals, offsets)
    M = np.zeros(
        (len(base), len(touches))
    )  # the residuals are affine in each tip: one column per touch,
    reads = (
        truth.formulation_rule.touches_read()
    )  # the change of the rows that read it when it alone moves
    rows = np.arange(len(base))
    for moving in _unshared(
        reads, len(touches)
    ):  # touches no residual reads two of: they move together
        moved = tips.copy()
        moved[moving] += sigma[moving, None] * normals[moving]
        change = truth.residual_from_tips(moved.T, plane_normals, offsets) - base
        for read in reads.T:
            hit = moving[read]
            M[rows[hit], read[hit]] = change[hit]
    J = truth_pass.jacobian(truth)
    gain = -np.linalg.lstsq(J.T @ J + np.diag(truth.ridge), J.T @ M, rcond=None)[0][
        : truth.n_params
    ]
    V, _ = identifiable_basis(problem_all)
    placed = np.zeros((problem_all.n_params, len(touches)))
    placed[[problem_all.free_names.index(n) for n in truth.free_names]] = gain
    return float(np.sum((V.T @ placed) ** 2))


def _unshared(reads: np.ndarray, count: int) -> list[np.ndarray]:
    """Masks over ``count`` touches that cover them all, no residual row (``reads``: the touches
    each reads) reading two touches of one mask: a greedy colouring of the touches (remembered:
    the trials of a setting share their reads)."""
    if reads.shape[1] == 1:
        return [np.ones(count, dtype=bool)]
    colour = np.array(_colouring(reads.shape, np.asarray(reads, dtype=np.int64).tobytes(), count))
    return [colour == c for c in range(colour.max() + 1)]


@functools.lru_cache(maxsize=64)
def _colouring(shape: tuple, data: bytes, count: int) -> tuple[int, ...]:
    neighbours: list[set[int]] = [set() for _ in range(count)]
    for row in np.frombuffer(data, dtype=np.int64).reshape(shape).tolist():
        for a in row:
            neighbours[a].update(b for b in row if b != a)
    colour = [-1] * count
    for touch in range(count):
        taken = {colour[b] for b in neighbours[touch]}
        colour[touch] = next(c for c in range(count) if c not in taken)
    return tuple(colour)
