"""What every back-end shares: the Result, the status enum and its messages, the errors, the
registry, the option checks and the outer re-linearisation loop.

A back-end is a small class configured in its constructor (unknown options raise), that
declares what problems it can take and implements ``_setup`` (timed as setup: graph building,
factorisation structure, warm-up) and ``_solve`` (timed as solve).  :meth:`Solver.solve` wraps
both, applies the shared failure checks (non-finite result, a cost above the start, the
collapse of link lengths toward zero, flagged past 5 % shrinkage) and returns a :class:`Result`.

Rule: a back-end module imports only ``planecal.models``, ``planecal.solvers.base`` and its own
libraries; what two back-ends share lives here.
"""

from __future__ import annotations

import enum
import importlib.util
import time
import warnings
from collections.abc import Callable, Iterator, MutableMapping
from dataclasses import dataclass, field
from types import ModuleType
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from planecal.models.build import batch_residual_jacobian
from planecal.models.checks import expect_choice, expect_flag, expect_number
from planecal.models.errors import InputError, PlanecalError, one_line
from planecal.models.formulations import FORMULATIONS
from planecal.models.kinematics import Robot
from planecal.models.problem import Problem

if TYPE_CHECKING:
    from importlib.metadata import EntryPoint

SHRINK_LIMIT = (
    0.05  # lengths shrinking by more than 5 % overall: no calibration moves them that far
)
MAX_HALVINGS = (
    30  # Gauss-Newton back-ends halve a step that raises the cost at most this many times
)
# A batched loop shares each pass's per-call overhead between its problems, which pays only while a
# problem's own pass is short; larger problems are solved one by one, each pass in cache (three
# point-to-plane problems batched against alone, lstsq/huber/osqp: 0.75-0.79 of the time at 120
# residuals each, 0.85-0.87 at 390, 1.03-1.05 at 1 200, 1.34-1.70 from 3 900 to 120 000)
BATCH_RESIDUALS = 1000


class Status(enum.Enum):
    """How a back-end's solve ended: converged, or why not (the iteration cap, a stalled or
    diverging step, an infeasible or numerically failed problem, link lengths collapsing toward
    zero).  Only :attr:`CONVERGED` is :attr:`ok`.

    Examples
    --------
    >>> from planecal import Status
    >>> Status("max_iterations"), Status.MAX_ITERATIONS.ok, Status.CONVERGED.ok
    (<Status.MAX_ITERATIONS: 'max_iterations'>, False, True)
    """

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


# The generic stop reasons of every back-end's own loop, one table (as scipy.optimize's
# TERMINATION_MESSAGES); a library's native codes map onto Status through that back-end's table
# (MINPACK_STATUS, OSQP_STATUS, IPOPT_STATUS, CVXPY_STATUS).
TERMINATION_MESSAGES = {
    "max_iterations": (Status.MAX_ITERATIONS, "no convergence in {iterations} iterations"),
    "xtol": (Status.CONVERGED, "xtol: relative step below xtol"),
    "ftol": (Status.CONVERGED, "ftol: relative cost change below ftol"),
    "gtol": (Status.CONVERGED, "gtol: residual orthogonal to the Jacobian columns"),
    "halvings": (Status.STALLED, "the cost rises along the step even at 2^-{halvings} of it"),
    "damping": (Status.STALLED, "damping grew to {damping:.3g} and no step reduced the cost"),
    "non_finite": (Status.NUMERICAL_ERROR, "non-finite residual or Jacobian"),
    "non_finite_step": (Status.NUMERICAL_ERROR, "non-finite step"),
}


