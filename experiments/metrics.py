"""Scoring, separate from solving: every back-end's result is scored by these same functions."""

from __future__ import annotations

import numpy as np

from models.data import TouchSet
from models.identifiability import structural_jacobian
from models.kinematics import Robot, forward_kinematics, tip_jacobian
from models.problem import Problem


def position_errors(estimated: Robot, actual: Robot, q) -> np.ndarray:
    """Tip position error (m, 3) of the estimated model against the actual robot."""
    return forward_kinematics(estimated, q) - forward_kinematics(actual, q)


def rms(values) -> float:
    values = np.asarray(values, dtype=float)
    return float(np.sqrt(np.mean(values ** 2 if values.ndim == 1 else np.sum(values ** 2, axis=-1))))


def plane_deviations(robot: Robot, touches: TouchSet, planes=None) -> np.ndarray:
    """Signed distance of each touch's predicted tip from its plane: the given ``{label: (normal,
    offset)}`` or, where a plane is not given, the best-fit plane through that plane's touches."""
    tips = forward_kinematics(robot, touches.q)
    out = np.empty(len(touches))
    for label in dict.fromkeys(touches.labels):
        rows = touches.labels == label
        if planes is not None and label in planes:
            normal, offset = planes[label]
        else:
            centre = tips[rows].mean(axis=0)
            normal = np.linalg.svd(tips[rows] - centre, full_matrices=False)[2][-1]
            offset = centre @ normal
        out[rows] = tips[rows] @ normal - offset
    return out


def _identifiable_basis(problem: Problem, x=None, rank_tolerance: float = 1e-8):
    """Right singular vectors of the parameter block (plane unknowns eliminated, symmetry
    directions removed), split into the identified and the unidentifiable ones."""
    J, _, _ = structural_jacobian(problem, x, rank_tolerance)
    k = problem.n_params
    Jp = J[:, :k]
    if problem.has_unknown_planes:
        Q, _ = np.linalg.qr(J[:, k:])
        Jp = Jp - Q @ (Q.T @ Jp)
    _, s, Vt = np.linalg.svd(Jp, full_matrices=True)
    rank = int((s > rank_tolerance * s[0]).sum())
    return Vt[:rank].T, Vt[rank:].T


def identifiable_projector(problem: Problem, x=None, rank_tolerance: float = 1e-8) -> np.ndarray:
    """Orthogonal projector, in the problem's scaled parameter coordinates, onto the parameter
    combinations the data identify."""
    V, _ = _identifiable_basis(problem, x, rank_tolerance)
    return V @ V.T


def identifiable_position_rms(problem_all: Problem, estimated: Robot, actual: Robot, q,
                              iterations: int = 3) -> float:
    """RMS tip position error on ``q`` after moving the estimate along the directions the data
    cannot identify (e.g. d1, the base height, with aligned planes) to best match the truth:
    the part of the position error that calibration from these touches is answerable for."""
    _, null = _identifiable_basis(problem_all)
    target = forward_kinematics(actual, q).ravel()
    p = estimated.parameters.copy()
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
    ``problem_all`` must have every robot parameter free."""
    P = identifiable_projector(problem_all)
    nominal = problem_all.p0
    error = (estimated.parameters - actual.parameters) / problem_all.param_scale
    induced = (actual.parameters - nominal) / problem_all.param_scale
    abs_err = float(np.linalg.norm(P @ error))
    return {"param_error": abs_err, "param_error_rel": abs_err / max(float(np.linalg.norm(P @ induced)), 1e-300)}
