"""Scoring, separate from solving: every back-end's result is scored by these same functions."""

from __future__ import annotations

import weakref

import numpy as np

from planecal.models.data import TouchSet
from planecal.models.identifiability import DEFAULT_RANK_TOLERANCE, structural_jacobian
from planecal.models.kinematics import Robot, forward_kinematics, joint_jacobian, tip_jacobian
from planecal.models.numerics import fit_plane, numerical_rank, project_out
from planecal.models.planes import touch_rows
from planecal.models.problem import Problem, build_problem


def position_errors(estimated: Robot, actual: Robot, q) -> np.ndarray:
    """Tip position error (m, 3) of the estimated model against the actual robot."""
    return forward_kinematics(estimated, q) - forward_kinematics(actual, q)


def rms(values) -> float:
    values = np.asarray(values, dtype=float)
    return float(np.sqrt(np.mean(values ** 2 if values.ndim == 1 else np.sum(values ** 2, axis=-1))))


def plane_deviations(robot: Robot, touches: TouchSet, planes=None, tips=None) -> np.ndarray:
    """Signed distance of each touch's predicted tip from its plane: the given ``{label: (normal,
    offset)}`` or, where a plane is not given, the best-fit plane through that plane's touches.
    ``tips``: the touches' tips with ``robot``, where known."""
    tips = forward_kinematics(robot, touches.q) if tips is None else tips
    out = np.empty(len(touches))
    for label, rows in touch_rows(touches).items():
        normal, offset = planes[label] if planes is not None and label in planes else fit_plane(tips[rows])
        out[rows] = tips[rows] @ normal - offset
    return out


_BASES: "weakref.WeakKeyDictionary[Problem, tuple]" = weakref.WeakKeyDictionary()


def _identifiable_basis(problem: Problem):
    """Right singular vectors of the parameter block at the problem's start (plane unknowns
    eliminated, symmetry directions removed), split into the identified and the unidentifiable
    ones at DEFAULT_RANK_TOLERANCE.  Computed once per problem: every back-end of a trial is
    scored against the same problem."""
    if problem in _BASES:
        return _BASES[problem]
    J, _, _ = structural_jacobian(problem, problem.x0, DEFAULT_RANK_TOLERANCE)
    k = problem.n_params
    Jp = project_out(J[:, :k], J[:, k:])
    _, s, Vt = np.linalg.svd(Jp, full_matrices=Jp.shape[0] < Jp.shape[1])  # all of Vt, never a big U
    rank = numerical_rank(s, DEFAULT_RANK_TOLERANCE)
    _BASES[problem] = Vt[:rank].T, Vt[rank:].T
    return _BASES[problem]


def _scale_observable(problem_all: Problem, identified: np.ndarray) -> bool:
    """Whether the uniform length scaling leaves the identified subspace (a gauge fixes it)."""
    lengths = problem_all.length_direction()[:problem_all.n_params]
    return bool(np.linalg.norm(identified.T @ lengths) > 1e-6 * np.linalg.norm(lengths))


def identifiable_position_rms(problem_all: Problem, estimated: Robot, actual: Robot, q,
                              iterations: int = 3) -> float:
    """RMS tip position error on ``q`` after moving the estimate along the directions the data
    cannot identify (e.g. d1, the base height, with aligned planes) to best match the truth:
    the part of the position error that calibration from these touches is answerable for.
    Where the length scale is unobservable (no gauge) the estimate is first scaled exactly (all
    lengths times s scale every tip by s), as the linearised scale direction is only first-order."""
    identified, null = _identifiable_basis(problem_all)
    target = forward_kinematics(actual, q).ravel()
    p = estimated.parameters.copy()
    if not _scale_observable(problem_all, identified):
        tips = forward_kinematics(estimated, q).ravel()
        p[estimated.is_length] *= (tips @ target) / (tips @ tips)
    if null.shape[1]:
        directions = null * problem_all.param_scale[:, None]
        for _ in range(iterations):
            tips, J = tip_jacobian(estimated, q, p)
            A = (J.reshape(-1, J.shape[2])[:, problem_all.free_index]) @ directions
            p[problem_all.free_index] += directions @ np.linalg.lstsq(A, target - tips.ravel(), rcond=None)[0]
    return rms(position_errors(estimated.with_parameters(p), actual, q))