def termination(reason: str, note: str | None = None, **values) -> tuple[Status, str]:
    """The shared status and message of a stop reason in TERMINATION_MESSAGES (``values`` fill
    its fields), with ``note`` in brackets after it."""
    status, text = TERMINATION_MESSAGES[reason]
    return status, text.format(**values) + (f" ({note})" if note else "")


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
    """What one back-end's solve of a :class:`~planecal.models.problem.Problem` returned.

    ``x`` holds the scaled unknowns (the free parameters' errors, then the plane unknowns) and
    ``robot`` the robot at ``x``, in the problem's convention and units.  ``status`` says how the
    solve ended (:attr:`ok` only for :attr:`Status.CONVERGED`) and ``message`` why, in the
    back-end's words; ``iterations`` counts its (outer) iterations; ``setup_time`` and
    ``solve_time`` are seconds; ``cost`` is the shared objective at ``x`` (half the squared
    residual norm plus the ridge term) and ``history`` its value per iteration where the back-end
    records it; ``info`` holds what else the back-end reports.

    Examples
    --------
    >>> import planecal
    >>> from planecal.models.simulate import paper_spec, simulate
    >>> from planecal.solvers import get_solver
    >>> data = simulate(paper_spec(gauge=True, touches_per_plane=12, seed=3))
    >>> problem = planecal.build_problem(data.nominal, data.planes, data.touches)
    >>> result = get_solver("lm").solve(problem)
    >>> result  # doctest: +ELLIPSIS
    Result(lm: converged after ... iterations, cost ..., 24 unknowns; robot 'puma560-paper')
    >>> result.ok, result.status
    (True, <Status.CONVERGED: 'converged'>)
    >>> bool(result.cost < 1e-3 * problem.start_cost)
    True
    """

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
        """Whether the back-end converged."""
        return self.status.ok

    def __repr__(self) -> str:
        return (
            f"Result({self.solver}: {self.status.value} after {self.iterations} iterations, "
            f"cost {self.cost:.4g}, {len(self.x)} unknowns; robot {self.robot.name!r})"
        )


@dataclass
class Outcome:
    """What a back-end's ``_solve`` returns; :meth:`Solver.solve` turns it into a Result."""

    x: np.ndarray
    status: Status
    message: str
    iterations: int
    history: list[float] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)
    # (at x, at the start) of the objective the back-end minimises where it is not the shared
    # squared cost (huber's): what the divergence check compares
    objective: tuple[float, float] | None = None
    residual: np.ndarray | None = (
        None  # r(x), where the loop has it: the shared checks' cost reuses it
    )


class Solver:
    name: ClassVar[str]
    requires: ClassVar[tuple[str, ...]] = ()
    formulations: ClassVar[tuple[str, ...]] = tuple(FORMULATIONS)
    supports_bounds: ClassVar[bool] = False
    supports_unknown_planes: ClassVar[bool] = True
    supports_batch: ClassVar[bool] = False  # has solve_batch(problems) -> list[Result]
    batch_is_lone: ClassVar[bool] = False  # solve_batch gives each lone solve's Result to the bit
    supports_device: ClassVar[bool] = False  # takes a torch ``device`` option
    defaults: ClassVar[dict[str, Any]] = {}
    iteration_option: ClassVar[str] = (
        "max_iterations"  # the option that caps its (outer) iterations
    )
    failure_hint: ClassVar[str] = ""  # what to try when this back-end (and only it) fails

    def __init__(self, **options):
        unknown = sorted(set(options) - set(self.defaults))
        if unknown:
            raise UnknownOptionError(
                f"solver {self.name!r} has no option(s) {', '.join(unknown)} "
                f"(options: {', '.join(sorted(self.defaults)) or 'none'})"
            )
        self.options = {**self.defaults, **options}

    def __repr__(self) -> str:
        return f"{type(self).__name__}({', '.join(f'{k}={v!r}' for k, v in self.options.items())})"

    def unsupported_reason(self, problem: Problem) -> str | None:
        """Why this back-end cannot take ``problem``, or None if it can."""
        if problem.formulation not in self.formulations:
            return f"{self.name} does not handle the {problem.formulation} formulation"
        if problem.bounds is not None and not self.supports_bounds:
            return f"{self.name} does not handle bounds"
        if problem.has_unknown_planes and not self.supports_unknown_planes:
            return f"{self.name} does not handle unknown plane parameters"
        return None

    def solve(self, problem: Problem) -> Result:
        return settle_weights(self, problem, self.solve_once(problem))

    def solve_once(self, problem: Problem) -> Result:
        """Solve with the problem as it is (for a weighted one, its weights as they are)."""
        reason = self.unsupported_reason(problem)
        if reason:
            raise UnsupportedProblemError(reason)
        if (
            not problem.n_unknowns
        ):  # the nominal model with nothing to estimate (a candidate model, a refit)
            return finish(
                self.name,
                problem,
                Outcome(problem.x0, Status.CONVERGED, "no unknowns", 0),
                0.0,
                0.0,
            )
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


