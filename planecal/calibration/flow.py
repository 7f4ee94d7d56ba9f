"""The calibration flow of :func:`calibrate` (and so of ``planecal calibrate``): check the inputs,
switch near-parallel joints to Hayati's beta (:mod:`planecal.models.parallel_axes`), fit and gate
the model (:mod:`.fit`), and refuse a result that failed or is implausible with the cause the
evidence shows (:mod:`.causes`); else record it (:mod:`.record`)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from planecal.calibration.causes import diagnose, refusal
from planecal.calibration.compliance_choice import resolve_compliance
from planecal.calibration.fit import DEFAULT_FORMULATION, Settings, attempt, estimated_noise
from planecal.calibration.map_fit import WEIGHTED_NOISE, NoiseLevel, declared_noise
from planecal.calibration.record import Calibration
from planecal.calibration.weighting import WEIGHTED_FORMULATION, default_weighting
from planecal.models.checks import expect_choice, expect_flag, expect_number, shown
from planecal.models.contacts import Samples, combine_samples
from planecal.models.data import PlaneSet, TouchSet
from planecal.models.errors import InputError, PlanecalError
from planecal.models.formatting import format_number
from planecal.models.formulations import FORMULATIONS
from planecal.models.kinematics import Robot
from planecal.models.noise import NoiseModel
from planecal.models.parallel_axes import near_parallel_joints, with_beta
from planecal.models.priors import PriorScales, assumed_noise, mm_per_unit
from planecal.solvers import DEFAULT_SOLVER, Solver, SolverError, UnknownSolverError, get_solver

LENGTH_LIMIT_MM = 1e5  # a nominal link length beyond 100 m is a typo, not a robot
LENGTH_RATIO_LIMIT = 100.0  # nor is one 100 times the sum of all the others


def check_type(value, kind: type, name: str, *, optional: bool = False) -> None:
    """A TypeError naming the parameter ``name`` where ``value`` is not a ``kind`` (or None,
    where ``optional``): a mistake in the call, not bad data."""
    if not (isinstance(value, kind) or (optional and value is None)):
        expected = kind.__name__ + (" or None" if optional else "")
        raise TypeError(f"{name} must be a {expected}, got {type(value).__name__}")


def check_formulation(formulation: str) -> None:
    expect_choice(formulation, FORMULATIONS, field="formulation")


class ImplausibleResultError(PlanecalError):
    """A converged result that failed the plausibility gate; the message names what and why."""


def make_solver(name: str, max_iterations: int | None = None) -> Solver:
    """The back-end ``name``, its own iteration option set to ``max_iterations`` where given."""
    try:
        cls = type(get_solver(name))
    except UnknownSolverError as exc:
        raise UnknownSolverError(f"`solver`: {exc}") from None
    if max_iterations is None:
        return cls()
    expect_number(max_iterations, field="max_iterations", integer=True, minimum=1)
    return cls(**{cls.iteration_option: int(max_iterations)})


FREE_SETS = ("auto", "identifiable", "all", "dh")


def check_free(free) -> None:
    """``free`` is one of :data:`FREE_SETS` or a non-empty list of names (the problem checks that
    the robot has them)."""
    if isinstance(free, str):
        expect_choice(free, FREE_SETS, field="free")
        return
    names = list(free) if isinstance(free, list | tuple) else None
    if not names or not all(isinstance(name, str) for name in names):
        raise InputError(
            f"expected {', '.join(map(repr, FREE_SETS))} or a non-empty list of parameter names, "
            f"got {shown(free)}",
            field="free",
        )


def check_prior(prior: bool, ridge) -> None:
    """``prior`` a bool, ``ridge`` None, a number >= 0 or ``{name: number >= 0}``, not both."""
    expect_flag(prior, field="prior")
    if isinstance(ridge, Mapping):
        for name, value in ridge.items():
            expect_number(value, field=f"ridge[{name!r}]", minimum=0.0)
    elif ridge is not None:
        expect_number(ridge, field="ridge", minimum=0.0)
    if prior and ridge is not None:
        raise InputError(
            "`prior=True` sets Lambda from the prior scales and the noise; give `prior=True` or "
            "`ridge`, not both",
            field="ridge",
        )


def touch_noise(robot: Robot, level: NoiseLevel | None, declared: bool) -> tuple[float, bool]:
    """The RMS touch noise the gate judges against, in the robot's length unit: ``level`` (the
    user's, or the samples' scatter), else the default; and whether the user ``declared`` it."""
    return (assumed_noise(robot), False) if level is None else (level.sigma, declared)


def check_nominal(robot: Robot, *, file=None) -> None:
    """Refuse absurd nominal lengths (beyond LENGTH_LIMIT_MM, or LENGTH_RATIO_LIMIT times the sum
    of the robot's other lengths; and a length unit they cannot be converted from): no calibration
    can start from them."""
    is_length = robot.is_length
    values = robot.parameters[is_length]
    lengths = np.abs(values)
    unit, limit = robot.length_unit, LENGTH_LIMIT_MM / mm_per_unit(robot)
    others = lengths.sum() - lengths
    absurd = (lengths > limit) | ((others > 0) & (lengths > LENGTH_RATIO_LIMIT * others))
    for k in np.flatnonzero(absurd)[:1]:
        name = np.array(robot.parameter_names)[is_length][k]
        why = (
            f"beyond {format_number(limit)} {unit}"
            if lengths[k] > limit
            else f"{format_number(lengths[k] / others[k])} times the sum of the robot's other "
            f"lengths"
        )
        raise InputError(
            f"nominal {name} = {format_number(float(values[k]))} {unit} is {why}: a typo or a "
            f"wrong "
            "unit in the robot file",
            file=file,
            field=str(name),
        )


def declared_classes(robot: Robot, scales: PriorScales) -> tuple[str, ...]:
    """The prior classes the user declared: in the robot file's ``prior:`` or set to other than
    planecal's default (the evidence estimates the others from the data)."""
    default = PriorScales()
    given = set(robot.prior or {})
    return tuple(
        c for c in PriorScales.CLASSES if c in given or getattr(scales, c) != getattr(default, c)
    )


def scatter_noise(samples: Samples, unit: str) -> NoiseLevel:
    """The noise of a contact (its samples' mean) from the samples' scatter, with its degrees of
    freedom: the level the fit of the contacts is weighed and judged at where none is declared
    (:mod:`planecal.models.contacts`)."""
    return NoiseLevel(
        samples.contact_sigma,
        f"{samples.describe(unit)}; a contact's mean",
        dof=float(samples.dof),
        given=True,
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
    free: str | Sequence[str] = "auto",
    ridge: float | Mapping[str, float] | None = None,
    prior: bool = False,
    noise: float | None = None,
    noise_model: NoiseModel | None = None,
    prior_scales: PriorScales | None = None,
    max_iterations: int | None = None,
    accept_implausible: bool = False,
    sources: dict[str, str] | None = None,
    compliance: str | Sequence | None = None,
) -> Calibration:
    """Calibrate ``robot`` from its ``touches`` on ``planes``: check the inputs, fit the
    identifiable parameters and gate the result, or refuse it naming the cause.

    Near-parallel consecutive joints get Hayati's beta (DH's offset is ill-conditioned there);
    the result must converge and pass the plausibility gate (identified errors within the prior
    scales, the residual consistent with the touch noise, the robot's size kept), else the
    evidence (slips, outliers, swapped columns, unidentifiable directions) names why not.

    Parameters
    ----------
    robot : Robot
        The nominal model (:func:`planecal.load_robot`).
    planes : PlaneSet
        What is known of the planes (:func:`planecal.load_planes`): normals, offsets, gauges.
    touches : TouchSet
        The touches (:func:`planecal.load_touches`).
    solver : str
        The back-end (:func:`planecal.solvers.available` lists them).
    formulation : str, optional
        The residuals: ``"point-to-plane"``, ``"aligned-difference"``, ``"normal-consistency"``
        or ``"weighted-point-to-plane"``; default the weighted one where ``noise_model`` is
        given, else point-to-plane and then, where no ``noise`` is declared and its residuals
        can estimate the noise model, the weighted one by that estimate
        (:mod:`.weighting`; ``weighting`` of the result says which and why).  The weighted one
        without a noise model estimates it from the residuals of an unweighted fit first.
    free : str or list of str
        ``"auto"`` (a minimal identifiable set, or for small data the model cross-validation
        chooses: nominal, that set or a MAP fit of every parameter), ``"identifiable"``,
        ``"dh"`` (a minimal identifiable set of the DH rows, base and tool, no Hayati beta: what
        Universal Robots' calibration can hold), ``"all"`` or parameter names.
    ridge : float or dict, optional
        Lambda on the scaled parameter errors: one value, or ``{name: value}``.
    prior : bool
        A MAP fit: Lambda from ``prior_scales`` and the noise level, on the free set (every
        parameter with ``free="auto"``); not with ``ridge``.
    noise : float, optional
        The touches' standard deviation from their planes, in the robot's length unit: the gate
        judges the residual against it and ``prior`` weighs with it; default estimated from the
        touches with the prior scales (:mod:`.evidence`; a touch probe's 0.1 mm only where they
        cannot fix it); not with the weighted formulation.
    noise_model : NoiseModel, optional
        Encoder noise, retract step and repeatability, for the weighted formulation.
    prior_scales : PriorScales, optional
        Prior standard deviations of the parameter errors, for the gate and ``prior`` (default
        the robot file's ``prior:`` over planecal's defaults); a class left at planecal's default
        is estimated from the touches where they identify it (``variance_components`` of the
        result).
    max_iterations : int, optional
        The back-end's iteration cap (default its own).
    accept_implausible : bool
        Return a result that fails the gate (its ``plausibility`` says what failed) instead of
        raising.
    sources : dict, optional
        Where the robot, touches and planes came from (``{"robot": path, ...}``), for the
        report's provenance and the output checks.
    compliance : str or list, optional
        Joint compliance under gravity (needs the links' masses): the joints whose compliance
        c_i (rad per N m, dq_i = c_i tau_i(q)) to fit, as numbers from 1 or joint names, or
        ``"auto"``: every revolute joint gravity loads where cross-validation finds the
        gain significant, else none (``compliance_choice`` of the result says which).  Default
        the robot file's (a link's ``compliance:``).

    Returns
    -------
    Calibration
        ``robot`` (the calibrated robot), ``summary()``, ``report(directory)``, ``save(path)``
        and ``to_dict()``.

    Raises
    ------
    InputError
        A bad argument or input (the message names the parameter), or too few touches for the
        free parameters.
    UnknownSolverError
        ``solver`` is not a registered back-end.
    SolverError
        The back-end did not converge; the message says why and what to change.
    ImplausibleResultError
        The result converged but failed the plausibility gate; the message names the check and
        the cause.
    TypeError
        ``robot``, ``planes``, ``touches``, ``noise_model`` or ``prior_scales`` is not what it
        must be (a Robot, PlaneSet, TouchSet, NoiseModel, PriorScales).

    Examples
    --------
    >>> import planecal
    >>> from planecal.models.simulate import paper_spec, simulate
    >>> data = simulate(paper_spec(gauge=True, seed=0))
    >>> calibration = planecal.calibrate(data.nominal, data.planes, data.touches)
    >>> calibration  # doctest: +ELLIPSIS
    Calibration('puma560-paper' from 160 touches on 4 planes: lm (point-to-plane) converged in
                ... iterations, 22 of 25 parameters fitted; plausible)
    >>> bool(abs(calibration.robot.a[1] - data.actual.a[1]) < 0.1)  # a2 as the actual robot's
    True
    >>> planecal.calibrate(data.nominal, data.planes, data.touches, solver="newton9")
    Traceback (most recent call last):
    ...
    planecal.solvers.base.UnknownSolverError: `solver`: unknown solver 'newton9' (available: ...)
    """
    sources = {str(role): str(path) for role, path in (sources or {}).items()}
    weigh_by_default = formulation is None and noise_model is None and noise is None
    formulation = default_formulation(noise_model) if formulation is None else formulation
    check_type(robot, Robot, "robot")
    check_type(planes, PlaneSet, "planes")
    check_type(touches, TouchSet, "touches")
    check_type(noise_model, NoiseModel, "noise_model", optional=True)
    check_type(prior_scales, PriorScales, "prior_scales", optional=True)
    check_formulation(formulation)
    check_free(free)
    check_prior(prior, ridge)
    expect_flag(accept_implausible, field="accept_implausible")
    check_nominal(robot, file=sources.get("robot"))
    samples = None if touches.markers is None else combine_samples(robot, planes, touches)
    touches = touches if samples is None else samples.contacts
    declared = None if noise is None else declared_noise(noise)
    if declared is None and samples is not None and samples.sigma > 0:  # (NaN: no repeats)
        declared = scatter_noise(samples, robot.length_unit)
    scales = PriorScales.for_robot(robot) if prior_scales is None else prior_scales
    hayati = [] if free == "dh" else near_parallel_joints(robot, scales)  # "dh": no beta added
    robot = with_beta(robot, hayati)  # the calibrated robot carries the beta (see the module text)
    backend = make_solver(solver, max_iterations)
    robot, compliance_choice = resolve_compliance(robot, planes, touches, compliance, backend)
    gate_noise = touch_noise(robot, declared, noise is not None)
    if formulation == WEIGHTED_FORMULATION:
        if noise is not None:
            raise InputError(
                "`noise` is the readings' sigma of an unweighted fit; the weighted fit takes "
                "`noise_model`",
                field="noise",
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
        declared_scales=declared_classes(robot, scales),
    )
    fit = attempt(robot, planes, touches, settings)
    weighting = None
    if weigh_by_default and samples is None:
        fit, settings, weighting = default_weighting(robot, planes, touches, settings, fit)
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
        variance_components=fit.variance,
        samples=samples,
        compliance_choice=compliance_choice,
        weighting=weighting,
    )