def identifiable_parameter_error(problem_all: Problem, estimated: Robot, actual: Robot) -> dict[str, float]:
    """Error of the identified parameters on the identifiable subspace, absolute (scaled units:
    length units, angles times reach) and relative to the size of the induced error there.
    ``problem_all`` must have every robot parameter free.  Where the length scale is
    unobservable the estimate's lengths are first scaled to the truth's overall scale (exactly;
    the projector removes the scale direction only to first order)."""
    V, _ = _identifiable_basis(problem_all)
    P = V @ V.T
    nominal = problem_all.p0
    p = estimated.parameters.copy()
    if not _scale_observable(problem_all, V):
        scale = 1.0 + length_scale_error(estimated, actual, problem_all.touches.q)
        if scale > 0:  # (a collapsed estimate has scale 0)
            p[estimated.is_length] /= scale
    error = (p - actual.parameters) / problem_all.param_scale
    induced = (actual.parameters - nominal) / problem_all.param_scale
    abs_err = float(np.linalg.norm(P @ error))
    return {"param_error": abs_err, "param_error_rel": abs_err / max(float(np.linalg.norm(P @ induced)), 1e-300)}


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


def reference_planes(robot: Robot, touches: TouchSet, planes) -> dict[str, tuple[np.ndarray, float]]:
    """Each touched plane ``{label: (unit normal, offset)}`` as ``robot`` places it from
    ``touches``: the known normal of ``planes`` (a PlaneSet) with the mean offset, or the
    best-fit plane where the normal is unknown."""
    tips = forward_kinematics(robot, touches.q)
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
    sign = np.array([np.sign(reference[label][0][axis_of(reference[label][0])])
                     if axis_of(reference[label][0]) is not None else 1.0 for label in touches.labels])
    return deviation * sign


def table3_statistics(before: Robot, after: Robot, test_touches: TouchSet, reference) -> dict[str, float]:
    """The paper's Table 3 on test touches: avg, stdev and max of |dx|, |dy|, |dz| before and after
    calibration, against ``reference`` planes (see :func:`reference_planes`); NaN where no test
    touch lies on a plane perpendicular to that axis.  Keys ``before_avg_dx`` ... ``after_max_dz``."""
    out = {f"{stage}_{stat}_d{a}": float("nan") for stage in TABLE3_STAGES for stat in TABLE3_STATS for a in AXES}
    if not len(test_touches):
        return out
    axis = np.array([-1 if axis_of(reference[label][0]) is None else axis_of(reference[label][0])
                     for label in test_touches.labels])
    for stage, robot in zip(TABLE3_STAGES, (before, after)):
        deviation = np.abs(plane_deviations(robot, test_touches, reference))
        for k, a in enumerate(AXES):
            values = deviation[axis == k]
            if len(values):
                out[f"{stage}_avg_d{a}"] = float(values.mean())
                out[f"{stage}_stdev_d{a}"] = float(values.std(ddof=1)) if len(values) > 1 else 0.0
                out[f"{stage}_max_d{a}"] = float(values.max())
    return out


def heldout_deviation(robot: Robot, test_touches: TouchSet, reference) -> tuple[float, float]:
    """RMS and max |deviation| of held-out touches from the reference planes (NaN if none)."""
    if not len(test_touches):
        return float("nan"), float("nan")
    deviation = plane_deviations(robot, test_touches, reference)
    return rms(deviation), float(np.abs(deviation).max())


def length_scale_error(estimated: Robot, actual: Robot, q) -> float:
    """Relative error of the overall length scale, s - 1, from the distances between the tips
    of consecutive configurations ``q``: s = sum(d_est d_act) / sum(d_act^2).  Distances ignore
    what plane data cannot fix anyway (the base height d1, the d2/d3 split, alpha6), so this is
    the scale error alone, which no plane data can fix without a gauge."""
    est, act = (np.linalg.norm(np.diff(forward_kinematics(robot, q), axis=0), axis=1) for robot in (estimated, actual))
    return float(est @ act / (act @ act) - 1.0)


