"""A second start against local minima.  When the problem is large for its data (fewer than
``selection.SMALL_DATA_RATIO`` residuals per unknown) the objective can have several minima near the
nominal robot, and back-ends that all start there can all end in the same worse one.  The
calibration then solves again from a seeded start that moves every free parameter by about one prior
scale (:class:`planecal.models.priors.PriorScales`), keeps the lower minimum and reports both costs.
It costs one more solve, only for those problems (cross-validation refits get none)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planecal.models.formatting import format_number
from planecal.models.priors import PriorScales
from planecal.models.problem import Problem
from planecal.solvers import Result, Solver

START_SEED = 1
SAME_COST = 1e-6  # relative: two minima within this are one


@dataclass
class Starts:
    """The cost each start ended at (NaN: not a success, ``statuses`` says how), which one was
    kept, and the second solve's time."""

    costs: list[float]
    statuses: list[str]
    kept: int
    time: float

    @property
    def spread(self) -> float:
        ok = [c for c in self.costs if np.isfinite(c)]
        return max(ok) - min(ok)

    def describe(self) -> str:
        nominal, second = (
            format_number(c) if np.isfinite(c) else s for c, s in zip(self.costs, self.statuses)
        )
        if not np.isfinite(self.costs[1]):
            outcome = "kept the nominal start's minimum"
        elif self.spread <= SAME_COST * max(self.costs):
            outcome = "the same minimum"
        else:
            outcome = (
                f"kept the {'second' if self.kept else 'nominal'} start's, lower by "
                f"{format_number(self.spread)}: the objective has several minima here"
            )
        return (
            "second start (every free parameter moved by about one prior scale, "
            f"{format_number(self.time, 3)} s more): cost {nominal} from the nominal start, "
            f"{second} from the second; {outcome}"
        )


def second_start(problem: Problem, scales: PriorScales) -> np.ndarray:
    """A seeded start: each free parameter moved by a
    normal draw of its prior scale, planes as fitted."""
    z = np.random.default_rng(START_SEED).standard_normal(problem.n_params)
    x = np.zeros(problem.n_unknowns)
    x[: problem.n_params] = (
        z * scales.per_parameter(problem.robot)[problem.free_index] / problem.param_scale
    )
    return x


def compare_starts(
    solver: Solver, problem: Problem, first: Result, scales: PriorScales
) -> tuple[Result, Starts]:
    """``first`` (solved from the nominal start) or the solve from :func:`second_start`,
    whichever ends lower in the shared objective, and both costs."""
    other = solver.solve(problem.started_at(second_start(problem, scales)))
    results = [first, other]
    costs = [r.cost if r.ok else np.nan for r in results]
    kept = 1 if np.isfinite(costs[1]) and costs[1] < costs[0] * (1 - SAME_COST) else 0
    starts = Starts(
        costs, [r.status.value for r in results], kept, other.setup_time + other.solve_time
    )
    return results[kept], starts
