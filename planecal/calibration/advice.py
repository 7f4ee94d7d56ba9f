"""Advice on each direction the data cannot identify: what it means for the tip and what would
make it identifiable, decided from how it moves the tip over the workspace."""

from __future__ import annotations

import re
from typing import TYPE_CHECKING

import numpy as np

from planecal.models.identifiability import (
    DEFAULT_RANK_TOLERANCE,
    readable_names,
    structural_jacobian,
)
from planecal.models.kinematics import TOOL_NAMES, Robot, tip_jacobian
from planecal.models.numerics import rms
from planecal.models.problem import Problem

if TYPE_CHECKING:
    from planecal.calibration.record import Calibration

ADVICE_CONFIGURATIONS = 200
ADVICE_SEED = 0
MOTION_TOLERANCE = 1e-3  # relative tip motion below which a direction "does not move the tip"


def _parse_terms(text: str) -> list[tuple[float, str]]:
    """``[(1.0, "d3"), (-1.0, "d2")]`` from ``"d3 - d2"``, ``[(1.0, "d1"), (1.0, "Z offset")]`` from
    ``"d1 + Z offset"`` (the format identifiability writes, its coefficients rounded to 3 digits);
    text of another form gives names that are no unknown's."""
    terms, sign = [], 1.0
    for k, part in enumerate(re.split(r" ([+-]) ", text)):
        if k % 2:
            sign = 1.0 if part == "+" else -1.0
            continue
        number, _, name = part.partition(" ")
        try:
            terms.append((sign * float(number), name))
        except ValueError:  # no coefficient written: 1, and the whole part is the name ("Z offset")
            terms.append((sign, part))
    return terms


def direction_coefficients(
    text: str, problem_all: Problem, structural: np.ndarray
) -> dict[str, float] | None:
    """The exact coefficients (physical units) of the unidentifiable direction ``text``: the null
    vector of ``structural`` (:func:`models.identifiability.structural_jacobian` of ``problem_all``)
    on the unknowns the text names that is nearest to its rounded coefficients; None where the
    text is not such a combination of unknowns."""
    terms = _parse_terms(text)
    names = readable_names(problem_all)
    if any(name not in names for _, name in terms):
        return None
    idx = np.array([names.index(name) for _, name in terms])
    scale = problem_all.scale[idx]
    rounded = np.array([c for c, _ in terms]) / scale  # in the problem's scaled unknowns
    _, s, Vt = np.linalg.svd(structural[:, idx])
    norm = np.linalg.norm(structural, 2)
    null = Vt[int((s > DEFAULT_RANK_TOLERANCE * norm).sum()) :].T
    exact = null @ (null.T @ rounded)
    if np.linalg.norm(exact) < 0.5 * np.linalg.norm(
        rounded
    ):  # not near a null direction on these unknowns
        return None
    physical = exact * scale
    return {name: float(c) for (_, name), c in zip(terms, physical / np.abs(physical).max())}


def _configurations(robot: Robot, count: int) -> np.ndarray:
    lo, hi = robot.joint_limits.T if robot.joint_limits is not None else (-np.pi, np.pi)
    return np.random.default_rng(ADVICE_SEED).uniform(lo, hi, (count, robot.n_joints))


def workspace_jacobian(robot: Robot) -> np.ndarray:
    """The tip Jacobian (configurations, 3, parameters) at ADVICE_CONFIGURATIONS configurations
    spread over the joint limits (seeded): the workspace a direction's effect is judged over."""
    return tip_jacobian(robot, _configurations(robot, ADVICE_CONFIGURATIONS))[1]


def tip_effect(
    text: str, calibration: Calibration, structural: np.ndarray, workspace: np.ndarray
) -> float:
    """How far one prior scale along the unidentifiable direction ``text`` moves the tip: the RMS
    tip displacement over ``workspace`` (:func:`workspace_jacobian`) for its robot part scaled to
    unit length in prior scales.  0 where it moves no tip (a redundancy of the parameters, or the
    plane unknowns alone), NaN where the text is no direction of the unknowns.  The touches cannot
    see it, so this is how much the calibrated model's predictions elsewhere depend on it."""
    problem_all, robot = calibration.problem_all, calibration.nominal
    symmetries = dict(structural_jacobian(problem_all)[1])
    if text in symmetries:  # a named symmetry (the length scale, a base rotation): its own vector
        physical = symmetries[text] * problem_all.scale
        step = np.zeros(len(robot.parameter_names))
        step[problem_all.free_index] = physical[: problem_all.n_params]
    else:
        coefficients = direction_coefficients(text, problem_all, structural)
        if coefficients is None:
            return float("nan")
        step = np.array([coefficients.get(name, 0.0) for name in robot.parameter_names])
    size = np.linalg.norm(step / calibration.prior_scales.per_parameter(robot))
    if size == 0:
        return 0.0
    step = step / size
    motion = workspace @ step
    lever = float(np.sum(np.abs(step) * robot.tip_motion_per_unit()))
    effect = float(np.sqrt(np.mean(np.sum(motion**2, axis=1))))
    return effect if effect >= MOTION_TOLERANCE * lever else 0.0


