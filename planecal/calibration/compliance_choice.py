"""Which joints' compliance a calibration models: the ones the user names, or with ``"auto"`` the
choice cross-validation makes between the robot as given (geometric, or with the compliances its
file models) and one with a compliance on every revolute joint gravity loads over the touches as
well.

Both candidates are the minimal identifiable set of their robot (a compliance the planes cannot
see is held like any unidentifiable parameter), refitted without each fold and scored by the
held-out touches' distances from the planes fitted to the training touches, as the small-data
model choice scores its candidates (:func:`.model_choice.held_out`).  Compliance is chosen only
where its held-out gain over the robot as given is significant (:class:`.model_choice.Gain`, a
one-sided corrected t test at GAIN_LEVEL): more unknowns fit noise, and a chance gain on the
held-out touches must not add them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from planecal.calibration.evaluation import assign_folds, default_folds
from planecal.calibration.model_choice import GAIN_LEVEL, Gain, held_out
from planecal.models.build import build_problem
from planecal.models.compliance import (
    check_masses,
    compliant_joints,
    gravity_torques,
    modelled_joints,
    reference_torque,
)
from planecal.models.data import PlaneSet, TouchSet
from planecal.models.errors import InputError
from planecal.models.formatting import format_number
from planecal.models.kinematics import Robot
from planecal.models.numerics import rms
from planecal.solvers import Solver

AUTO = "auto"
CANDIDATE_FORMULATION = "point-to-plane"
# folds of the choice where leave-one-out is not used: the corrected t test's power grows with
# them (its variance factor 1/J + n_test/n_train is 0.45 at 5 folds, 0.21 at 10)
CHOICE_FOLDS = 10
LOADED = 1e-6  # of a joint's reference torque: below it, gravity does not load the joint


@dataclass(frozen=True)
class ComplianceChoice:
    """The cross-validated choice: the joints tried, each candidate's held-out RMS (the robot as
    given, with compliance; NaN: a refit failed), the gain test, whether compliance was chosen,
    and what the robot as given is (``baseline``: geometric, or the file's compliances)."""

    joints: tuple[int, ...]
    held_rms: tuple[float, float]
    gain: Gain
    chosen: bool
    scheme: str
    n_held: int
    baseline: str = "geometric"

    def describe(self, unit: str) -> str:
        names = ", ".join(map(str, self.joints))
        verdict = (
            "modelled"
            if self.chosen
            else f"not modelled (the gain is not significant at the {GAIN_LEVEL:.0%} level)"
        )
        return (
            f"compliance of joints {names} {verdict}: {self.scheme} cross-validation "
            f"({self.n_held} touches held out), held-out RMS {self.baseline} "
            f"{format_number(self.held_rms[0])}, with compliance {format_number(self.held_rms[1])}"
            f" {unit} (gain t {format_number(self.gain.t, 3)}, threshold "
            f"{format_number(self.gain.threshold, 3)})"
        )

    def to_dict(self) -> dict:
        return {
            "joints": list(self.joints),
            "held_out_rms": {"as given": self.held_rms[0], "compliance": self.held_rms[1]},
            "baseline": self.baseline,
            "gain_t": self.gain.t,
            "gain_threshold": self.gain.threshold,
            "chosen": self.chosen,
            "scheme": self.scheme,
            "held_out_touches": self.n_held,
        }


def with_compliance(robot: Robot, joints) -> Robot:
    """``robot`` with the compliance of ``joints`` (see :func:`compliant_joints`) a parameter,
    beside those the robot file models (each keeps its value as the nominal)."""
    check_masses(robot)
    return robot.with_compliance(
        sorted(set(compliant_joints(robot, joints)) | modelled_joints(robot))
    )


def loaded_joints(robot: Robot, touches: TouchSet) -> list[int]:
    """The revolute joints gravity loads over the touches: the RMS of their torque above
    LOADED of their reference torque (a vertical axis, or a joint that carries nothing, is not)."""
    torque = np.sqrt(np.mean(gravity_torques(robot, touches.q) ** 2, axis=0))
    loaded = (torque > LOADED * reference_torque(robot)) & ~robot.is_prismatic
    return [j + 1 for j in np.flatnonzero(loaded)]


def choose_compliance(
    robot: Robot, planes: PlaneSet, touches: TouchSet, solver: Solver
) -> tuple[Robot, ComplianceChoice | None]:
    """The robot to calibrate, with compliance where cross-validation chooses it (see the module
    text), and the choice (None where no fold could be held out)."""
    check_masses(robot)
    joints = loaded_joints(robot, touches)
    if not joints:
        raise InputError(
            "gravity loads no revolute joint in these touches: no compliance to choose",
            field="compliance",
        )
    compliant = with_compliance(robot, joints)
    problems = [
        build_problem(candidate, planes, touches, CANDIDATE_FORMULATION, free="identifiable")
        for candidate in (robot, compliant)
    ]
    folds, scheme = default_folds(touches)
    if scheme != "leave-one-out":
        folds, scheme = CHOICE_FOLDS, f"{CHOICE_FOLDS}-fold"
    fold_of = assign_folds(touches, folds)
    if not (fold_of >= 0).any():
        return robot, None
    held, _ = held_out(problems, solver, fold_of)
    rows = fold_of >= 0
    scores = tuple(float(rms(h[rows])) if not np.isnan(h[rows]).any() else np.nan for h in held)
    gain = Gain.of(held[0], held[1], fold_of)
    chosen = bool(gain.significant and scores[1] < scores[0])
    baseline = (
        "geometric"
        if robot.compliance is None
        else "with the file's compliance of joints "
        + ", ".join(map(str, sorted(modelled_joints(robot))))
    )
    choice = ComplianceChoice(
        tuple(joints), scores, gain, chosen, scheme, int(rows.sum()), baseline
    )
    return (compliant if chosen else robot), choice


def resolve_compliance(
    robot: Robot, planes: PlaneSet, touches: TouchSet, compliance, solver: Solver
) -> tuple[Robot, ComplianceChoice | None]:
    """The robot as ``compliance`` asks (None: as given; ``"auto"``: :func:`choose_compliance`;
    joints: :func:`with_compliance`) and the cross-validated choice where one was made."""
    if compliance is None:
        return robot, None
    if isinstance(compliance, str) and compliance.strip() == AUTO:
        return choose_compliance(robot, planes, touches, solver)
    if not isinstance(compliance, str | Sequence):
        raise InputError(
            f"must be 'auto' or the joints to model, got {compliance!r}", field="compliance"
        )
    return with_compliance(robot, compliance), None