REWEIGHT_TOLERANCE = 0.05  # a weight off by e costs O(e^2) of efficiency: 5 % costs < 0.3 %
MAX_REWEIGHTS = 3


def settle_weights(solver: Solver, problem: Problem, result: Result) -> Result:
    """For a problem weighted by a noise model (weights evaluated at its start): re-evaluate the
    weights at the result and solve again with them while some touch's standard deviation moved
    by more than REWEIGHT_TOLERANCE (at most MAX_REWEIGHTS times), each re-solve starting from the
    result it reweights (the weights move the minimum only a little: a few iterations, not a
    climb from the start again); ``info['reweights']`` counts the re-solves, whose times add to
    the result's."""
    reweights = 0
    while problem.is_weighted and result.ok and reweights < MAX_REWEIGHTS:
        reweighted, change = problem.reweighted(result.x)
        if change <= REWEIGHT_TOLERANCE:
            break
        problem, reweights, before = reweighted.started_at(result.x), reweights + 1, result
        result = solver.solve_once(problem)
        result.setup_time += before.setup_time
        result.solve_time += before.solve_time
    if problem.is_weighted:
        result.info["reweights"] = reweights
    return result


def finish(
    solver: str, problem: Problem, outcome: Outcome, setup_time: float, solve_time: float
) -> Result:
    """Apply the shared failure checks and build the Result."""
    x = np.asarray(outcome.x, dtype=float)
    status, message = outcome.status, outcome.message
    costs = (
        problem.cost(x, residual=outcome.residual) if np.all(np.isfinite(x)) else float("nan"),
        problem.start_cost,
    )
    cost = costs[0]
    # divergence is judged on the objective the back-end minimises: the shared cost, or its own
    judged, (end, begin) = (
        ("robust objective", outcome.objective) if outcome.objective else ("cost", costs)
    )
    if not np.isfinite(cost):
        status, message = Status.NUMERICAL_ERROR, f"non-finite result ({message})"
    elif problem.length_ratio(x) < 1 - SHRINK_LIMIT:
        status, message = (
            Status.COLLAPSED,
            (
                f"link lengths collapsed to {problem.length_ratio(x):.2g} of "
                f"nominal: shrinking the robot lowered the residual ({message})"
            ),
        )
    elif end > begin * (1 + 1e-9):
        status, message = (
            Status.DIVERGED,
            f"{judged} rose from {begin:.3g} to {end:.3g} ({message})",
        )
    robot = problem.robot_at(x) if np.all(np.isfinite(x)) else problem.robot
    return Result(
        solver,
        x,
        robot,
        status,
        message,
        outcome.iterations,
        setup_time,
        solve_time,
        cost,
        list(outcome.history),
        dict(outcome.info),
    )


def check_positive(
    solver: Solver, *names: str, integer: tuple[str, ...] = (), allow_zero: tuple[str, ...] = ()
):
    """Raise InputError (field ``solver.option``) unless each of ``names`` is a positive (or, for
    those in ``allow_zero``, non-negative) finite number, an integer for those in ``integer``."""
    for name in names:
        expect_number(
            solver.options[name],
            field=f"{solver.name}.{name}",
            integer=name in integer,
            minimum=0,
            exclusive_minimum=name not in allow_zero,
        )


def check_choice(solver: Solver, name: str, allowed) -> None:
    expect_choice(solver.options[name], allowed, field=f"{solver.name}.{name}")


def check_flags(solver: Solver, *names: str) -> None:
    for name in names:
        expect_flag(solver.options[name], field=f"{solver.name}.{name}")


@dataclass
class Step:
    """A back-end's answer at one linearisation: the step ``d``, or ``stop`` = (Status, message)
    to end the loop there.  ``settled=False`` marks an approximate step (a network stopped before
    it was stable): the loop never stops on its size."""

    d: np.ndarray | None = None
    stop: tuple[Status, str] | None = None
    settled: bool = True


