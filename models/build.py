"""Building a :class:`~.problem.Problem` from a robot, planes and touches
(:func:`build_problem`), and evaluating many problems in one kinematics pass."""

from __future__ import annotations

import numpy as np

from .chain import Readings
from .data import PlaneSet, TouchSet
from .errors import InputError
from .identifiability import identifiable_problem
from .kinematics import CHUNK, Robot, forward_kinematics, tip_jacobian, tip_jacobian_along
from .problem import Problem

__all__ = [
    "batch_pass",
    "batch_residual",
    "batch_residual_jacobian",
    "batch_tips",
    "build_problem",
    "fits_batch_pass",
    "one_structure",
]


def _batch_kinematics(problems: list[Problem], X, jacobian: bool, along: bool = False):
    """One kinematics pass over the touches of many problems on robots of one structure, each at
    its own x (one parameter column per problem, each configuration's owner given: the constant
    angles' trig is taken once per problem, not once per configuration), split back per problem:
    tips, with ``jacobian`` (tips, tip Jacobian), with ``along`` (tips, the tip Jacobian along
    each touch's direction, as :meth:`.Problem.take_pass` takes it)."""
    robot = problems[0].robot
    if not all(one_structure(robot, p.robot) for p in problems):
        raise InputError("a batch needs robots of one kinematic structure", field="problems")
    counts = [len(p.touches) for p in problems]
    readings = Readings.joined(
        [p.touches.readings for p in problems]
    )  # their trig, as a lone problem's passes
    params = np.array([p.parameters_at(x) for p, x in zip(problems, X)]).T
    owner = np.repeat(np.arange(len(problems)), counts)
    cuts = np.cumsum(counts)[:-1]
    if along:
        directions = np.concatenate(
            [
                p.formulation_rule.touch_directions(
                    slice(0, len(p.touches)), p.plane_state(np.asarray(x)[p.n_params :])[0]
                )
                for p, x in zip(problems, X)
            ]
        )
        tips, D = tip_jacobian_along(robot, readings, directions, params, owner)
        return list(zip(np.split(tips, cuts), np.split(D, cuts, axis=1)))
    if jacobian:
        tips, J = tip_jacobian(robot, readings, params, owner)
        return list(zip(np.split(tips, cuts), np.split(J, cuts)))
    return np.split(forward_kinematics(robot, readings, params, owner), cuts)


def one_structure(robot: Robot, other: Robot) -> bool:
    """Whether one kinematics pass takes both robots (the same parameters and convention)."""
    return other is robot or (
        other.parameter_names == robot.parameter_names and other.convention == robot.convention
    )


def batch_residual_jacobian(problems: list[Problem], X) -> list[tuple[np.ndarray, np.ndarray]]:
    """``[p.residual_jacobian(x) for p, x in zip(problems, X)]`` with one kinematics pass."""
    return [
        p.residual_jacobian_at_tips(x, tips, J)
        for p, x, (tips, J) in zip(problems, X, _batch_kinematics(problems, X, jacobian=True))
    ]


def batch_pass(problems: list[Problem], X, jacobian: bool) -> None:
    """Evaluate many problems each at its own x with one kinematics pass, kept by each as its own
    evaluation there would keep it (:meth:`.Problem.take_pass`): the residual, and with
    ``jacobian`` the factor (a formulation with one residual per touch, at most CHUNK touches a
    problem: :func:`fits_batch_pass`)."""
    kinematics = _batch_kinematics(problems, X, jacobian=False, along=jacobian)
    for p, x, pass_ in zip(problems, X, kinematics):
        if jacobian:
            p.take_pass(x, *pass_)
        else:
            p.take_pass(x, pass_)


def fits_batch_pass(problem: Problem, robot: Robot) -> bool:
    """Whether :func:`batch_pass` takes ``problem`` with others on ``robot``, bit for bit as its
    own passes: one residual per touch, at most CHUNK of them (a factor of one chunk), unknowns
    to evaluate, a robot of ``robot``'s structure and without compliant joints (whose deflections
    a shared pass computes per owner, equal to its own to rounding only)."""
    return (
        problem.formulation_rule.per_touch
        and 0 < len(problem.touches) <= CHUNK
        and problem.n_unknowns > 0
        and problem.robot.compliance is None
        and one_structure(robot, problem.robot)
    )


def batch_tips(robots: list[Robot], readings) -> list[np.ndarray]:
    """``[forward_kinematics(robot, readings) for robot in robots]`` to the bit (robots of one
    structure, the same readings), one kinematics pass for each group of them that CHUNK
    configurations hold (a compliant robot's pass its own: see :func:`fits_batch_pass`)."""
    m = len(readings)
    compliant = any(robot.compliance is not None for robot in robots)
    per_pass = 1 if compliant else max(1, CHUNK // max(m, 1))
    tips = []
    for lo in range(0, len(robots), per_pass):
        group = robots[lo : lo + per_pass]
        if len(group) == 1:
            tips.append(forward_kinematics(group[0], readings))
            continue
        params = np.array([robot.parameters for robot in group]).T
        owner = np.repeat(np.arange(len(group)), m)
        joined = Readings.joined([readings] * len(group))
        tips.extend(np.split(forward_kinematics(group[0], joined, params, owner), len(group)))
    return tips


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
