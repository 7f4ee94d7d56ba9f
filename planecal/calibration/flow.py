"""The calibration flow of :func:`calibrate` (and so of ``planecal calibrate``): check the inputs,
switch near-parallel joints to Hayati's beta (:mod:`planecal.models.parallel_axes`), fit and gate
the model (:mod:`.fit`), and refuse a result that failed or is implausible with the cause the
evidence shows (:mod:`.causes`); else record it (:mod:`.record`)."""

from __future__ import annotations

from planecal.calibration.causes import diagnose
from planecal.calibration.fit import DEFAULT_FORMULATION, Settings, attempt, estimated_noise
from planecal.calibration.gate import check_nominal, refusal, touch_noise
from planecal.calibration.map_fit import NoiseLevel, declared_noise
from planecal.calibration.record import Calibration
from planecal.models.checks import expect_choice, expect_number
from planecal.models.data import PlaneSet, TouchSet
from planecal.models.errors import InputError, PlanecalError
from planecal.models.kinematics import Robot
from planecal.models.noise import NoiseModel
from planecal.models.parallel_axes import near_parallel_joints, with_beta
from planecal.models.priors import PriorScales
from planecal.models.problem import FORMULATIONS
from planecal.solvers import DEFAULT_SOLVER, Solver, SolverError, UnknownSolverError, get_solver

WEIGHTED_FORMULATION = "weighted-point-to-plane"
WEIGHTED_NOISE = NoiseLevel(
    1.0, "a weighted residual's, by its noise model", unit="noise-model sigma"
)


def check_formulation(formulation: str) -> None:
    expect_choice(formulation, FORMULATIONS, field="--formulation")


class ImplausibleResultError(PlanecalError):
    """A converged result that failed the plausibility gate; the message names what and why."""


def make_solver(name: str, max_iterations: int | None = None) -> Solver:
    """The back-end ``name``, its own iteration option set to ``max_iterations`` where given."""
    try:
        cls = type(get_solver(name))
    except UnknownSolverError as exc:
        raise UnknownSolverError(f"--solver: {exc}") from None
    if max_iterations is None:
        return cls()
    expect_number(max_iterations, field="--max-iterations", integer=True, minimum=1)
    return cls(**{cls.iteration_option: int(max_iterations)})


def check_prior(prior: bool, ridge) -> None:
    if prior and ridge is not None:
        raise InputError(
            "--prior sets Lambda from the prior scales and the noise; give --prior or --ridge, "
            "not both",
            field="--ridge",
        )


def default_formulation(noise: NoiseModel | None) -> str:
    """The recommended estimator: weighted by the noise model where one is known."""
    return WEIGHTED_FORMULATION if noise is not None else DEFAULT_FORMULATION


def calibrate(
    robot: Robot,
    planes: PlaneSet,
    touches: TouchSet,
    *,
    solver: str = DEFAULT_SOLVER,
    formulation: str | None = None,
    free="auto",
    ridge=None,
    prior: bool = False,
    noise=None,
    noise_model: NoiseModel | None = None,
    prior_scales: PriorScales | None = None,
    max_iterations: int | None = None,
    accept_implausible: bool = False,
    sources: dict[str, str] | None = None,
) -> Calibration:
    """Check, build the problem, solve it and gate the result; raise a PlanecalError on anything
    that fails, naming its cause.

    ``formulation``: default weighted-point-to-plane where ``noise_model`` (a NoiseModel) is
    given, else point-to-plane; weighted-point-to-plane without one estimates the noise model from
    the residuals of an unweighted fit first (the problem's ``noise.source`` says which).
    ``free``: ``"auto"`` (default: the minimal identifiable set, or for small data the model
    cross-validation chooses, see :mod:`.selection`), ``"identifiable"``, ``"all"`` or names.
    ``prior_scales``: prior scales of the parameter errors, for the gate and ``prior`` (default:
    the robot file's ``prior:`` over planecal's defaults).  ``prior``: a MAP fit with them on the
    free set (every parameter with ``"auto"``).  ``noise``: the readings' standard deviation in
    the robot's length unit; the gate judges the residual against it (default: a touch probe's)
    and the MAP fit weights with it (default: estimated, or assumed where too few residuals).
    ``max_iterations``: the back-end's iteration cap.  ``accept_implausible``: return a result
    that fails the gate (its ``plausibility`` says so) instead of raising.  ``sources``: where the
    robot, touches and planes came from, for the report."""
    sources = dict(sources or {})
    formulation = default_formulation(noise_model) if formulation is None else formulation
    check_formulation(formulation)
    check_prior(prior, ridge)
    check_nominal(robot, file=sources.get("robot"))
    declared = None if noise is None else declared_noise(noise)
    scales = PriorScales.for_robot(robot) if prior_scales is None else prior_scales
    hayati = near_parallel_joints(robot, scales)
    robot = with_beta(robot, hayati)  # the calibrated robot carries the beta (see the module text)
    backend = make_solver(solver, max_iterations)
    gate_noise = touch_noise(robot, None if declared is None else declared.sigma)
    if formulation == WEIGHTED_FORMULATION:
        if noise is not None:
            raise InputError(
                "--noise is the readings' sigma of an unweighted fit; the weighted fit takes "
                "--encoder-noise, --probe-step, --repeatability",
                field="--noise",
            )
        noise_model = noise_model or estimated_noise(
            backend, robot, planes, touches, "identifiable" if free == "auto" else free, ridge
        )
        declared = WEIGHTED_NOISE  # the MAP prior's weight: a weighted residual has unit variance
    settings = Settings(
        backend,
        formulation,
        free,
        ridge,
        prior,
        scales,
        declared,
        *gate_noise,
        noise_model=noise_model,
    )
    fit = attempt(robot, planes, touches, settings)
    result = fit.result
    if not result.ok or not (fit.plausibility.passed or accept_implausible):
        causes = diagnose(robot, planes, touches, settings, result, fit.selection)
        if not result.ok:
            message = " ".join(result.message.split())
            raise SolverError(
                f"back-end {result.solver!r} ended {result.status.value} after {result.iterations} "
                f"iterations ({message}); no calibrated robot written."
                + (" Cause: " + " ".join(map(str, causes)) if causes else "")
            )
        raise ImplausibleResultError(refusal(fit.plausibility, [str(c) for c in causes]))
    return Calibration(
        robot,
        planes,
        touches,
        fit.problem,
        fit.problem_all,
        fit.identifiability,
        settings.solver,
        result,
        sources,
        noise=fit.noise,
        selection=fit.selection,
        starts=fit.starts,
        plausibility=fit.plausibility,
        hayati=hayati,
        weak=fit.weak,
        classification=fit.classification,
        judged_noise=fit.judged_noise,
        prior_scales=scales,
    )
