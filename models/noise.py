"""The measurement noise model of a touch, and the per-touch variance of its signed plane distance.

Per touch i on a plane with unit normal n: encoder noise N(0, s_q^2) on each joint reading gives
variance s_q^2 |J_q(q_i)' n|^2; the probe's retract steps put the recorded point uniformly within
one step of the trigger point, variance retract_step^2 / 12 (the half-step mean shift is absorbed
by the plane offset); probe repeatability adds s_rep^2.  J_q is the theta columns of the
identification Jacobian, so the variance costs no extra kinematics.  Where the model is not known,
:func:`estimate_noise` fits the encoder and constant components to an unweighted fit's residuals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .checks import expect_number
from .errors import InputError
from .kinematics import Robot

MIN_DOF_PER_COMPONENT = 10  # residual degrees of freedom per variance component estimated


@dataclass(frozen=True)
class NoiseModel:
    """Encoder standard deviation (the robot's angle unit as the solver sees it: rad), probe retract
    step and repeatability (length unit); ``source`` says whether it was given or estimated."""

    encoder: float = 0.0
    retract_step: float = 0.0
    repeatability: float = 0.0
    source: str = "given"

    def __post_init__(self):
        for name in ("encoder", "retract_step", "repeatability"):
            expect_number(getattr(self, name), field=name, minimum=0.0)
        if self.constant_variance <= 0.0 and self.encoder <= 0.0:
            raise InputError(
                "a noise model needs a positive `encoder`, `retract_step` or `repeatability` "
                "(every touch would weigh infinitely)"
            )

    @property
    def constant_variance(self) -> float:
        """The part of every touch's variance that does not depend on the configuration."""
        return self.retract_step**2 / 12.0 + self.repeatability**2

    def variance(self, joint_jacobian: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """Variance of each touch's signed plane distance, from the joint Jacobians (m, 3, n) and
        the
        unit normals (m, 3) of the touches' planes."""
        return self.encoder**2 * encoder_gain(joint_jacobian, normals) + self.constant_variance

    def describe(self) -> str:
        parts = [
            f"encoder {self.encoder:.3g} rad",
            f"retract step {self.retract_step:.3g}",
            f"repeatability {self.repeatability:.3g}",
        ]
        return f"{self.source}: " + ", ".join(parts)


def encoder_gain(joint_jacobian: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """|J_q' n|^2 per touch: the plane-distance variance of unit encoder noise."""
    projected = np.einsum("mc,mcj->mj", np.asarray(normals, dtype=float), joint_jacobian)
    return np.sum(projected**2, axis=1)


def theta_columns(robot: Robot) -> list[int]:
    """Indices of the theta parameters: their Jacobian columns are the joint Jacobian."""
    return [row["theta"] for row in robot.layout()]


def estimate_noise(gain: np.ndarray, residuals: np.ndarray, dof: int) -> NoiseModel:
    """The two variance components (encoder, constant) from the residuals of an unweighted fit
    with ``dof`` residual degrees of freedom: E r_i^2 = (N - n)/N (a g_i + b), g_i the encoder gain,
    fitted by non-negative least squares.  The constant part is reported as repeatability."""
    N = len(residuals)
    if dof < 2 * MIN_DOF_PER_COMPONENT:
        raise InputError(
            f"{dof} residual degrees of freedom are too few to estimate the two noise components "
            f"(at least {2 * MIN_DOF_PER_COMPONENT}): give the noise model (`noise_model`)",
            field="noise_model",
        )
    from scipy.optimize import nnls  # scipy.optimize costs a third of a second to import: only here

    A = np.column_stack([gain, np.ones(N)]) * (dof / N)
    scale = np.abs(A).max(axis=0)
    (a, b), _ = nnls(A / scale, np.asarray(residuals, dtype=float) ** 2)
    a, b = a / scale[0], b / scale[1]
    if b <= 0:  # keep every weight finite: a floor of 1e-6 of the mean variance
        b = 1e-6 * float(np.mean(a * gain))
    return NoiseModel(
        encoder=float(np.sqrt(a)), repeatability=float(np.sqrt(b)), source="estimated"
    )
