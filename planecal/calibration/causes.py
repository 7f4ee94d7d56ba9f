"""Why a calibration failed or was refused, from evidence in the data rather than a fixed table:
joint readings in the wrong angle unit, a joint's sign, order or zero that differs from the robot
file's (each undone and refitted), a plane or gauge whose removal makes the rest consistent
(leave-one-out refits, each judged by the plausibility gate, which also measure what the removed
item should have said), an iteration cap reached, nothing fixing the length scale, and the hint of
the back-end that ran.  Runs only when a result failed, so a sound fit pays nothing for it.
(:mod:`.diagnostics` computes the report of a calibration that succeeded.)"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from planecal.calibration.evaluation import SKIPPED, plane_residuals
from planecal.calibration.fit import Settings, attempt
from planecal.calibration.gate import Plausibility
from planecal.calibration.model_choice import Selection
from planecal.models.data import PlaneSet, PlaneSpec, TouchSet
from planecal.models.errors import PlanecalError
from planecal.models.files import ANGLE_UNITS
from planecal.models.formatting import format_number
from planecal.models.formulations import formulation_class
from planecal.models.kinematics import Robot
from planecal.models.numerics import rms
from planecal.models.planes import fit_planes, touch_rows
from planecal.solvers import DEFAULT_SOLVER, Result, Solver, Status

FULL_TURN = 2 * np.pi
SAME_FACTOR = 0.05  # a file value within 5 % of a unit factor times the measured one is that slip
# (factor file / measured, what it suggests in a robot of this length unit)
UNIT_SLIPS = {
    "mm": {
        1e-3: "metres instead of mm?",
        1e-2: "decimetres instead of mm?",
        0.1: "centimetres instead of mm?",
        1 / 25.4: "inches instead of mm?",
        10.0: "a digit too many?",
    },
    "m": {
        1e3: "millimetres instead of m?",
        1e2: "centimetres instead of m?",
        0.1: "a digit too few?",
        10.0: "a digit too many?",
    },
}
MIN_ANGLE_DEGREES = 2 * np.pi  # readings of a deg robot all within this many degrees are radians
MAX_SLIP_REFITS = 3  # joint-convention slips refitted, the best by the nominal robot's coplanarity


@dataclass(frozen=True)
class Cause:
    """What the evidence shows, and what to do about it."""

    evidence: str
    fix: str

    def __str__(self) -> str:
        return f"{self.evidence}. Fix: {self.fix}."


# A refit of the calibration on other planes/touches: (Result, Plausibility or None), or raises
# PlanecalError.


def compared(file_value: float, measured: float, unit: str) -> str:
    """How ``file_value`` relates to ``measured``: its sign, a unit factor, or the ratio."""
    if measured == 0:
        return "the data put it at 0"
    ratio = file_value / measured
    sign = " with the opposite sign" if ratio < 0 else ""
    for factor, slip in {1.0: "", **UNIT_SLIPS.get(unit, {})}.items():
        if abs(abs(ratio) / factor - 1) < SAME_FACTOR:
            if factor == 1.0:
                return (
                    "the measured value with the opposite sign"
                    if ratio < 0
                    else "about the measured value"
                )
            size = (
                f"{format_number(factor)} times"
                if factor > 1
                else f"1/{format_number(1 / factor)} of"
            )
            return f"{size} the measured{sign}: {slip}"
    return f"{format_number(ratio, 3)} times the measured"


def joint_units(robot: Robot, touches: TouchSet) -> Cause | None:
    """Revolute readings that, read as radians, go beyond a full turn (and the robot's limits):
    degrees read as radians, by the robot file's unit or the touches file's ``# angle_unit:``
    line; or on a degree robot every reading within a full turn's worth of degrees: radians."""
    revolute = ~robot.is_prismatic
    q = np.abs(touches.q[:, revolute])  # radians, however the file gave them
    if not q.size:
        return None
    lo, hi = robot.joint_bounds
    beyond = q > np.maximum(FULL_TURN, np.maximum(np.abs(lo), np.abs(hi))[revolute])
    if beyond.any():
        read_as = (
            "although the robot file's angle_unit is rad"
            if robot.angle_unit == "rad"
            else "as the touches file's `# angle_unit:` line says, although the robot file's "
            f"angle_unit is {robot.angle_unit}"
        )
        return Cause(
            f"{int(beyond.sum())} of {q.size} revolute joint readings exceed a full turn read as "
            f"radians (2 pi rad; largest {format_number(q.max())} rad), {read_as}",
            "the touches look like degrees: "
            + (
                "set `angle_unit: deg` in the robot file (touches are read in its unit), or "
                "convert them to radians"
                if robot.angle_unit == "rad"
                else "correct or remove the `# angle_unit:` line above the header of "
                f"{touches.source}"
            ),
        )
    if robot.angle_unit == "deg" and q.max() < MIN_ANGLE_DEGREES * ANGLE_UNITS["deg"]:
        return Cause(
            f"every joint reading is within {format_number(q.max() / ANGLE_UNITS['deg'], 3)} "
            "degrees although the robot file's angle_unit is deg",
            "the touches look like radians: set `angle_unit: rad` in the robot file, or convert "
            "them to degrees",
        )
    return None


def iteration_cap(solver: Solver, result: Result) -> Cause | None:
    if result.status is not Status.MAX_ITERATIONS:
        return None
    cap = solver.options[solver.iteration_option]
    return Cause(
        f"{solver.name} stopped at its iteration cap ({cap})",
        f"raise it with `max_iterations` (the back-end's {solver.iteration_option}), e.g. "
        f"`max_iterations={4 * int(cap)}`",
    )


def scale_reference(planes: PlaneSet, formulation: str, result: Result, free) -> Cause | None:
    """A collapse of the lengths: where nothing fixes the scale, that; where the free set holds a
    scale reference (``free`` "auto", "identifiable" or "dh": lengths at nominal, or a prior),
    touches that no one robot explains, since shrinking lowers any residual that scales with
    size."""
    if result.status is not Status.COLLAPSED:
        return None
    if free in ("auto", "identifiable", "dh"):
        return Cause(
            "the fit shrank the free lengths although the scale is fixed (by a gauge or known "
            f"offset, or where none sets it by the lengths `free={free!r}` holds at nominal or "
            "prior): a residual that grows with the robot's size falls by shrinking it when the "
            "touches fit no one robot",
            "check the touches' plane labels and false triggers",
        )
    if formulation == "normal-consistency":
        return Cause(
            "the normal-consistency formulation uses no gauge or known offset, so nothing fixes "
            "the length scale",
            "use `formulation='point-to-plane'` with a gauge, or keep the default `free='auto'`",
        )
    if not planes.sets_scale:
        return Cause(
            "the planes file has no gauge and no known offset, so nothing fixes the length scale",
            "add a gauge between two parallel planes (`gauges:` in the planes file) or a known "
            "plane offset, or keep the default `free='auto'`, which holds a scale reference at "
            "nominal",
        )
    return None


def _candidates(planes: PlaneSet, touches: TouchSet):
    """(what is removed, the planes and touches without it, what the refit says about it) for each
    gauge, known offset, known normal and touched plane, in that order."""
    for i, gauge in enumerate(planes.gauges):

        def measure(robot, fits, unit, gauge=gauge, i=i):
            (n1, c1), (n2, c2) = fits[gauge.first], fits[gauge.second]
            distance = float(n1 @ n2) * c2 - c1
            return (
                f"the refit without gauge {gauge.first}-{gauge.second} measures the distance "
                f"{distance:+.1f} {unit} where the file says {format_number(gauge.distance)} "
                f"({compared(gauge.distance, distance, unit)})",
                f"correct gauges[{i}].distance in {planes.source} (it counts along {gauge.first}'s "
                "normal)",
            )

        yield replace(planes, gauges=[g for g in planes.gauges if g is not gauge]), touches, measure
    for label, spec in planes.planes.items():
        if spec.offset is None:
            continue

        def measure(robot, fits, unit, spec=spec):
            offset = fits[spec.label][1] * float(fits[spec.label][0] @ spec.normal)
            return (
                f"the refit without plane {spec.label}'s known offset puts it at {offset:.1f} "
                f"{unit} where the file says {format_number(spec.offset)} "
                f"({compared(spec.offset, offset, unit)})",
                f"correct planes.{spec.label}.offset in {planes.source}",
            )

        yield (
            replace(planes, planes={**planes.planes, label: PlaneSpec(label, spec.normal)}),
            touches,
            measure,
        )
    for label, spec in planes.planes.items():
        if spec.normal is None:
            continue

        def measure(robot, fits, unit, spec=spec):
            normal = fits[spec.label][0] * np.sign(fits[spec.label][0] @ spec.normal or 1.0)
            angle = np.degrees(np.arccos(np.clip(abs(normal @ spec.normal), -1, 1)))
            return (
                f"the refit without plane {spec.label}'s known normal measures "
                f"{np.round(normal, 3).tolist()} where the file says "
                f"{np.round(spec.normal, 3).tolist()} ({format_number(angle, 3)} degrees apart)",
                f"correct planes.{spec.label}.normal in {planes.source}",
            )

        yield replace(planes, planes={**planes.planes, label: PlaneSpec(label)}), touches, measure
    rows = touch_rows(touches)
    for label, idx in rows.items() if len(rows) > 1 else ():
        count = len(idx)

        def measure(robot, fits, unit, label=label, count=count):
            return (
                f"without the {count} touches of plane {label} the rest calibrate plausibly",
                f"check plane {label}'s touches (labels, false triggers) and its entry in "
                f"{planes.source}",
            )

        kept = touches.subset(np.flatnonzero(touches.labels != label))
        others = [g for g in planes.gauges if label not in (g.first, g.second)]
        yield replace(planes, gauges=others), kept, measure


def _with_columns(q: np.ndarray, columns: dict[int, np.ndarray]) -> np.ndarray:
    fixed = q.copy()
    for j, values in columns.items():
        fixed[:, j] = values
    return fixed


def _convention_slips(robot: Robot, source: str):
    """(how to undo one joint-convention slip in readings q, what it was, what to do) for each
    joint's sign, each pair of same-type columns in the other order, and each revolute joint's
    zero a quarter or half turn off: what a recorder or export commonly gets wrong (ROS
    joint_states, for one, lists joints in alphabetical order)."""
    names, n, prismatic = robot.columns, robot.n_joints, robot.is_prismatic
    for j in range(n):
        yield (
            lambda q, j=j: _with_columns(q, {j: -q[:, j]}),
            f"with joint {names[j]}'s readings negated the touches calibrate plausibly: its sign "
            "convention differs from the robot file's",
            f"negate column {names[j]} of {source}, or reverse that joint's direction in the robot "
            "file",
        )
    for i in range(n):
        for j in range(i + 1, n):
            if prismatic[i] == prismatic[j]:
                yield (
                    lambda q, i=i, j=j: _with_columns(q, {i: q[:, j], j: q[:, i]}),
                    f"with columns {names[i]} and {names[j]} exchanged the touches calibrate "
                    "plausibly",
                    f"swap columns {names[i]} and {names[j]} of {source} (check the joint order "
                    "the recorder writes)",
                )
    for j in np.flatnonzero(~prismatic):
        for turn in (0.5, -0.5, 1.0):
            degrees = format_number(180 * turn)
            yield (
                lambda q, j=j, turn=turn: _with_columns(q, {j: q[:, j] + np.pi * turn}),
                f"with {degrees} degrees added to joint {names[j]}'s readings the touches "
                "calibrate plausibly: its zero differs from the robot file's",
                f"add {degrees} degrees to column {names[j]} of {source}, or to that joint's theta "
                "in the robot file",
            )


def joint_conventions(
    robot: Robot, planes: PlaneSet, touches: TouchSet, settings: Settings
) -> Cause | None:
    """One joint-convention slip (:func:`_convention_slips`) whose undoing makes the refit pass the
    gate.  Screened by the nominal robot's coplanarity (every plane free): a slip moves tips by
    the reach, nominal errors by millimetres, so only slips whose undoing halves the nominal
    residual at least are refitted, the best MAX_SLIP_REFITS of them.  Each undone copy of the
    readings is made when it is scored or refitted, never all at once."""
    free = PlaneSet.unposed(touches.plane_labels, touches.source)

    def undone(undo) -> TouchSet:
        return TouchSet(touches.labels, undo(touches.q), touches.source, touches.lines)

    def nominal_rms(t: TouchSet) -> float:
        return rms(plane_residuals(robot, free, t))

    now = nominal_rms(touches)
    screened = sorted(
        (nominal_rms(undone(undo)), k, undo, evidence, fix)
        for k, (undo, evidence, fix) in enumerate(_convention_slips(robot, touches.source))
    )
    for residual, _, undo, evidence, fix in screened[:MAX_SLIP_REFITS]:
        if residual > now / 2:
            break
        try:
            refit = attempt(robot, planes, undone(undo), settings)
        except PlanecalError:
            continue
        if refit.passed:
            return Cause(evidence, fix)
    return None


def leave_one_out(
    robot: Robot, planes: PlaneSet, touches: TouchSet, settings: Settings
) -> Cause | None:
    """The first gauge, known offset, known normal or plane whose removal makes the refit pass the
    plausibility gate, with what the refit measured for it; None where no single one does."""
    for fewer_planes, fewer_touches, measure in _candidates(planes, touches):
        try:
            refit = attempt(robot, fewer_planes, fewer_touches, settings)
        except PlanecalError:
            continue
        if refit.passed:
            robot = refit.result.robot
            return Cause(
                *measure(robot, fit_planes(robot, fewer_planes, fewer_touches), robot.length_unit)
            )
    return None


def unscored_model_choice(selection: Selection | None, solver: Solver) -> Cause | None:
    """The model choice kept the nominal model only because no fitted candidate could be
    cross-validated, not because nominal predicted better: its refits stopped at the back-end's
    iteration cap, or were all skipped (too few touches).  Refits that collapsed or failed
    otherwise point at the data, which the other causes judge."""
    if selection is None or selection.chosen != 0 or not np.isnan(selection.held_rms[1:]).all():
        return None
    failures = [why for why in selection.failures[1:] if why]
    if Status.MAX_ITERATIONS.value in failures:
        other = (
            "" if solver.name == DEFAULT_SOLVER else f" or compare with `solver={DEFAULT_SOLVER!r}`"
        )
        fix = (
            f"raise `max_iterations`{other} ({solver.name} stopped at its cap in the "
            "cross-validation refits)"
        )
    elif all(why.startswith(SKIPPED) for why in failures):
        fix = "record more touches, or choose the free parameters with `free`"
    else:
        return None
    return Cause(
        "the model choice kept the nominal model because no fitted model could be scored on "
        f"held-out touches ({selection.note})",
        fix,
    )


def diagnose(
    robot: Robot,
    planes: PlaneSet,
    touches: TouchSet,
    settings: Settings,
    result: Result,
    selection: Selection | None = None,
) -> list[Cause]:
    """The causes the evidence shows for a failed or implausible ``result`` of a fit with free set
    ``free`` (calibrate's ``free``: "auto", "identifiable", "all" or names) and, where the model was
    chosen by cross-validation, its ``selection``; possibly none.  A model choice that could score
    no fitted model is named only where the data show no slip (wrong data also stops refits)."""
    formulation, free, solver = settings.formulation, settings.free, settings.solver
    causes = [
        joint_units(robot, touches),
        iteration_cap(solver, result),
        scale_reference(planes, formulation, result, free),
    ]
    if not formulation_class(
        formulation
    ).uses_plane_poses:  # only leaving out a plane's touches can matter
        planes = PlaneSet.unposed(touches.plane_labels, planes.source)
    if causes[0] is None:
        slip = joint_conventions(robot, planes, touches, settings) or leave_one_out(
            robot, planes, touches, settings
        )
        causes.append(slip or unscored_model_choice(selection, solver))
    if not result.ok and solver.failure_hint:
        causes.append(Cause(f"{solver.name} ended {result.status.value}", solver.failure_hint))
    return [c for c in causes if c is not None]


def refusal(plausibility: Plausibility, causes: list[str]) -> str:
    """The one-line message of a result the gate refuses: what failed, then the evidence found."""
    failed = "; ".join(plausibility.failed)
    cause = (" Cause: " + " ".join(causes)) if causes else ""
    return (
        f"implausible result: {failed}.{cause} No calibrated robot written "
        "(`accept_implausible=True` keeps it, marked)."
    )
