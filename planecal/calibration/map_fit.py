"""The prior-weighted (MAP) fit: eq. 8's Lambda with a meaning.  With Gaussian readings of
standard deviation sigma and Gaussian parameter errors of the per-class prior scales
(:class:`planecal.models.priors.PriorScales`), the posterior mode minimises the shared objective
with Lambda = sigma^2 / prior scale^2 per parameter in the problem's scaled unknowns.  Every
prior row adds an equation, so the fit is well posed with every parameter free however few the
touches.  sigma is declared by the user, estimated with the prior scales by restricted maximum
likelihood (:mod:`.evidence`), estimated from a least-squares fit with enough degrees of freedom,
chosen by cross-validation (:mod:`.model_choice`), or assumed (the paper's probe accuracy), and the
summary says which."""

from __future__ import annotations

from dataclasses import dataclass

from planecal.models.checks import expect_number
from planecal.models.errors import InputError
from planecal.models.formatting import format_number
from planecal.models.identifiability import residual_sigma
from planecal.models.priors import PriorScales, assumed_noise, prior_ridge
from planecal.models.problem import Problem
from planecal.solvers import Solver

MIN_NOISE_DOF = (
    10  # residual degrees of freedom below which a fit's residual does not estimate the noise
)


@dataclass(frozen=True)
class NoiseLevel:
    """Standard deviation of a residual (the robot's length unit) and where it came from."""

    sigma: float
    source: str
    unit: str | None = None  # where not the robot's length unit (a weighted fit's residuals)
    dof: float = float("inf")  # degrees of freedom of an estimate (inf: declared or assumed)
    given: bool = False  # declared, or measured apart from the fit (repeated samples' scatter)

    def describe(self, unit: str) -> str:
        return f"noise sigma {format_number(self.sigma)} {self.unit or unit} ({self.source})"


# the level of a weighted fit's residuals: each divided by its touch's sigma has unit variance
WEIGHTED_NOISE = NoiseLevel(
    1.0, "a weighted residual's, by its noise model", unit="noise-model sigma"
)


def declared_noise(value) -> NoiseLevel:
    return NoiseLevel(
        expect_number(value, field="noise", minimum=0.0, exclusive_minimum=True),
        "declared",
        given=True,
    )


def noise_level(
    minimal: Problem, solver: Solver, declared: NoiseLevel | None = None, solve=None
) -> NoiseLevel:
    """``declared``, else sigma^2 = |r|^2 / (N - n) of the least-squares fit of the minimal
    identifiable set (``minimal``, no ridge) where it has MIN_NOISE_DOF degrees of freedom, else
    the assumed level (the paper's probe accuracy).  A declared or assumed level is a length, so
    it applies only to residuals that are lengths (homogeneous of degree 1 in them).  ``solve``:
    what fits ``minimal`` (``solver.solve`` unless given: the model choice shares the fit)."""
    lengths = minimal.formulation_rule.degree == 1
    if declared is not None and not lengths:
        raise InputError(
            f"`noise` is a length, but {minimal.formulation} residuals are not: leave it out to "
            "estimate their noise from the fit, or use `formulation='point-to-plane'`",
            field="noise",
        )
    if declared is not None:
        return declared
    dof = minimal.n_residuals - minimal.n_unknowns
    if dof < MIN_NOISE_DOF:
        why = (
            f"the least-squares fit of the minimal identifiable set leaves {max(dof, 0)} of the "
            f"{MIN_NOISE_DOF} degrees of freedom needed to estimate it"
        )
    else:
        fit = (solve or solver.solve)(minimal)
        if fit.ok:
            return NoiseLevel(
                residual_sigma(minimal, fit.x)[0],
                "estimated from the residual of the least-squares fit of "
                f"the minimal identifiable set, {dof} degrees of freedom",
                dof=float(dof),
            )
        why = f"the least-squares fit of the minimal identifiable set ended {fit.status.value}"
    if not lengths:
        raise InputError(
            f"a MAP fit weights the prior with the noise of the {minimal.formulation} residuals, "
            f"which are not lengths, so it must be estimated from the fit, but {why}: use "
            "point-to-plane or record more touches",
            field="prior",
        )
    return NoiseLevel(
        assumed_noise(minimal.robot),
        f"assumed, the paper's probe accuracy: {why}; declare it with `noise`",
    )


def on(problem_all: Problem, free_names, ridge=None) -> Problem:
    """The problem on ``free_names`` with ``ridge``, on
    the touches and plane groups of ``problem_all``."""
    p = problem_all
    return Problem(
        p.robot,
        p.planes,
        p.touches,
        p.formulation,
        list(free_names),
        ridge,
        None,
        p.groups,
        p.noise,
    )


def map_problem(
    problem_all: Problem, free_names, noise: NoiseLevel, scales: PriorScales
) -> Problem:
    """The MAP problem on ``free_names`` (touches and plane groups of ``problem_all``)."""
    return on(
        problem_all, free_names, prior_ridge(on(problem_all, free_names), noise.sigma, scales)
    )
