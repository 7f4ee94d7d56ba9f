"""The numpy fast path of forward kinematics, for one parameter vector shared by all
configurations (the generic forward pass in :mod:`.kinematics` serves the Jacobian, torch, CasADi
and one parameter vector per configuration; a property test ties the two).

Each link is a product of elementary transforms (``Rz(theta+q) Tz(d) Tx(a) Rx(alpha) Ry(beta)``
for standard DH, ``Rx(alpha) Tx(a) Ry(beta) Rz(theta+q) Tz(d)`` for modified DH; a prismatic
joint's reading adds to d instead of theta).  The tip is the tool point carried from the last
link to the base, right to left: a point is three numbers, where a frame is twelve, so each link
costs two plane rotations of two components and two additions instead of rotating three axes.
Components stay Python floats until a joint reading reaches them (the constant transforms at the
tool end fold into numbers), and every configuration runs the same elementwise steps, so a tip is
the same bits alone or in any batch.
"""

from __future__ import annotations

import math

import numpy as np

from .transforms import pose_xyz_rpy

FAST_CHUNK = 8192  # configurations per pass: a pass's (FAST_CHUNK,) temporaries stay in cache
PLANES = ((1, 2), (2, 0), (0, 1))  # the components a rotation about x, y or z mixes


class Chain:
    """One robot's links at one parameter vector ``p``, as elementary steps in chain order:
    ``("rot", axis, cos, sin)``, ``("move", axis, length)``, and the joint's ``("joint", i, theta or d)``."""

    def __init__(self, robot, p: np.ndarray):
        rows, is_prismatic, values = robot.layout(), robot.is_prismatic, p.tolist()
        self.steps, self.revolute = [], np.flatnonzero(~is_prismatic)
        self.theta = p[[r["theta"] for r in rows]][self.revolute]
        for i, (row, prismatic) in enumerate(zip(rows, is_prismatic)):
            a, d, alpha, theta = (values[row[f]] for f in ("a", "d", "alpha", "theta"))
            rot_x = ("rot", 0, math.cos(alpha), math.sin(alpha))
            rot_y = [] if row["beta"] is None else [("rot", 1, math.cos(values[row["beta"]]), math.sin(values[row["beta"]]))]
            if prismatic:
                joint = [("rot", 2, math.cos(theta), math.sin(theta)), ("slide", i, d)]
            else:
                joint = [("turn", int(np.searchsorted(self.revolute, i)), None), ("move", 2, d)]
            if robot.convention == "dh":
                self.steps += joint + [("move", 0, a), rot_x] + rot_y
            else:
                self.steps += [rot_x, ("move", 0, a)] + rot_y + joint
        self.tool = [0.0, 0.0, 0.0] if robot.tool is None else values[robot.tool_index():robot.tool_index() + 3]
        self.base = None if robot.base is None else pose_xyz_rpy(p[robot.base_index() + np.arange(6)])

    def joint_trig(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """cos and sin (n_revolute, m) of each revolute joint's theta + q."""
        angles = q[:, self.revolute].T + self.theta[:, None]
        return np.cos(angles), np.sin(angles)

    def tips(self, q: np.ndarray, trig=None) -> list:
        """The tip's components (each (m,) or a float) for the (m, n) readings ``q``; ``trig``:
        :meth:`joint_trig` of ``q``, where the caller has it."""
        cos, sin = self.joint_trig(q) if trig is None else trig
        point = list(self.tool)
        for kind, k, value in ((s[0], s[1], s[2:]) for s in reversed(self.steps)):
            if kind == "move":
                point[k] = _add(point[k], value[0])
            elif kind == "slide":
                point[2] = _add(q[:, k] + value[0], point[2])
            else:
                c, s = (cos[k], sin[k]) if kind == "turn" else value
                i, j = PLANES[2 if kind == "turn" else k]
                point[i], point[j] = _rotate(point[i], point[j], c, s)
        if self.base is not None:
            R, t = self.base[:3, :3], self.base[:3, 3]
            point = [R[k, 0] * point[0] + R[k, 1] * point[1] + R[k, 2] * point[2] + t[k] for k in range(3)]
        return point


def _is_zero(x) -> bool:
    return isinstance(x, float) and x == 0.0


def _add(x, y):
    """``x + y``, in place where ``x`` is an array of this pass's own."""
    if isinstance(x, np.ndarray):
        x += y
        return x
    return x + y


def _rotate(u, v, c, s):
    """``(u c - v s, u s + v c)``, skipping the products of components still exactly zero."""
    if _is_zero(v):
        return (0.0, 0.0) if _is_zero(u) else (u * c, u * s)
    if _is_zero(u):
        return v * -s, v * c
    return u * c - v * s, u * s + v * c


def tips_into(chain: Chain, q: np.ndarray, tips: np.ndarray, trig=None) -> None:
    """Tip positions of the (m, n) readings ``q`` into ``tips`` (m, 3)."""
    for k, component in enumerate(chain.tips(q, trig)):
        tips[:, k] = component
