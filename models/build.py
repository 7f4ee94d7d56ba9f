"""Building a :class:`~.problem.Problem` from a robot, planes and touches
(:func:`build_problem`), and evaluating many problems in one kinematics pass."""

from __future__ import annotations

import numpy as np

from .chain import Readings
from .data import PlaneSet, TouchSet
from .errors import InputError
from .identifiability import identifiable_problem
from .kinematics import Robot, forward_kinematics, tip_jacobian
from .problem import Problem

__all__ = ["batch_residual", "batch_residual_jacobian", "build_problem"]


def _batch_kinematics(problems: list[Problem], X, jacobian: bool):
    """One kinematics pass over the touches of many problems on robots of one structure, each at
    its own x (one parameter column per problem, each configuration's owner given: the constant
    angles' trig is taken once per problem, not once per configuration), split back per problem."""
    robot = problems[0].robot
    names = robot.parameter_names
    if any(
        p.robot is not robot
        and (p.robot.parameter_names != names or p.robot.convention != robot.convention)
        for p in problems
    ):
        raise InputError("a batch needs robots of one kinematic structure", field="problems")
    counts = [len(p.touches) for p in problems]
    readings = Readings.joined(
        [p.touches.readings for p in problems]
    )  # their trig, as a lone problem's passes
    params = np.array([p.parameters_at(x) for p, x in zip(problems, X)]).T
    owner = np.repeat(np.arange(len(problems)), counts)
    cuts = np.cumsum(counts)[:-1]
    if jacobian:
        tips, J = tip_jacobian(robot, readings, params, owner)
        return list(zip(np.split(tips, cuts), np.split(J, cuts)))
    return np.split(forward_kinematics(robot, readings, params, owner), cuts)


def batch_residual_jacobian(problems: list[Problem], X) -> list[tuple[np.ndarray, np.ndarray]]:
    """``[p.residual_jacobian(x) for p, x in zip(problems, X)]`` with one kinematics pass."""
    return [
        p.residual_jacobian_at_tips(x, tips, J)
        for p, x, (tips, J) in zip(problems, X, _batch_kinematics(problems, X, jacobian=True))
    ]


def batch_residual(problems: list[Problem], X) -> list[np.ndarray]:
    """``[p.residual(x) for p, x in zip(problems, X)]`` with one kinematics pass."""
    return [
        p.residual_at_tips(x, tips)
        for p, x, tips in zip(problems, X, _batch_kinematics(problems, X, False))
    ]


def build_problem(
    robot: Robot,
    planes: PlaneSet,
    touches: TouchSet,
    formulation: str = "point-to-plane",
    free="identifiable",
    ridge=None,
    bounds=None,
    rank_tolerance: float | None = None,
    noise=None,
) -> Problem:
    """The problem every back-end solves: the unknowns (the free parameters' errors and the
    planes' unknown normals and offsets) and the residuals of ``formulation``.

    Parameters
    ----------
    robot : Robot
        The nominal model.
    planes : PlaneSet
        What is known of the planes.
    touches : TouchSet
        The touches.
    formulation : str
        ``"point-to-plane"``, ``"aligned-difference"``, ``"normal-consistency"`` or
        ``"weighted-point-to-plane"``.
    free : str or list of str
        ``"identifiable"`` (a minimal identifiable parameter set chosen by QR with column
        pivoting, see :func:`.identifiability.identifiable_problem`), ``"all"``, or names.
    ridge : float or dict, optional
        A scalar or ``{name: value}`` diagonal of Lambda on the parameter unknowns.
    bounds : dict, optional
        ``{name: (lower, upper)}`` on parameter errors, in the parameter's unit.
    rank_tolerance : float, optional
        Relative singular-value threshold of the identifiable set's numerical rank.
    noise : NoiseModel, optional
        The noise model of ``weighted-point-to-plane``.

    Returns
    -------
    Problem

    Raises
    ------
    InputError
        An unknown formulation or parameter name, or a ``free`` that is none of the above.

    Examples
    --------
    >>> import planecal
    >>> from planecal.models.simulate import paper_spec, simulate
    >>> data = simulate(paper_spec(gauge=True, touches_per_plane=12, seed=3))
    >>> problem = planecal.build_problem(data.nominal, data.planes, data.touches)
    >>> problem.n_params, problem.n_unknowns, problem.formulation  # 3 plane offsets unknown
    (21, 24, 'point-to-plane')
    >>> problem.free_names[:4]
    ['a1', 'alpha1', 'theta1', 'a2']
    """
    if isinstance(free, str) and free == "all":
        free = robot.parameter_names
    elif isinstance(free, str) and free == "identifiable":
        return identifiable_problem(
            robot,
            planes,
            touches,
            formulation,
            ridge=ridge,
            bounds=bounds,
            rank_tolerance=rank_tolerance,
            noise=noise,
        )[0]
    elif isinstance(free, str):
        raise InputError(
            f"free must be 'identifiable', 'all' or a list of names, got {free!r}", field="free"
        )
    return Problem(robot, planes, touches, formulation, list(free), ridge, bounds, noise=noise)