def advise(
    text: str, calibration: Calibration, structural: np.ndarray, workspace: np.ndarray | None = None
) -> str:
    """What the direction ``text`` means for the tip and what would make
    it identifiable, decided from how it moves the tip over the workspace
    (``structural``: see :func:`direction_coefficients`; ``workspace``:
    :func:`workspace_jacobian`, computed where not given)."""
    problem_all, planes = calibration.problem_all, calibration.planes
    robot = calibration.nominal
    with_normal = [label for label, spec in planes.planes.items() if spec.normal is not None]
    ignores_planes = problem_all.formulation == "normal-consistency"
    use_planes = (
        " The normal-consistency formulation uses none of the planes file's normals, offsets or "
        "gauges: use point-to-plane (or aligned-difference) to let them fix this."
        if ignores_planes
        else ""
    )
    if text.startswith("length scale"):
        named = " ".join(calibration.identifiability.unidentifiable)
        reference = [
            n for n in calibration.identifiability.fixed if not re.search(rf"\b{n}\b", named)
        ]
        example = with_normal[0] if with_normal else "P"
        return (
            "scaling every length keeps each plane a plane and the unknown plane offsets absorb "
            "it, so the touches cannot tell the robot's size. Fix: a gauge, a second plane "
            f"parallel to {example} at a measured distance (`gauges: [{{planes: [{example}, "
            f"{example}2], distance: ...}}]` in the planes file), or a known plane offset."
            + use_planes
            + (
                f" Held at nominal as the scale reference: {', '.join(reference)}."
                if reference
                else ""
            )
        )
    if text.startswith("base rotation"):
        return (
            "no plane orientation is used, so turning the whole robot about the base z axis "
            "changes no residual. Fix: give the plane normals in the planes file and use "
            "point-to-plane."
            + (" Held at nominal: theta1." if "theta1" in calibration.identifiability.fixed else "")
        )
    coefficients = direction_coefficients(text, problem_all, structural)
    if coefficients is None:
        return "no automatic advice for this direction."
    parameter_names = robot.parameter_names
    params = [n for n in coefficients if n in parameter_names]
    held = [n for n in params if n not in calibration.problem.free_names]
    held_text = f" Held at nominal: {', '.join(held)}." if held else ""
    if not params:
        return "involves only plane parameters: spread more touches over those planes." + held_text
    dp = np.zeros(len(parameter_names))
    for name in params:
        dp[parameter_names.index(name)] = coefficients[name]
    J = workspace_jacobian(robot) if workspace is None else workspace
    motion = J @ dp
    lever = float(np.sum(np.abs(dp) * robot.tip_motion_per_unit()))
    shift = motion.mean(axis=0)
    names = " and ".join(sorted(params))
    one = len(params) == 1
    if rms(motion) < MOTION_TOLERANCE * lever:
        last_angles = {f"{f}{robot.n_joints}" for f in ("alpha", "theta", "beta")}
        last_link = last_angles | {f"{f}{robot.n_joints}" for f in ("a", "d")} | set(TOOL_NAMES)
        if set(params) <= last_angles:
            return (
                f"{names} only {'turns' if one else 'turn'} the last frame about an axis through "
                "the tip, so no tip position depends on it. Fix: mount the probe off that axis (a "
                "`tool:` offset in the robot file perpendicular to it); predicted tip positions "
                "do not need it." + held_text
            )
        why = (
            "the last link and the tool offset place the same tip point in two ways"
            if set(params) <= last_link
            else "a redundancy of the DH parameterisation, typically parallel joint axes"
        )
        return (
            f"{names} move the tip identically in every configuration ({why}): no measurement "
            "separates them and tip positions depend only on their combination; no fix is needed."
            + held_text
        )
    if rms(motion - shift) < MOTION_TOLERANCE * lever:
        axis = shift / np.linalg.norm(shift)
        along = [
            label
            for label in with_normal
            if abs(planes.planes[label].normal @ axis) > 0.5 and planes.planes[label].offset is None
        ]
        return (
            f"{names} {'translates' if one else 'translate'} every tip by the same vector "
            f"(direction {np.round(axis, 3).tolist()}), which the unknown plane offsets absorb. "
            "Fix: measure the offset of "
            f"{'plane ' + ' or '.join(along) if along else 'a plane with a normal along it'} in "
            "the base frame (`offset:` in the planes file); it only shifts predictions by a "
            "constant." + use_planes + held_text
        )
    return (
        f"{names} {'changes' if one else 'change'} tip positions elsewhere in the workspace but "
        "not at these touches: the planes and configurations do not excite them. Fix: add a plane "
        "with a different (tilted) normal or more planes, and spread the touches over the "
        "workspace." + held_text
    )