def induced_in_free_set(problem_all: Problem, induced, free_names, iterations: int = 8) -> np.ndarray:
    """The induced parameter errors (physical units, every parameter) expressed in the free set:
    moved along the directions the data cannot identify until the parameters held at nominal are
    zero, which is what an exact identification with that free set recovers (e.g. d2 takes up
    d2 + d3 when d3 is held).  Compare it with the identified errors, parameter by parameter.
    Where the length scale is unobservable it is applied exactly (all lengths times s) and the
    other unidentifiable directions linearly, solved by Newton's method."""
    identified, null = _identifiable_basis(problem_all)
    scale = problem_all.param_scale
    fixed = [j for j, name in enumerate(problem_all.free_names) if name not in set(free_names)]
    if not fixed or not null.shape[1]:
        return np.asarray(induced, dtype=float).copy()
    truth = problem_all.p0 + np.asarray(induced, dtype=float)
    is_length = problem_all.robot.is_length
    if _scale_observable(problem_all, identified):
        move = null @ np.linalg.lstsq(null[fixed], -(truth - problem_all.p0)[fixed] / scale[fixed], rcond=None)[0]
        return truth + move * scale - problem_all.p0
    ell = problem_all.length_direction()[:problem_all.n_params]
    ell /= np.linalg.norm(ell)
    u, _, _ = np.linalg.svd(null - np.outer(ell, ell @ null), full_matrices=False)
    others = u[:, :null.shape[1] - 1] * scale[:, None]  # the linear unidentifiable directions
    c, s = np.zeros(others.shape[1]), 1.0
    for _ in range(iterations):
        base = truth + others @ c
        p = np.where(is_length, s * base, base)
        f = (p - problem_all.p0)[fixed] / scale[fixed]
        J = np.column_stack([np.where(is_length[:, None], s * others, others)[fixed],
                             np.where(is_length, base, 0.0)[fixed]]) / scale[fixed, None]
        step = np.linalg.lstsq(J, -f, rcond=None)[0]
        c, s = c + step[:-1], s + step[-1]
    base = truth + others @ c
    return np.where(is_length, s * base, base) - problem_all.p0


# -- statistical efficiency ---------------------------------------------------------------------
#
# Noise model of the simulator (models.simulate), per touch i on plane k with unit normal n_k:
#   * encoder noise, i.i.d. N(0, s_q^2) on each recorded joint angle, moves the modelled tip by
#     J_q(q_i) dq, i.e. the touch's signed plane distance by n_k' J_q dq: variance
#     s_q^2 |J_q(q_i)' n_k|^2;
#   * probe quantisation: the probe retracts in steps of probe_step / 10 until the trigger
#     releases, so the recorded point lies uniformly within one retract step of the trigger
#     point along the normal: variance (probe_step / 10)^2 / 12 = probe_step^2 / 1200 (its mean,
#     half a retract step, is a constant shift of each plane and is absorbed by the plane offset);
#   * probe repeatability: the trigger point moves along the approach (the normal) with
#     variance s_rep^2.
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
# Carlo seeds is this trace divided by its mean squared ``param_error`` (1 = attains the bound).

def touch_noise_variance(actual: Robot, touches: TouchSet, normals, encoder: float, probe_step: float,
                         probe_repeatability: float = 0.0) -> np.ndarray:
    """Variance of each touch's signed plane distance under the noise model above;
    ``normals`` (m, 3) are the true unit normals of the touches' planes."""
    _, Jq = joint_jacobian(actual, touches.q)
    projected = np.einsum("mc,mcj->mj", np.asarray(normals, dtype=float), Jq)
    return encoder ** 2 * np.sum(projected ** 2, axis=1) + probe_step ** 2 / 1200.0 + probe_repeatability ** 2


def cramer_rao_trace(problem_all: Problem, actual: Robot, touches: TouchSet, planes, true_normals,
                     encoder: float, probe_step: float, probe_repeatability: float = 0.0) -> float:
    """Cramér-Rao bound on E|param_error|^2 (scaled units squared) for the identifiable parameter
    combinations of ``problem_all``, from the point-to-plane Fisher information at the truth
    (``actual`` robot, ``planes`` as the user knows them: known normals/offsets, gauges).
    ``true_normals`` maps each plane label to its true unit normal."""
    truth = build_problem(actual, planes, touches, "point-to-plane", free="all")
    J = truth.jacobian(truth.x0)
    k = truth.n_params
    Jp = J[:, :k] / truth.param_scale * problem_all.param_scale
    normals = np.array([true_normals[label] for label in touches.labels])
    weight = 1.0 / np.sqrt(touch_noise_variance(actual, touches, normals, encoder, probe_step,
                                                probe_repeatability))
    Jp = project_out(Jp * weight[:, None], J[:, k:] * weight[:, None])
    V, _ = _identifiable_basis(problem_all)
    A = Jp @ V
    try:
        return float(np.trace(np.linalg.inv(A.T @ A)))
    except np.linalg.LinAlgError:  # the data carry no information on some identifiable direction
        return float("inf")