def _linearise(problems: list[Problem], X) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each problem's residual and Jacobian at its x, one kinematics pass for them all; a Jacobian
    in the row-major layout residual_jacobian gives (the batched pass's point-to-plane rows are
    column-major), so the back-ends' products with it round as they do for a problem alone."""
    if len(problems) == 1:
        return [problems[0].residual_jacobian(X[0])]
    return [(r, np.ascontiguousarray(J)) for r, J in batch_residual_jacobian(problems, X)]


def _cost(problem: Problem, x, r) -> float:
    return problem.cost(x, residual=r) if np.all(np.isfinite(r)) else np.inf


def relinearise_batch(
    problems: list[Problem],
    step: Callable,
    *,
    max_iterations: int,
    xtol: float,
    ftol: float,
    halvings: int = 0,
) -> list[Outcome]:
    """The outer re-linearisation loop of the Gauss-Newton family, over same-shaped problems (one
    kinematics pass per evaluation for all of them).

    From x0, at each x: the residuals and Jacobian (non-finite: stop); ``step(idx, X, R, J)``
    (the indices of the active problems, their x, residuals and Jacobians) returns one
    :class:`Step` each.  A settled step below ``xtol`` relative to |x| ends converged, untaken.
    Otherwise x + d is evaluated; with ``halvings`` > 0 a step that raises the cost by more than
    ``ftol`` is halved up to that many times (then STALLED) and one that raises it within ftol is
    evaluated but not taken; with 0 it is taken.  A relative cost change below ``ftol`` ends
    converged.  Outcome.history: the cost at x0 and after every iteration; info: ``evaluations``,
    ``halvings``, to which the back-end adds its own."""
    size = len(problems)
    X = np.array([p.x0 for p in problems], dtype=float)
    lin = _linearise(problems, X)
    F = [_cost(p, x, r) for p, x, (r, _) in zip(problems, X, lin)]
    history = [[f] for f in F]
    info = [{"evaluations": 1, "halvings": 0} for _ in problems]
    iterations, ends = [0] * size, [None] * size
    for _ in range(max_iterations):
        for b in range(size):
            if ends[b] is None and not (
                np.all(np.isfinite(lin[b][0])) and np.all(np.isfinite(lin[b][1]))
            ):
                ends[b] = termination("non_finite")
        idx = [b for b in range(size) if ends[b] is None]
        if not idx:
            break
        trials = {}
        for b, s in zip(idx, step(idx, X[idx], [lin[b][0] for b in idx], [lin[b][1] for b in idx])):
            if s.stop is not None:
                ends[b] = s.stop
            elif not np.all(np.isfinite(s.d)):
                ends[b] = termination("non_finite_step")
            elif s.settled and np.linalg.norm(s.d) <= xtol * (np.linalg.norm(X[b]) + xtol):
                ends[b] = termination("xtol")
            else:
                trials[b] = s.d
                iterations[b] += 1
        taken = {}
        for _ in range(halvings + 1):
            if not trials:
                break
            bs = list(trials)
            for b, (r, J) in zip(
                bs, _linearise([problems[b] for b in bs], np.array([X[b] + trials[b] for b in bs]))
            ):
                info[b]["evaluations"] += 1
                F_new = _cost(problems[b], X[b] + trials[b], r)
                if not halvings or F_new <= F[b] or abs(F_new - F[b]) <= ftol * F[b]:
                    taken[b] = (trials.pop(b), r, J, F_new)
                else:
                    trials[b] = trials[b] / 2
                    info[b]["halvings"] += 1
        for b in trials:  # still rising after every halving
            history[b].append(F[b])
            ends[b] = termination("halvings", halvings=halvings)
        for b, (d, r, J, F_new) in taken.items():
            change, F_before = abs(F[b] - F_new), F[b]
            if not halvings or F_new <= F[b]:
                X[b], lin[b], F[b] = X[b] + d, (r, J), F_new
            history[b].append(F[b])
            if change <= ftol * F_before:
                ends[b] = termination("ftol")
    return [
        Outcome(
            X[b].copy(),
            *(ends[b] or termination("max_iterations", iterations=max_iterations)),
            iterations[b],
            history[b],
            info[b],
            residual=lin[b][0],
        )
        for b in range(size)
    ]


