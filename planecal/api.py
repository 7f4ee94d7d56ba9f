"""The library functions behind the ``planecal`` commands other than ``calibrate`` (whose function
is :func:`planecal.calibrate`): :func:`simulate`, :func:`identifiability`, :func:`plan`,
:func:`predict`, :func:`import_urdf` and :func:`export_urdf`.  Each command parses its arguments,
calls one of them and prints or writes what it returns.

Every function imports the modules it needs when it is called, so that ``import planecal`` and a
command load only what they use.  Errors are :class:`~planecal.models.errors.InputError`\\s whose
field is the parameter at fault (the command line shows the flag that sets it).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from planecal.models.checks import expect_choice, expect_number, shown
from planecal.models.errors import InputError

if TYPE_CHECKING:
    from planecal.models.data import PlaneSet, TouchSet
    from planecal.models.design import Plan
    from planecal.models.identifiability import IdentifiabilityReport, WeakDirection
    from planecal.models.kinematics import Robot
    from planecal.models.noise import NoiseModel
    from planecal.models.parallel_axes import HayatiJoint
    from planecal.models.simulate import SimulatedDataset

TELL = ("normals", "nothing", "all")  # what simulated planes tell the calibration
ASSUMED_RETRACT_MM = 0.1  # the paper's retract step: the noise a plan assumes where none is given


def _check_robot(robot) -> None:
    from planecal.models.kinematics import Robot

    if not isinstance(robot, Robot):
        raise TypeError(
            f"robot must be a Robot (planecal.load_robot reads one), got {type(robot).__name__}"
        )


def _numbers(values, count: int, *, field: str, what: str) -> list[float]:
    """``values`` as ``count`` finite numbers, else an InputError naming ``field``."""
    try:
        items = list(values)
    except TypeError:
        items = []
    if len(items) != count:
        raise InputError(f"expected {what}, got {shown(values)}", field=field)
    return [float(expect_number(v, field=field)) for v in items]


# -- simulate ---------------------------------------------------------------------------------


def simulate(
    robot: Robot,
    planes: PlaneSet,
    touches: int = 40,
    *,
    test_touches: int = 10,
    errors=(2.0, 0.02),
    noise: float = 0.0,
    tell: str = "normals",
    seed: int = 0,
    compliance: Mapping[int, float] | None = None,
) -> SimulatedDataset:
    """Simulated touches by ``robot`` with induced errors, to rehearse a calibration.

    The actual robot is ``robot`` with every parameter moved uniformly within ``errors``.  It
    probes each plane from random configurations within the joint limits as the paper does: the
    probe approaches along the normal in 1 mm steps until it triggers, then retracts in 0.1 mm
    steps until it releases, and the joint readings are recorded with encoder ``noise``.

    Parameters
    ----------
    robot : Robot
        The nominal model (what the calibration starts from).
    planes : PlaneSet
        Every plane's true normal and offset, and any gauges between them.
    touches : int
        Calibration touches per plane, at least 3.
    test_touches : int
        Held-out touches per plane, for judging the calibration on touches it did not see.
    errors : (float, float)
        Bounds of the induced errors: lengths within +-``errors[0]`` mm, angles within
        +-``errors[1]`` rad.
    noise : float
        Encoder noise: the standard deviation of each joint reading, in rad.
    tell : {"normals", "nothing", "all"}
        What the returned ``planes`` tell the calibration: the normals (offsets to be fitted),
        nothing, or normals and offsets.
    seed : int
        Seed of every random draw: the same seed gives the same data set.
    compliance : dict, optional
        ``{joint: c}`` (joints from 1, c in rad per N m): the actual robot's joints deflect by
        c times their gravity torque (``robot`` needs its links' masses); the nominal model
        has no compliance.

    Returns
    -------
    SimulatedDataset
        ``nominal`` (``robot``), ``actual`` (the robot with the induced errors),
        ``induced_errors`` ({name: actual - nominal}), ``planes`` (as ``tell`` says),
        ``touches``, ``test_touches`` and ``test_q`` (held-out configurations);
        ``write(directory)`` writes robot.yaml, planes.yaml, touches.csv, test_touches.csv,
        test_joints.csv and truth.yaml there, as ``planecal simulate`` does.

    Raises
    ------
    InputError
        A plane lacks its true normal or offset, a plane lies outside the workspace, or an
        argument is out of range.

    Examples
    --------
    >>> import planecal
    >>> from planecal.models.data import PlaneSet, PlaneSpec
    >>> robot = planecal.load_robot("puma560-paper")
    >>> truth = PlaneSet({k: PlaneSpec(k, n, c) for k, n, c in (
    ...     ("X", (1.0, 0.0, 0.0), 500.0), ("Y", (0.0, 1.0, 0.0), 500.0),
    ...     ("Z", (0.0, 0.0, 1.0), 0.0))})
    >>> data = planecal.simulate(robot, truth, touches=12, test_touches=0, seed=3)
    >>> data.touches
    TouchSet(36 touches of 6 joints on planes X 12, Y 12, Z 12; from simulated touches)
    >>> bool(abs(data.induced_errors["a2"]) <= 2.0), data.planes.planes["X"].offset
    (True, None)
    >>> tips = planecal.predict(data.actual, data.touches.q[data.touches.labels == "Z"])
    >>> bool(abs(tips[:, 2]).max() < 0.2)  # the actual tip touched z = 0, within a retract step
    True
    """
    from planecal.models.files import LENGTH_UNITS
    from planecal.models.simulate import (
        MAX_ANGLE_ERROR,
        MAX_ENCODER_NOISE,
        SimulatedPlane,
        SimulationSpec,
        check_size,
    )
    from planecal.models.simulate import simulate as simulate_spec

    _check_robot(robot)
    untold = [p.label for p in planes.planes.values() if p.normal is None or p.offset is None]
    if untold:
        raise InputError(
            f"to simulate, every plane needs its true normal and offset; {', '.join(untold)} "
            "lack(s) them",
            file=planes.source,
            field="planes",
        )
    expect_number(touches, field="touches", integer=True, minimum=3)
    expect_number(test_touches, field="test_touches", integer=True, minimum=0)
    check_size(
        int(touches),
        int(test_touches),
        len(planes.planes),
        fields=("touches", "test_touches", "test_configurations"),
    )
    length, angle = _numbers(
        errors, 2, field="errors", what="two numbers (a length in mm, an angle in rad)"
    )
    expect_number(length, field="errors", minimum=0.0)
    expect_number(angle, field="errors", minimum=0.0, maximum=MAX_ANGLE_ERROR)
    expect_number(noise, field="noise", minimum=0.0, maximum=MAX_ENCODER_NOISE)
    expect_choice(tell, TELL, field="tell")
    expect_number(seed, field="seed", integer=True, minimum=0)
    mm = 1.0 / LENGTH_UNITS[robot.length_unit]  # one millimetre in the robot's unit
    spec = SimulationSpec(
        robot=robot,
        planes=tuple(
            SimulatedPlane(p.label, tuple(p.normal), p.offset, tell != "nothing", tell == "all")
            for p in planes.planes.values()
        ),
        gauges=tuple(planes.gauges),
        touches_per_plane=int(touches),
        test_touches_per_plane=int(test_touches),
        length_error=length * mm,
        angle_error=angle,
        encoder_noise=float(noise),
        probe_step=1.0 * mm,
        approach_range=(5.0 * mm, 150.0 * mm),
        compliance=tuple((compliance or {}).items()),
        seed=int(seed),
    )
    return simulate_spec(spec)


# -- identifiability --------------------------------------------------------------------------


@dataclass(frozen=True)
class Identifiability:
    """What touches can identify of a robot, three ways: identified, weakly identified (known
    better from the prior than from the touches at the noise level) and unidentifiable
    directions; and the near-parallel joints that :func:`planecal.calibrate` gives Hayati's
    beta.  :meth:`summary` is the text ``planecal identifiability`` prints, :meth:`to_dict`
    its ``--json``.

    ``analysis`` holds the full analysis (rank, singular values, observability indices, the
    minimal identifiable set); ``noise_source`` says where the noise level came from;
    ``threshold`` is the twist (|sin alpha|) below which two joint axes count as near-parallel.
    """

    robot: Robot
    touches: TouchSet
    formulation: str
    analysis: IdentifiabilityReport
    noise_source: str
    near_parallel: list[HayatiJoint]
    threshold: float

    @property
    def identified(self) -> int:
        """Directions of the robot block the touches determine better than the prior."""
        return self.analysis.n_identified

    @property
    def weak(self) -> list[WeakDirection]:
        """The weakly identified directions, each with its predicted sigma in prior scales."""
        return self.analysis.weak

    @property
    def unidentifiable(self) -> list[str]:
        """The directions the touches cannot see at all, readable (``"d3 - d2"``)."""
        return self.analysis.unidentifiable

    @property
    def held(self) -> list[str]:
        """The parameters the default free set holds at nominal."""
        return self.analysis.fixed

    def summary(self) -> str:
        """The report as ``planecal identifiability`` prints it: every line within 100 columns,
        at most SHOWN_DIRECTIONS directions of each kind, each by its largest terms
        (:meth:`to_dict` lists them all)."""
        from planecal.models.formatting import wrapped
        from planecal.models.identifiability import SHOWN_DIRECTIONS

        lines = [
            f"{self.robot.name}: {len(self.touches)} touches on {len(self.touches.plane_labels)} "
            f"planes, {self.formulation} formulation",
            self.analysis.summary(SHOWN_DIRECTIONS, more="the JSON lists them all"),
            self.noise_source,
        ]
        lines += [
            f"near-parallel: {j.problem(self.threshold)}; calibrate gives link {j.row} Hayati's "
            f"beta{j.row} itself; to do it by hand: {j.robot_yaml_change()}"
            for j in self.near_parallel
        ]
        return "\n".join(wrapped(lines))

    __str__ = summary

    def to_dict(self) -> dict:
        """The report as plain data, as ``planecal identifiability --json`` prints it."""
        return {
            **self.analysis.to_dict(),
            "noise_source": self.noise_source,
            "near_parallel": [
                {
                    "row": j.row,
                    "joints": list(j.joints),
                    "alpha": j.alpha,
                    "held": j.held,
                    "change": j.robot_yaml_change(),
                }
                for j in self.near_parallel
            ],
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    def __repr__(self) -> str:
        a = self.analysis
        return (
            f"Identifiability({self.robot.name!r}, {len(self.touches)} touches, "
            f"{self.formulation}: {self.identified} identified, {len(self.weak)} weak, "
            f"{len(self.unidentifiable)} unidentifiable direction(s) of {a.n_parameters} "
            f"parameters; length scale {'' if a.scale_observable else 'not '}observable)"
        )


def identifiability(
    robot: Robot,
    planes: PlaneSet,
    touches: TouchSet,
    *,
    noise: float | None = None,
    formulation: str = "point-to-plane",
    rank_tolerance: float | None = None,
) -> Identifiability:
    """What ``touches`` can and cannot identify of ``robot`` as written.

    Every parameter's direction is identified, weakly identified (its predicted standard
    deviation at the noise level exceeds its prior scale, so calibrate holds it at nominal) or
    unidentifiable (no touches on these planes can see it).  The near-parallel joints whose DH
    offset is ill-conditioned are listed with what :func:`planecal.calibrate` does about them.

    Parameters
    ----------
    robot : Robot
        The robot as written (nominal or calibrated).
    planes : PlaneSet
        What is known of the planes.
    touches : TouchSet
        The touches to judge.
    noise : float, optional
        Standard deviation of a touch's distance from its plane, in the robot's length unit;
        default: estimated from a fit of the minimal identifiable set, or assumed (0.1 mm) where
        the touches are too few.
    formulation : str
        The residuals: ``"point-to-plane"``, ``"aligned-difference"``, ``"normal-consistency"`` or
        ``"weighted-point-to-plane"``.
    rank_tolerance : float, optional
        Relative singular-value threshold of the numerical rank, between 0 and 1 (default 1e-8).

    Returns
    -------
    Identifiability
        The counts (``identified``), the directions (``weak``, ``unidentifiable``), the
        parameters ``held`` at nominal, the near-parallel joints and the full ``analysis``;
        ``summary()`` is the text ``planecal identifiability`` prints.

    Raises
    ------
    InputError
        An unknown formulation, a ``noise`` that is not positive, or a ``rank_tolerance``
        outside (0, 1).

    Examples
    --------
    >>> import planecal
    >>> from planecal.models.simulate import paper_spec, simulate
    >>> data = simulate(paper_spec(gauge=True, touches_per_plane=12, seed=3))
    >>> check = planecal.identifiability(data.nominal, data.planes, data.touches, noise=0.1)
    >>> check  # doctest: +NORMALIZE_WHITESPACE
    Identifiability('puma560-paper', 48 touches, point-to-plane: 19 identified, 2 weak,
                    3 unidentifiable direction(s) of 24 parameters; length scale observable)
    >>> check.unidentifiable, [w.direction for w in check.weak]
    (['d1 + Z offset', 'd3 - d2', 'alpha6'], ['0.398 a5 + d5', '0.399 d5 - a5'])
    >>> print(check.summary().splitlines()[0])
    puma560-paper: 48 touches on 4 planes, point-to-plane formulation
    """
    from planecal.calibration.findings import robot_three_way
    from planecal.calibration.flow import check_formulation
    from planecal.calibration.map_fit import declared_noise
    from planecal.models.parallel_axes import near_parallel_joints, twist_threshold
    from planecal.models.priors import PriorScales

    _check_robot(robot)
    check_formulation(formulation)
    if rank_tolerance is not None:
        expect_number(rank_tolerance, field="rank_tolerance")
        if not 0 < rank_tolerance < 1:
            raise InputError(
                f"must be between 0 and 1 (exclusive), got {rank_tolerance}",
                field="rank_tolerance",
            )
    declared = None if noise is None else declared_noise(noise)
    priors = PriorScales.for_robot(robot)  # the robot file's prior over the defaults, as calibrate
    analysis, source = robot_three_way(
        robot,
        planes,
        touches,
        formulation,
        declared=declared,
        priors=priors,
        rank_tolerance=rank_tolerance,
    )
    return Identifiability(
        robot,
        touches,
        formulation,
        analysis,
        source,
        [joint for joint in near_parallel_joints(robot, priors) if joint.added_beta],
        twist_threshold(priors),
    )


# -- plan -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TouchPlan:
    """Planned touches: ``design`` holds the chosen touches (``touches``: their configurations,
    on each plane for the nominal model), the criterion's value for them and for random designs,
    the predicted tip RMS over the task region and the observability indices of both; ``noise``
    is the noise model they were weighed by.  :meth:`save` writes them as ``planecal plan -o``
    does, :meth:`summary` is what it prints."""

    robot: Robot
    noise: NoiseModel
    design: Plan

    @property
    def touches(self) -> TouchSet:
        return self.design.touches

    def _criterion_text(self) -> tuple[str, str]:
        """What the plan's criterion measures and the unit of its values (none for D, a
        logarithm): I and G predicted squared tip errors, A, D and E of the covariance of the
        identifiable combinations in scaled units (lengths, angles times reach)."""
        squared = f" {self.robot.length_unit}^2"
        of = "of the identifiable combinations' covariance"
        return {
            "I": ("mean predicted squared tip error over the task region", squared),
            "G": ("largest predicted squared tip error over the task region", squared),
            "A": (f"trace {of}, angles times reach", squared),
            "D": (f"log-determinant {of} in{squared}, angles times reach", ""),
            "E": (f"largest eigenvalue {of}, angles times reach", squared),
        }[self.design.criterion]

    def summary(self, output=None) -> str:
        """The plan against random touches, as ``planecal plan`` prints it, each line within 100
        columns (a longer one continues on indented lines); ``output``: the file it was written
        to, named in the first line."""
        from planecal.models.formatting import format_number, wrapped

        plan, names = self.design, self.robot.parameter_names
        unit = self.robot.length_unit
        counts = ", ".join(
            f"{label} {int(np.sum(plan.touches.labels == label))}"
            for label in plan.touches.plane_labels
        )
        share, direction = plan.largest_variance
        top = np.argsort(-np.abs(direction))[:3]
        along = ", ".join(
            f"{names[j]} {format_number(direction[j] / np.abs(direction).max(), 2)}" for j in top
        )
        written = "" if output is None else f"; written to {output}"
        after = f" after the {plan.given} given" if plan.given else ""
        counts = f" ({counts})" if counts else ""
        lines = [
            f"planned {len(plan.touches)} touches{after}{counts} from {plan.candidates} "
            f"candidates for criterion {plan.criterion}, weighing by the noise model "
            f"({self.noise.describe()}){written}",
        ]
        if plan.target_rms is not None:
            target = f"{format_number(plan.target_rms)} {unit}"
            if not plan.reached:
                lines.append(
                    f"the predicted tip RMS target {target} is NOT reached: the cap of "
                    f"{len(plan.touches)} touches{after} predicts {format_number(plan.tip_rms)} "
                    f"{unit}; plan more touches, add a plane or a gauge, or accept a larger error"
                )
            elif len(plan.touches):
                lines.append(
                    f"{len(plan.touches)} touches{after} reach the predicted tip RMS target "
                    f"{target}"
                )
            else:
                lines.append(
                    f"the {plan.given} given touches already reach the predicted tip RMS target "
                    f"{target}: no more are needed"
                )
        ratio = format_number(plan.tip_rms / plan.random_tip_rms, 2)
        indices = ", ".join(
            f"{key.split()[0]} {format_number(plan.observability[key], 3)} vs "
            f"{format_number(plan.random_observability[key], 3)}"
            for key in plan.observability
        )
        what, value_unit = self._criterion_text()
        lines += [
            f"criterion {plan.criterion} ({what}): planned {format_number(plan.value)}"
            f"{value_unit}, random {format_number(np.mean(plan.random_values))}{value_unit} "
            f"(mean of {len(plan.random_values)} random designs of {len(plan.touches)} touches "
            f"spread evenly over the planes{', after the given ones' if plan.given else ''})",
            f"predicted tip RMS over the task region ({plan.region.source}; translation, "
            "unidentifiable directions and an unobservable length scale removed): planned "
            f"{format_number(plan.tip_rms)} {unit} (max {format_number(plan.tip_max)}), random "
            f"{format_number(plan.random_tip_rms)} {unit} (max "
            f"{format_number(plan.random_tip_max)}) ({ratio} x)",
            f"Cramér–Rao trace of the identifiable parameters ({unit}^2, angles times reach): "
            f"planned {format_number(plan.crb_trace)}, random "
            f"{format_number(plan.random_crb_trace)} "
            f"({format_number(plan.crb_trace / plan.random_crb_trace, 2)} x)",
            "observability of the scaled identification Jacobian, planned vs random (Borm & "
            "Menq O1 = (s1...sm)^(1/m)/sqrt(N); Sun & Hollerbach O2 = smin/smax, O3 = smin, "
            f"O4 = smin^2/smax; larger is better): {indices}",
            f"largest predicted variance: {format_number(100 * share, 2)} % of the trace, along "
            f"{along} (scaled units): a gauge or a plane that constrains this combination "
            "helps most",
        ]
        if not plan.scale_observable:
            lines.append(
                "the length scale is NOT observable from these planes: a gauge (two parallel "
                "planes a known distance apart) fixes it, whatever the touches"
            )
        return "\n".join(wrapped(lines))

    __str__ = summary

    def save(self, path) -> Path:
        """Write the plan as ``plane,q1..qN``, angles in the robot's angle unit: the touches to
        record (``planecal.load_touches(path, robot)`` reads it back)."""
        from planecal.models.data import save_touches

        save_touches(self.touches, path, angle_unit=self.robot.angle_unit)
        return Path(path)

    def __repr__(self) -> str:
        from planecal.models.formatting import format_number

        plan, unit = self.design, self._criterion_text()[1]
        return (
            f"TouchPlan({len(plan.touches)} touches on {', '.join(plan.touches.plane_labels)} "
            f"for criterion {plan.criterion}: planned {format_number(plan.value)}{unit}, random "
            f"{format_number(np.mean(plan.random_values))}{unit})"
        )


def plan(
    robot: Robot,
    planes: PlaneSet,
    touches: int | None = None,
    *,
    criterion: str = "I",
    candidates: int | None = None,
    seed: int = 0,
    noise: NoiseModel | None = None,
    region=None,
    given: TouchSet | None = None,
    until_rms: float | None = None,
) -> TouchPlan:
    """Where to touch: ``touches`` touches over ``planes`` that predict the tip best over the
    task region (or determine the identifiable parameters best), for fewer touches at the same
    accuracy.

    Candidate touches put the nominal tip on each plane within the joint limits, reached along
    the normal; the plan picks from them greedily, then refines by exchange, for the criterion
    on the predicted covariance of the identifiable parameters under the noise model, or on the
    tip error it predicts over the task region after the alignment the position metrics make (a
    translation, the unidentifiable directions, an unobservable length scale).

    Parameters
    ----------
    robot : Robot
        The nominal model.
    planes : PlaneSet
        Each plane's normal and approximate offset (to place the candidates).
    touches : int, optional
        Touches to plan, over all planes (with the given ones at least 3 per plane); with
        ``until_rms`` the most to add (default 500, at most ``candidates``).
    criterion : {"I", "G", "A", "D", "E"}
        I: least mean predicted tip variance over the task region; G: least largest one; A:
        least mean squared parameter error; D: smallest confidence volume; E: best
        worst-determined combination.
    candidates : int, optional
        Candidate touches, spread evenly over the planes (default 1000).
    seed : int
        Seed of the candidates, of the default task region and of the random designs the plan
        is compared with.
    noise : NoiseModel, optional
        The noise model the touches are weighed by (default: the paper's 0.1 mm retract step).
    region : str, Path or array, optional
        The task region: a CSV of configurations (``q1..qN`` or the robot's joint names, in its
        angle unit), or an array (N, n_joints) in radians; default 200 configurations uniform
        within the joint limits.
    given : TouchSet, optional
        Touches already recorded (``planecal.load_touches``): the plan starts from their
        information and proposes the next ``touches``.
    until_rms : float, optional
        Add touches until the predicted tip RMS over the region reaches this (the robot's length
        unit), ``touches`` at most; ``design.reached`` says whether it did.

    Returns
    -------
    TouchPlan
        ``touches`` (a TouchSet of configurations), ``design`` (the criterion, the predicted tip
        RMS ``tip_rms`` and maximum ``tip_max``, the Cramér–Rao trace and the observability
        indices for the plan and for random designs), ``save(path)`` and ``summary()``.

    Raises
    ------
    InputError
        A plane lacks its normal or offset or lies outside the workspace, too few touches or
        candidates for the planes, a region or given touches that do not fit the robot or the
        planes.

    Examples
    --------
    >>> import numpy as np
    >>> import planecal
    >>> from planecal.models.data import PlaneSet, PlaneSpec
    >>> robot = planecal.load_robot("puma560-paper")
    >>> planes = PlaneSet({k: PlaneSpec(k, np.array(n), c) for k, n, c in (
    ...     ("X", (1.0, 0.0, 0.0), 500.0), ("Y", (0.0, 1.0, 0.0), 500.0),
    ...     ("Z", (0.0, 0.0, 1.0), 0.0))})
    >>> touch_plan = planecal.plan(robot, planes, 30, candidates=300, seed=1)
    >>> touch_plan.touches  # doctest: +ELLIPSIS
    TouchSet(30 touches of 6 joints on planes X ..., Y ..., Z ...; from candidate touches)
    >>> bool(touch_plan.design.value < np.mean(touch_plan.design.random_values))
    True
    >>> bool(touch_plan.design.tip_rms < touch_plan.design.random_tip_rms)
    True
    >>> tips = planecal.predict(robot, touch_plan.touches.q)  # on the planes, for the nominal
    >>> bool(np.abs(tips[touch_plan.touches.labels == "Z", 2]).max() < 1e-6)
    True

    The next touches after those, until the predicted tip RMS is halved:

    >>> target = touch_plan.design.tip_rms / 2
    >>> more = planecal.plan(robot, planes, 200, candidates=300, seed=2,
    ...                      given=touch_plan.touches, until_rms=target)
    >>> bool(more.design.reached and more.design.tip_rms <= target)
    True
    """
    from planecal.models.design import DEFAULT_CANDIDATES, UNTIL_RMS_CAP, plan_touches
    from planecal.models.files import LENGTH_UNITS
    from planecal.models.noise import NoiseModel

    _check_robot(robot)
    candidates = DEFAULT_CANDIDATES if candidates is None else candidates
    expect_number(candidates, field="candidates", integer=True, minimum=1)
    if until_rms is not None:
        expect_number(until_rms, field="until_rms", minimum=0.0, exclusive_minimum=True)
        touches = min(UNTIL_RMS_CAP, int(candidates)) if touches is None else touches
    elif touches is None:
        raise InputError(
            "give the number of touches to plan, or `until_rms` to plan until the predicted "
            "tip RMS reaches it",
            field="touches",
        )
    expect_number(touches, field="touches", integer=True, minimum=1)
    expect_number(seed, field="seed", integer=True, minimum=0)
    if noise is None:
        noise = NoiseModel(
            retract_step=ASSUMED_RETRACT_MM / LENGTH_UNITS[robot.length_unit],
            source="assumed (the paper's 0.1 mm retract step)",
        )
    region_q, region_source, region_file = _plan_region(robot, region)
    try:
        design = plan_touches(
            robot,
            planes,
            int(touches),
            noise,
            criterion,
            int(candidates),
            seed,
            region=region_q,
            region_source=region_source,
            region_file=region_file,
            given=given,
            until_rms=None if until_rms is None else float(until_rms),
        )
    except InputError as exc:
        if exc.field != "count":
            raise
        raise InputError(str(exc).split(": ", 1)[1], field="touches") from None
    return TouchPlan(robot, noise, design)


def _plan_region(robot: Robot, region) -> tuple[object, str | None, str | None]:
    """The task region as the planner takes it: a CSV's configurations (radians, read as the
    robot's joint table) with where they are from and the file, which the planner's errors name;
    anything else as it is (the planner checks it), with no source or file."""
    if not isinstance(region, (str, Path)):
        return region, None, None
    from planecal.models.data import JointColumns, load_joint_table

    q = load_joint_table(region, JointColumns.of(robot))[0]
    return q, f"{len(q)} configurations from {region}", str(region)


# -- predict ----------------------------------------------------------------------------------


def predict(robot: Robot, q) -> np.ndarray:
    """Tip positions of ``robot`` for joint readings ``q``.

    Parameters
    ----------
    robot : Robot
        The model, e.g. a calibrated one (``calibration.robot``).
    q : array_like or TouchSet
        Joint readings, (m, n) or one configuration (n,): revolute readings in radians,
        prismatic ones in the robot's length unit; or a TouchSet, whose readings are used.

    Returns
    -------
    numpy.ndarray
        The tip positions (m, 3), in the robot's length unit and base frame.

    Raises
    ------
    InputError
        ``q`` does not have one column per joint, or is not finite.

    Examples
    --------
    >>> import planecal
    >>> robot = planecal.load_robot("planar3")          # links of 400, 300 and 150 mm
    >>> planecal.predict(robot, [[0.0, 0.0, 0.0], [1.5707963267948966, 0.0, 0.0]]).round(6)
    array([[850.,   0.,   0.],
           [  0., 850.,   0.]])
    """
    from planecal.models.kinematics import forward_kinematics

    _check_robot(robot)
    try:
        q = np.atleast_2d(np.asarray(getattr(q, "q", q), dtype=float))
    except (TypeError, ValueError):
        raise InputError(
            f"expected readings of the robot's {robot.n_joints} joints (m, {robot.n_joints}), "
            f"got {shown(q)}",
            field="q",
        ) from None
    if q.ndim != 2 or q.shape[1] != robot.n_joints:
        raise InputError(
            f"expected readings of the robot's {robot.n_joints} joints (m, {robot.n_joints}), "
            f"got shape {q.shape}",
            field="q",
        )
    if not np.isfinite(q).all():
        raise InputError("the joint readings must be finite numbers", field="q")
    return forward_kinematics(robot, q)


def predict_touches(
    calibration, touches: TouchSet, planes: PlaneSet | None = None, *, reregister: bool = False
):
    """Each touch's signed distance from its plane and the predictive standard deviation of it.

    The residual is ``n . P - c`` of the predicted tip P: the plane as the calibration identified
    it or, where ``planes`` gives its normal or offset, as given (taken as exact).  The sd
    propagates the covariance of the fitted unknowns (robot parameters and the identified plane
    poses) through the touch's Jacobian and adds the touch noise estimated from the fit; with
    the noise estimated on nu degrees of freedom the variance is Student's t's, nu / (nu - 2)
    times that (docs/method.md states the estimator).  Per plane, the mean residual and its sd
    (counting the correlation through the shared unknowns) say whether the plane moved or the
    model lacks an error.

    Parameters
    ----------
    calibration : Calibration or path
        A calibration (:func:`planecal.calibrate`) or the calibrated robot file it saved.
    touches : TouchSet
        New touches of the calibration's planes (or of planes ``planes`` gives a pose of).
    planes : PlaneSet, optional
        What is known of the planes now; a plane the calibration did not identify needs its
        normal and offset here.
    reregister : bool
        Fit each plane's offset (and its normal, where its normal is not known and its touches
        span the plane: 3 or more, not all on one line) on these touches before scoring, as
        after re-touching a moved plane.

    Returns
    -------
    TouchPrediction
        ``tips``, ``residual``, ``sd`` per touch; ``planes`` (per plane its mean residual, sd,
        whether it is flagged at the 5 % level and the re-registration's misfit);
        ``summary()`` is what ``planecal predict --planes`` prints.

    Raises
    ------
    InputError
        ``touches`` is empty, the file has no prediction block or a damaged one, a plane is
        neither identified nor given, or the readings do not fit the robot.

    Examples
    --------
    >>> import planecal
    >>> from planecal.models.simulate import paper_spec, simulate
    >>> data = simulate(paper_spec(gauge=True, encoder_noise=5e-5, test_touches_per_plane=20))
    >>> calibration = planecal.calibrate(data.nominal, data.planes, data.touches)
    >>> prediction = planecal.predict_touches(calibration, data.test_touches, data.planes)
    >>> prediction.residual.shape, bool(prediction.sd.min() > 0)
    ((80,), True)
    >>> bool(0.5 < prediction.predicted_rms / prediction.realised_rms < 2)
    True
    """
    from planecal.calibration.prediction import from_calibration, from_dict
    from planecal.calibration.prediction import predict_touches as predict_with
    from planecal.calibration.record import Calibration
    from planecal.models.checks import expect_flag
    from planecal.models.data import PlaneSet, TouchSet
    from planecal.models.robots import parse_robot
    from planecal.models.yamlio import read_yaml

    expect_flag(reregister, field="reregister")
    if not isinstance(touches, TouchSet):
        raise TypeError(
            f"touches must be a TouchSet (planecal.load_touches reads one), got "
            f"{type(touches).__name__}"
        )
    if planes is not None and not isinstance(planes, PlaneSet):
        raise TypeError(f"planes must be a PlaneSet or None, got {type(planes).__name__}")
    if not len(touches):
        raise InputError("no touches to predict", field="touches")
    if isinstance(calibration, Calibration):
        model = from_calibration(calibration)
        if model is None:
            raise InputError(
                f"a {calibration.problem.formulation} calibration has no touch distances to "
                "predict: calibrate with `formulation='point-to-plane'`",
                field="calibration",
            )
    else:
        path = Path(calibration)
        if not path.is_file():
            raise InputError("no such calibrated robot file", file=str(calibration))
        data = read_yaml(path)
        model = from_dict(data.get("prediction"), parse_robot(data, file=str(path)), file=str(path))
        implausible = data.get("plausibility")
    if touches.q.ndim != 2 or touches.q.shape[1] != model.robot.n_joints:
        raise InputError(
            f"expected readings of the robot's {model.robot.n_joints} joints, got shape "
            f"{touches.q.shape}",
            field="touches",
        )
    prediction = predict_with(model, touches, planes, reregister)
    if not isinstance(calibration, Calibration) and isinstance(implausible, dict):
        failed = "; ".join(map(str, implausible.get("failed") or [])) or "unstated checks"
        prediction.notes.append(
            f"the calibrated file was written although it failed the plausibility gate: {failed}"
        )
    elif isinstance(calibration, Calibration) and calibration.plausibility is not None:
        failed = "; ".join(calibration.plausibility.failed)
        if failed:
            prediction.notes.append(f"the calibration failed the plausibility gate: {failed}")
    return prediction


# -- URDF in and out --------------------------------------------------------------------------


def import_urdf(
    path,
    base: str,
    tip: str,
    *,
    tool=None,
    convention: str = "dh",
    length_unit: str = "mm",
    angle_unit: str = "rad",
) -> Robot:
    """The serial chain between two links of a URDF as a robot, exact in the chosen convention.

    Positions are in the frame of link ``base``; the joint names become the touches' column
    names; a Hayati beta is added where consecutive axes are parallel.  The conversion is
    checked against the URDF's own chain before it is returned.

    Parameters
    ----------
    path : str or Path
        The robot's URDF.
    base : str
        The link whose frame positions are given in.
    tip : str
        The link that carries the probe.
    tool : (float, float, float), optional
        The probe tip in the tip link's frame, in metres as in URDF (default the origin).
    convention : {"dh", "mdh"}
        Standard or modified (Craig's) DH.
    length_unit : {"mm", "m"}
        The robot's length unit (prismatic readings are then in it).
    angle_unit : {"rad", "deg"}
        The unit its robot file and joint readings are written in.

    Returns
    -------
    Robot
        Save it with :func:`planecal.save_robot`; it remembers the URDF for
        :func:`export_urdf`.

    Raises
    ------
    InputError
        The URDF is missing or malformed, a link does not exist, the links are not joined by a
        chain, or an argument is invalid.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> import planecal
    >>> urdf = Path(tempfile.mkdtemp()) / "arm.urdf"
    >>> _ = urdf.write_text('''<robot name="arm2">
    ...   <link name="base"/><link name="upper"/><link name="lower"/>
    ...   <joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/>
    ...     <origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>
    ...     <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
    ...   <joint name="elbow" type="revolute"><parent link="upper"/><child link="lower"/>
    ...     <origin xyz="0.4 0 0"/><axis xyz="0 0 1"/>
    ...     <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
    ... </robot>''')
    >>> robot = planecal.import_urdf(urdf, "base", "lower", tool=(0.3, 0.0, 0.0))
    >>> robot.columns, robot.convention, robot.length_unit
    (['shoulder', 'elbow'], 'dh', 'mm')
    >>> planecal.predict(robot, [0.0, 1.5707963267948966]).round(6).tolist()
    [[400.0, 300.0, 100.0]]
    """
    from planecal.models.files import ANGLE_UNITS, LENGTH_UNITS
    from planecal.models.kinematics import CONVENTIONS
    from planecal.models.urdf import MAX_COORDINATE, chain_to_robot, read_chain

    probe = (
        [0.0, 0.0, 0.0]
        if tool is None
        else _numbers(tool, 3, field="tool", what="three numbers X, Y, Z (metres)")
    )
    for value in probe:
        expect_number(value, field="tool", minimum=-MAX_COORDINATE, maximum=MAX_COORDINATE)
    expect_choice(convention, CONVENTIONS, field="convention")
    expect_choice(length_unit, sorted(LENGTH_UNITS), field="length_unit")
    expect_choice(angle_unit, sorted(ANGLE_UNITS), field="angle_unit")
    chain = read_chain(path, base, tip)
    return chain_to_robot(
        chain,
        convention=convention,
        probe=probe,
        length_unit=length_unit,
        angle_unit=angle_unit,
    )


def export_urdf(robot: Robot, urdf, path=None, *, comment: str | None = None) -> str:
    """A calibrated robot written back into the URDF it was imported from.

    Every joint origin of the chain is rewritten from the calibrated link poses and every axis
    from the calibrated joint line, so each link frame (and whatever hangs on it: meshes,
    inertias) moves by the calibration's own correction and nothing else; a probe that is a
    point of the tip link becomes a fixed link ``<tip>_probe`` at its calibrated place.  Only
    those numbers change in the original document: every other element, attribute and comment
    stays.  ``urdf`` is checked to be the URDF the robot was imported from (the digests of its
    chain joints the import recorded), and the text to reproduce the robot's tips before it is
    returned.

    Parameters
    ----------
    robot : Robot
        The calibrated robot (``calibration.robot``), calibrated from a robot imported from
        ``urdf`` (:func:`import_urdf`).
    urdf : str or Path
        The original URDF.
    path : str or Path, optional
        Where to write the corrected URDF (never ``urdf`` itself).
    comment : str, optional
        An XML comment after the declaration (default: the planecal version and the date).

    Returns
    -------
    str
        The corrected URDF text.

    Raises
    ------
    InputError
        The robot was not imported from a URDF, ``urdf`` is not the one it came from (the first
        joint that differs is named) or is not a valid URDF, or ``path`` is ``urdf``.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> import numpy as np
    >>> import planecal
    >>> urdf = Path(tempfile.mkdtemp()) / "arm.urdf"
    >>> _ = urdf.write_text('''<robot name="arm2">
    ...   <link name="base"/><link name="upper"/><link name="lower"/>
    ...   <joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/>
    ...     <origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>
    ...     <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
    ...   <joint name="elbow" type="revolute"><parent link="upper"/><child link="lower"/>
    ...     <origin xyz="0.4 0 0"/><axis xyz="0 0 1"/>
    ...     <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
    ... </robot>''')
    >>> nominal = planecal.import_urdf(urdf, "base", "lower", tool=(0.3, 0.0, 0.0))
    >>> i = nominal.parameter_names.index("a1")
    >>> calibrated = nominal.with_parameters(nominal.parameters + 0.5 * (
    ...     np.arange(len(nominal.parameters)) == i))          # link 1 half a mm longer
    >>> text = planecal.export_urdf(calibrated, urdf, urdf.with_name("calibrated.urdf"))
    >>> back = planecal.import_urdf(urdf.with_name("calibrated.urdf"), "base", "lower",
    ...                             tool=(0.3, 0.0, 0.0))
    >>> planecal.predict(back, [0.0, 0.0]).round(6).tolist()
    [[700.5, 0.0, 100.0]]
    """
    from planecal.calibration.provenance import provenance
    from planecal.models.files import write_atomically
    from planecal.models.outputs import check_output
    from planecal.models.urdf_export import calibrated_urdf

    _check_robot(robot)
    if path is not None:
        check_output(path, what="path", inputs={"urdf": str(urdf)})
    if comment is None:
        record = provenance("", {})
        comment = f"calibrated by planecal {record['planecal']} on {record['date']}"
    text = calibrated_urdf(robot, urdf, comment=comment)
    if path is not None:
        write_atomically(path, text)
    return text
