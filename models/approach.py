"""The probe's approach to a plane (Sect. 4): from a configuration above the plane, the
controller moves the tip toward it along the normal (a resolved-rate line in joint space,
planned on the nominal model) until the actual tip meets the plane.  Shared by the simulator
(random starts) and the touch planner (candidate touches on the nominal model)."""

from __future__ import annotations

import numpy as np

from .kinematics import Robot, forward_kinematics, joint_jacobian

MAX_JOINT_SPEED = 0.01  # rad per mm of approach: slower approaches are too near a singularity
NEWTON_STEPS = 8
ON_PLANE = 1e-9  # |distance| of an accepted touch from its plane (length unit)


def approach_direction(nominal: Robot, q0: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Joint-space direction (m, n) moving the nominal tip by -normal per unit length."""
    _, Jq = joint_jacobian(nominal, q0)
    return np.einsum("mjc,c->mj", np.linalg.pinv(Jq), -normal)


def approach(nominal: Robot, actual: Robot, normal, offset: float, q0: np.ndarray):
    """Where the approach from each start ``q0`` (m, n) meets the plane ``normal . x = offset``
    with the ``actual`` robot: (q0, direction, travel s) of the starts that get there within the
    joint limits, moving forward and fast enough, the touch being ``q0 + s * direction``."""
    n = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    lo, hi = nominal.joint_bounds
    dq = approach_direction(nominal, q0, n)
    keep = np.linalg.norm(dq, axis=1) < MAX_JOINT_SPEED
    q0, dq = q0[keep], dq[keep]
    s = forward_kinematics(actual, q0) @ n - offset
    for _ in range(NEWTON_STEPS):
        tips, Ja = joint_jacobian(actual, q0 + s[:, None] * dq)
        slope = np.einsum("c,mcj,mj->m", n, Ja, dq)
        s = s - (tips @ n - offset) / slope
    end = q0 + s[:, None] * dq
    residual = forward_kinematics(actual, end) @ n - offset
    ok = (np.abs(residual) < ON_PLANE) & (s > 0) & np.all((end >= lo) & (end <= hi), axis=1)
    return q0[ok], dq[ok], s[ok]


def random_starts(nominal: Robot, actual: Robot, normal, offset: float, count: int, rng,
                  heights: tuple[float, float]) -> np.ndarray:
    """Random configurations within the joint limits whose actual tip is ``heights`` above the plane."""
    n = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    lo, hi = nominal.joint_bounds
    q0 = rng.uniform(lo, hi, (count, nominal.n_joints))
    height = forward_kinematics(actual, q0) @ n - offset
    return q0[(height > heights[0]) & (height < heights[1])]