def relinearise(problem: Problem, step: Callable, **options) -> Outcome:
    """:func:`relinearise_batch` for one problem, with ``step(x, r, J) -> Step``."""
    return relinearise_batch([problem], lambda idx, X, R, J: [step(X[0], R[0], J[0])], **options)[0]


def batch_shape(problem: Problem) -> tuple:
    """What problems solved in one batch share: formulation, unknowns and residual count."""
    return problem.formulation, tuple(problem.unknown_names), problem.n_residuals


def solve_each(solver: Solver, problems: list[Problem]) -> list[Result]:
    """``[solver.solve(p) for p in problems]``, the problems of one shape in one batch where the
    back-end's batch gives each its lone Result bit for bit (``batch_is_lone``), so that many
    small solves (the model choice's refits) share their kinematics passes."""
    if not solver.batch_is_lone or len(problems) < 2:
        return [solver.solve(problem) for problem in problems]
    groups: dict[tuple, list[int]] = {}
    for i, problem in enumerate(problems):
        groups.setdefault(batch_shape(problem), []).append(i)
    results = [None] * len(problems)
    for members in groups.values():
        batch = [problems[i] for i in members]
        solved = solver.solve_batch(batch) if len(batch) > 1 else [solver.solve(batch[0])]
        for i, result in zip(members, solved):
            results[i] = result
    return results


def check_batch(solver: Solver, problems: list[Problem]) -> None:
    """Raise unless ``solver`` takes every one of ``problems`` and they have one shape (formulation,
    unknowns, residual count), as a batched solve needs."""
    for problem in problems:
        reason = solver.unsupported_reason(problem)
        if reason:
            raise UnsupportedProblemError(reason)
    mismatched = [i for i, p in enumerate(problems) if batch_shape(p) != batch_shape(problems[0])]
    if mismatched:
        raise InputError(
            f"solve_batch needs problems of one shape (formulation, unknowns, residual "
            f"count); problem {mismatched[0]} differs from problem 0",
            field="problems",
        )


def finish_batch(
    solver: Solver, problems: list[Problem], outcomes: list[Outcome], setup: float, solve: float
) -> list[Result]:
    """The Results of a batched solve: each with an equal share of the batch's setup and solve
    time, ``info['batch']`` holding the totals, its weights settled as :meth:`Solver.solve` does."""
    size, results = len(problems), []
    for problem, outcome in zip(problems, outcomes):
        outcome.info["batch"] = {"size": size, "setup_time": setup, "solve_time": solve}
        results.append(
            settle_weights(
                solver, problem, finish(solver.name, problem, outcome, setup / size, solve / size)
            )
        )
    return results


class LoopSolver(Solver):
    """A back-end on the shared loop (:func:`relinearise_batch`).  ``_stepper(problem, state)``
    gives its ``step(x, r, J) -> Step`` at that problem and the ending that completes the loop's
    Outcome.  :meth:`solve_batch` solves same-shaped problems (a task's trials) in one loop, one
    kinematics pass per evaluation for all of them (at paper size a third to a half of a lone
    problem's per problem; problems over BATCH_RESIDUALS are solved one by one), each problem's
    steps its own: every result is bit for bit the one
    :meth:`Solver.solve` gives, with an equal share of the batch's time."""

    supports_batch = batch_is_lone = True

    def _stepper(self, problem: Problem, state) -> tuple[Callable, Callable[[Outcome], Outcome]]:
        raise NotImplementedError

    def _loop_options(self) -> dict:
        """The loop's options: by default its own max_iterations, xtol and ftol options, a step that
        raises the cost halved up to MAX_HALVINGS times."""
        o = self.options
        return {
            "max_iterations": o["max_iterations"],
            "xtol": o["xtol"],
            "ftol": o["ftol"],
            "halvings": MAX_HALVINGS,
        }

    def _solve(self, problem: Problem, state) -> Outcome:
        step, end = self._stepper(problem, state)
        return end(relinearise(problem, step, **self._loop_options()))

    def solve_batch(self, problems: list[Problem]) -> list[Result]:
        check_batch(self, problems)
        if not problems or not problems[0].n_unknowns or problems[0].n_residuals > BATCH_RESIDUALS:
            return [self.solve(problem) for problem in problems]
        start = time.perf_counter()
        states = [self._setup(problem) for problem in problems]
        setup_done = time.perf_counter()
        steppers = [self._stepper(problem, state) for problem, state in zip(problems, states)]

        def step(idx, X, R, J):
            return [steppers[b][0](x, r, jac) for b, x, r, jac in zip(idx, X, R, J)]

        outcomes = relinearise_batch(problems, step, **self._loop_options())
        outcomes = [end(outcome) for (_, end), outcome in zip(steppers, outcomes)]
        return finish_batch(
            self, problems, outcomes, setup_done - start, time.perf_counter() - setup_done
        )


