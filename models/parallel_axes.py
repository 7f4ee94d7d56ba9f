"""Near-parallel consecutive joint axes and Hayati's beta.

When two consecutive joint axes are (nearly) parallel, Denavit-Hartenberg's common normal between
them has no well-defined foot: a small tilt beta of the second axis about y slides it along the
first axis by about lever * beta / alpha^2, so that joint's DH offset d swings by tens to hundreds
of millimetres for a fraction of a degree.  Where a tilt the prior admits
(``NEAR_PARALLEL_PRIOR_SCALES`` prior angle scales) is as large as the twist itself, planecal uses
Hayati's parameterisation for the joint (Hayati & Mirmirani 1985): a rotation beta about the
link's y axis is added and the ill-conditioned d, that of the first joint of the pair (standard
DH row i joins joints i and i+1, modified DH row i joints i-1 and i), is held at nominal.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .kinematics import Robot
from .priors import PriorScales

NEAR_PARALLEL_PRIOR_SCALES = 3.0


def twist_threshold(priors: PriorScales) -> float:
    """|sin alpha| below which a joint's DH offset is ill-conditioned (rad, see the module text)."""
    return NEAR_PARALLEL_PRIOR_SCALES * priors.angle


@dataclass(frozen=True)
class HayatiJoint:
    """One link switched to Hayati's beta: ``row`` (1-based), the joints whose axes its twist joins,
    the twist, and the d held at nominal."""

    row: int
    joints: tuple[int, int]
    alpha: float
    held: str
    added_beta: bool

    def problem(self, threshold: float) -> str:
        return (
            f"axes of joints {self.joints[0]} and {self.joints[1]} are near-parallel (|sin "
            f"alpha{self.row}| = {abs(np.sin(self.alpha)):.3g} < {threshold:.3g}): DH's "
            f"{self.held} is ill-conditioned there"
        )

    def describe(self, threshold: float) -> str:
        """What calibrate did about it."""
        return (
            f"{self.problem(threshold)}, so link {self.row} uses Hayati's beta{self.row} and "
            f"{self.held} is held at nominal"
        )

    def robot_yaml_change(self) -> str:
        return (
            f"add `beta: 0.0` to link {self.row} in robot.yaml and leave {self.held} out of the "
            "free parameters"
        )


def near_parallel_joints(robot: Robot, priors: PriorScales | None = None) -> list[HayatiJoint]:
    """The links whose twist between two consecutive joint axes is within the threshold."""
    threshold = twist_threshold(priors or PriorScales())
    shift = (
        1 if robot.convention == "dh" else 0
    )  # row i joins the axes of joints i - 1 + shift and i + shift
    rows = range(2 - shift, robot.n_joints + 1 - shift)
    return [
        HayatiJoint(
            row,
            (row - 1 + shift, row + shift),
            float(robot.alpha[row - 1]),
            f"d{row - 1 + shift}",
            not robot.has_beta[row - 1],
        )
        for row in rows
        if abs(np.sin(robot.alpha[row - 1])) < threshold
    ]


def with_beta(robot: Robot, joints: list[HayatiJoint]) -> Robot:
    """``robot`` with a beta parameter (0 where absent) on each of ``joints``' links: the same tip
    positions, one more parameter per switched link."""
    beta = robot.beta.copy()
    for joint in joints:
        if joint.added_beta:
            beta[joint.row - 1] = 0.0
    return replace(robot, beta=beta)
