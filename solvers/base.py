"""What every back-end shares: the Result, the status enum, the errors, the registry.

A back-end is a small class configured in its constructor (unknown options raise), that
declares what problems it can take and implements ``_setup`` (timed as setup: graph building,
factorisation structure, warm-up) and ``_solve`` (timed as solve).  :meth:`Solver.solve` wraps
both, applies the shared failure checks (non-finite result, a cost above the start, the
collapse of link lengths toward zero, flagged past 5 % shrinkage) and returns a :class:`Result`.
"""

from __future__ import annotations

import enum
import importlib.util
import math
import time
from numbers import Integral, Real
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from planecal.models.errors import InputError, PlanecalError
from planecal.models.kinematics import Robot
from planecal.models.problem import FORMULATIONS, Problem

SHRINK_LIMIT = 0.05  # lengths shrinking by more than 5 % overall: no calibration moves them that far


class Status(enum.Enum):
    CONVERGED = "converged"
    MAX_ITERATIONS = "max_iterations"
    STALLED = "stalled"
    INFEASIBLE = "infeasible"
    DIVERGED = "diverged"
    COLLAPSED = "collapsed"
    NUMERICAL_ERROR = "numerical_error"
    FAILED = "failed"

    @property
    def ok(self) -> bool:
        return self is Status.CONVERGED


class SolverError(PlanecalError):
    """Base of the solver errors."""


class UnknownSolverError(SolverError, KeyError):
    def __str__(self) -> str:
        return self.args[0]


class UnknownOptionError(SolverError, ValueError):
    pass


class UnsupportedProblemError(SolverError):
    """The back-end cannot take this problem; the message says why."""


@dataclass
class Result:
    solver: str
    x: np.ndarray
    robot: Robot
    status: Status
    message: str
    iterations: int
    setup_time: float
    solve_time: float
    cost: float
    history: list[float] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.status.ok


@dataclass
class Outcome:
    """What a back-end's ``_solve`` returns; :meth:`Solver.solve` turns it into a Result."""

    x: np.ndarray
    status: Status
    message: str
    iterations: int
    history: list[float] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)


class Solver:
    name: ClassVar[str]
    requires: ClassVar[tuple[str, ...]] = ()
    formulations: ClassVar[tuple[str, ...]] = FORMULATIONS
    supports_bounds: ClassVar[bool] = False
    supports_unknown_planes: ClassVar[bool] = True
    defaults: ClassVar[dict[str, Any]] = {}

    def __init__(self, **options):
        unknown = sorted(set(options) - set(self.defaults))
        if unknown:
            raise UnknownOptionError(f"solver {self.name!r} has no option(s) {', '.join(unknown)} "
                                     f"(options: {', '.join(sorted(self.defaults)) or 'none'})")
        self.options = {**self.defaults, **options}

    def __repr__(self) -> str:
        return f"{type(self).__name__}({', '.join(f'{k}={v!r}' for k, v in self.options.items())})"

    def unsupported_reason(self, problem: Problem) -> str | None:
        """Why this back-end cannot take ``problem``, or None if it can."""
        if problem.formulation not in self.formulations:
            return f"{self.name} does not handle the {problem.formulation} formulation"
        if problem.lower is not None and not self.supports_bounds:
            return f"{self.name} does not handle bounds"
        if problem.has_unknown_planes and not self.supports_unknown_planes:
            return f"{self.name} does not handle unknown plane parameters"
        return None

    def solve(self, problem: Problem) -> Result:
        reason = self.unsupported_reason(problem)
        if reason:
            raise UnsupportedProblemError(reason)
        start = time.perf_counter()
        state = self._setup(problem)
        setup_done = time.perf_counter()
        outcome = self._solve(problem, state)
        solve_done = time.perf_counter()
        return finish(self.name, problem, outcome, setup_done - start, solve_done - setup_done)

    def _setup(self, problem: Problem) -> Any:
        return None

    def _solve(self, problem: Problem, state: Any) -> Outcome:
        raise NotImplementedError


def finish(solver: str, problem: Problem, outcome: Outcome, setup_time: float, solve_time: float,
           costs: tuple[float, float] | None = None) -> Result:
    """Apply the shared failure checks and build the Result; ``costs`` = (cost at the result, cost
    at the start) where the caller has them already (a batch computes them in one pass)."""
    x = np.asarray(outcome.x, dtype=float)
    status, message = outcome.status, outcome.message
    if costs is None:
        costs = (problem.cost(x) if np.all(np.isfinite(x)) else float("nan"), problem.start_cost)
    cost, start_cost = costs
    if not np.isfinite(cost):
        status, message = Status.NUMERICAL_ERROR, f"non-finite result ({message})"
    elif problem.length_ratio(x) < 1 - SHRINK_LIMIT:
        status, message = Status.COLLAPSED, (f"link lengths collapsed to {problem.length_ratio(x):.2g} of "
                                             f"nominal: the data cannot fix the scale without a gauge or "
                                             f"regulariser ({message})")
    elif cost > start_cost * (1 + 1e-9):
        status, message = Status.DIVERGED, f"cost rose from {start_cost:.3g} to {cost:.3g} ({message})"
    robot = problem.robot_at(x) if np.all(np.isfinite(x)) else problem.robot
    return Result(solver, x, robot, status, message, outcome.iterations, setup_time, solve_time, cost,
                  list(outcome.history), dict(outcome.info))


def _bad_option(solver: Solver, name: str, wanted: str):
    return InputError(f"{solver.name} option {name} must be {wanted}, got {solver.options[name]!r}",
                      field=f"{solver.name}.{name}")


def check_positive(solver: Solver, *names: str, integer: tuple[str, ...] = (), allow_zero: tuple[str, ...] = ()):
    """Raise InputError naming the option unless each of ``names`` is a positive (or, for those in
    ``allow_zero``, non-negative) finite number, an integer for those in ``integer``."""
    for name in names:
        value = solver.options[name]
        kind = Integral if name in integer else Real
        ok = not isinstance(value, bool) and isinstance(value, kind) and math.isfinite(value) and (
            value >= 0 if name in allow_zero else value > 0)
        if not ok:
            raise _bad_option(solver, name, f"a {'non-negative' if name in allow_zero else 'positive'} "
                                            f"{'integer' if name in integer else 'number'}")


def check_choice(solver: Solver, name: str, allowed) -> None:
    if solver.options[name] not in allowed:
        raise _bad_option(solver, name, f"one of {', '.join(map(str, allowed))}")


def check_flags(solver: Solver, *names: str) -> None:
    for name in names:
        if not isinstance(solver.options[name], bool):
            raise _bad_option(solver, name, "true or false")


REGISTRY: dict[str, type[Solver]] = {}


def register(cls: type[Solver]) -> type[Solver]:
    REGISTRY[cls.name] = cls
    return cls


def installed(cls: type[Solver]) -> bool:
    return all(importlib.util.find_spec(module) is not None for module in cls.requires)


def available() -> list[str]:
    """Names of the registered back-ends whose dependencies are installed."""
    return [name for name, cls in REGISTRY.items() if installed(cls)]


def get_solver(name: str, **options) -> Solver:
    if name not in REGISTRY:
        raise UnknownSolverError(f"unknown solver {name!r} (available: {', '.join(available())})")
    if not installed(REGISTRY[name]):
        missing = [m for m in REGISTRY[name].requires if importlib.util.find_spec(m) is None]
        raise UnknownSolverError(f"solver {name!r} needs {', '.join(missing)}, which is not installed "
                                 f"(available: {', '.join(available())})")
    return REGISTRY[name](**options)