PLUGIN_GROUP = "planecal.solvers"  # the entry-point group a separate package adds back-ends to


class PluginError(UnknownSolverError):
    """A plug-in back-end that cannot be used (its import failed, it names no Solver subclass of
    its entry point's name, or another package registers the same name); the message names the
    entry point and its package, on one line."""


def _qualified(cls: type) -> str:
    return f"{cls.__module__}.{cls.__qualname__}"


def _describe(point: EntryPoint) -> str:
    dist = getattr(point, "dist", None)
    package = f"package {dist.name} {dist.version}" if dist is not None else "an unknown package"
    return f"entry point '{point.name} = {point.value}' of {package}"


class Registry(MutableMapping):
    """The back-ends by name: the built-in ones, registered as their modules are imported, then
    the plug-ins, the entry points of the PLUGIN_GROUP group of installed packages.

    A plug-in is loaded only when its name is looked up or when every back-end is listed
    (iteration), so importing planecal stays light.  Its entry point names a :class:`Solver`
    subclass whose ``name`` is the entry point's, or a module holding one (registered on import
    or not).  One that cannot be loaded raises :class:`PluginError` when looked up and is left
    out of listings with one warning; a plug-in cannot take a built-in back-end's name (the
    built-in is kept, the plug-in skipped with a warning).  ``name in REGISTRY`` loads nothing:
    it is true for every discovered plug-in name, a broken one's included, so a lookup reports
    what is wrong with it.  Entry points are discovered once; :meth:`refresh` discovers again."""

    def __init__(self):
        self._classes: dict[str, type[Solver]] = {}
        self._plugins: dict[str, list[EntryPoint]] | None = None  # discovered, by name
        self._loaded: set[str] = set()  # the names in _classes that came from a plug-in
        self._broken: dict[str, str] = {}  # a plug-in's name -> why it cannot be used
        self._warned: set[str] = set()
        self._loading = False  # a plug-in's entry point is being loaded

    def __getitem__(self, name: str) -> type[Solver]:
        if name in self._classes:
            return self._classes[name]
        if isinstance(name, str) and name in self._discovered():
            return self._load(name)
        raise KeyError(name)

    def __setitem__(self, name: str, cls: type[Solver]) -> None:
        self._classes[name] = cls

    def __delitem__(self, name: str) -> None:
        del self._classes[name]
        self._loaded.discard(name)

    def __contains__(self, name) -> bool:
        return isinstance(name, str) and (name in self._classes or name in self._discovered())

    def __iter__(self) -> Iterator[str]:
        for name, points in list(self._discovered().items()):
            if name not in self._classes:
                try:
                    self._load(name)
                except PluginError as exc:
                    self._warn(name, f"{exc}; skipped")
            elif name not in self._loaded and not any(
                self._classes[name].__module__ == point.module for point in points
            ):
                where = ", ".join(_describe(point) for point in points)
                self._warn(
                    name,
                    f"solver plug-in {name!r} ({where}) is skipped: {name!r} is a "
                    "built-in back-end's name",
                )
        return iter(list(self._classes))

    def __len__(self) -> int:
        return sum(1 for _ in self)

    def add(self, cls: type[Solver]) -> None:
        """Register ``cls`` under its name, unless another class holds that name already."""
        taken = self._classes.get(cls.name)
        if taken is not None and _qualified(taken) != _qualified(cls):
            raise SolverError(f"solver name {cls.name!r} is taken by {_qualified(taken)}")
        self._classes[cls.name] = cls
        if self._loading:  # registered by a plug-in's module as it is imported
            self._loaded.add(cls.name)

    def refresh(self) -> None:
        """Forget the plug-ins and discover the entry points again at the next lookup (after
        ``sys.path`` changed, or a package was installed into the running interpreter)."""
        for name in self._loaded:
            self._classes.pop(name, None)
        self._plugins, self._loaded, self._broken, self._warned = None, set(), {}, set()

    def _discovered(self) -> dict[str, list[EntryPoint]]:
        if self._plugins is None:
            from importlib.metadata import entry_points  # only where plug-ins are looked for

            self._plugins = {}
            for point in entry_points(group=PLUGIN_GROUP):
                self._plugins.setdefault(point.name, []).append(point)
        return self._plugins

    def _warn(self, name: str, message: str) -> None:
        if name not in self._warned:
            self._warned.add(name)
            warnings.warn(message, RuntimeWarning, stacklevel=3)

    def _load(self, name: str) -> type[Solver]:
        if name not in self._broken:
            points = self._plugins[name]
            try:
                self._classes[name] = self._solver_class(name, points)
                self._loaded.add(name)
                return self._classes[name]
            except PluginError as exc:
                self._classes.pop(name, None)  # what a module registered before it failed
                self._broken[name] = str(exc)
        raise PluginError(self._broken[name])

    def _solver_class(self, name: str, points: list[EntryPoint]) -> type[Solver]:
        """The Solver subclass entry point ``points[0]`` names, or PluginError saying why not."""
        where = ", ".join(_describe(point) for point in points)

        def fail(why: str) -> PluginError:
            return PluginError(one_line(f"solver plug-in {name!r} ({where}) cannot be used: {why}"))

        if len(points) > 1:
            raise fail("more than one package registers that name")
        self._loading = True
        try:
            target = points[0].load()
        except Exception as exc:  # any failure of a third-party import is the plug-in's
            raise fail(f"loading it raised {type(exc).__name__}: {exc}") from None
        finally:
            self._loading = False
        if isinstance(target, ModuleType):
            found = [
                c
                for c in [self._classes.get(name), *vars(target).values()]
                if isinstance(c, type)
                and issubclass(c, Solver)
                and getattr(c, "name", None) == name
            ]
            if not found:
                raise fail(f"module {target.__name__} holds no Solver subclass named {name!r}")
            target = found[0]
        if not (isinstance(target, type) and issubclass(target, Solver)):
            raise fail(f"{points[0].value} is not a subclass of planecal.solvers.Solver")
        if getattr(target, "name", None) != name:
            raise fail(
                f"its class {target.__qualname__} is named {getattr(target, 'name', None)!r}, "
                f"not {name!r}"
            )
        return target


REGISTRY = Registry()
DEFAULT_SOLVER = "lm"  # the back-end calibrate and the reports use unless told otherwise


def register(cls: type[Solver]) -> type[Solver]:
    """Class decorator: register a back-end under its ``name`` (a taken name raises SolverError).

    Parameters
    ----------
    cls : type[Solver]
        The back-end class; its ``name`` is what ``--solver`` and experiment configs call it.

    Returns
    -------
    type[Solver]
        ``cls`` itself.
    """
    REGISTRY.add(cls)
    return cls


def installed(cls: type[Solver]) -> bool:
    return all(importlib.util.find_spec(module) is not None for module in cls.requires)


def available() -> list[str]:
    """Names of the back-ends whose dependencies are installed: the built-in ones, then the
    plug-ins (loaded by this listing; a broken one is left out with a warning)."""
    return [name for name, cls in REGISTRY.items() if installed(cls)]


def get_solver(name: str, **options) -> Solver:
    if name not in REGISTRY:
        raise UnknownSolverError(f"unknown solver {name!r} (available: {', '.join(available())})")
    if not installed(REGISTRY[name]):
        missing = [m for m in REGISTRY[name].requires if importlib.util.find_spec(m) is None]
        raise UnknownSolverError(
            f"solver {name!r} needs {', '.join(missing)}, which is not installed "
            f"(available: {', '.join(available())})"
        )
    return REGISTRY[name](**options)
