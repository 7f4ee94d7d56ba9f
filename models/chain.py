"""The numpy path of forward kinematics and the identification Jacobian (the generic
component-list pass in :mod:`.kinematics` serves torch and CasADi; a property test ties the two).

The chain is a list of elementary steps, each a rotation about or a translation along one axis of
the current frame by one parameter (plus a joint reading): the base, per link ``Rz(theta+q) Tz(d)
Tx(a) Rx(alpha) Ry(beta)`` (standard DH) or ``Rx(alpha) Tx(a) Ry(beta) Rz(theta+q) Tz(d)``
(modified DH), and the tool offset.  The tip is carried from the last step to the first (a point
is three numbers where a frame is twelve), and a step's Jacobian column is its axis or its axis
crossed with the tip in the frame after it, so no frame origin is needed.  Joint angles enter by
angle addition from cos q and sin q, computed once for a set of readings that many passes use
(:class:`Readings`).  Every configuration runs the same elementwise steps, so a tip is the same
bits alone, in any batch, or with one parameter column per robot (the steps no joint reading
reaches run once per robot and are spread by index).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .trig import cos_sin

FAST_CHUNK = 4096  # configurations per pass: a pass's temporaries stay in cache
PLANES = ((1, 2), (2, 0), (0, 1))  # the components a rotation about x, y or z mixes
LINK_STEPS = {
    "dh": ("theta", "d", "a", "alpha", "beta"),
    "mdh": ("alpha", "a", "beta", "theta", "d"),
}
STEP_AXIS = {"theta": 2, "d": 2, "a": 0, "alpha": 0, "beta": 1}
ROTATIONS = ("theta", "alpha", "beta")


@dataclass(frozen=True)
class Readings:
    """Joint readings ``q`` (m, n) and, where carried (:meth:`with_trig`), the cos and sin (n, m)
    of every column (rows contiguous).  Indexing takes the same configurations of all three, so a
    pass over a chunk of readings gets that chunk's trig."""

    q: np.ndarray
    cos: np.ndarray | None = None
    sin: np.ndarray | None = None

    @classmethod
    def with_trig(cls, q: np.ndarray) -> Readings:
        """``q`` with its cos and sin, for readings that several passes use."""
        return cls(q, *cos_sin(q.T))

    @classmethod
    def many(cls, qs: Sequence[np.ndarray]) -> list[Readings]:
        """:meth:`with_trig` of each of ``qs`` (in order), the cos and sin of those of one width
        in one call (elementwise: the same numbers as a call each, which for a few hundred
        readings costs more than the arithmetic)."""
        found: list[Readings | None] = [None] * len(qs)
        widths: dict[int, list[int]] = {}
        for k, q in enumerate(qs):
            widths.setdefault(q.shape[1], []).append(k)
        for members in widths.values():
            cos, sin = cos_sin(
                (
                    qs[members[0]]
                    if len(members) == 1
                    else np.concatenate([qs[k] for k in members])
                ).T
            )
            bounds = np.cumsum([0] + [len(qs[k]) for k in members])
            for k, lo, hi in zip(members, bounds, bounds[1:]):
                found[k] = cls(qs[k], cos[:, lo:hi], sin[:, lo:hi])
        return found

    @classmethod
    def joined(cls, parts: Sequence[Readings]) -> Readings:
        """Readings one after another (each part's trig carried where every part carries it)."""
        if len(parts) == 1:
            return parts[0]
        q = np.concatenate([r.q for r in parts])
        if any(r.cos is None for r in parts):
            return cls(q)
        return cls(
            q,
            np.concatenate([r.cos for r in parts], axis=1),
            np.concatenate([r.sin for r in parts], axis=1),
        )

    def __len__(self) -> int:
        return len(self.q)

    def __getitem__(self, index) -> Readings:
        if self.cos is None:
            return Readings(self.q[index])
        return Readings(self.q[index], self.cos[:, index], self.sin[:, index])

    def trig(self, columns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """cos and sin (len(columns), m) of the readings' ``columns``: the carried ones, else
        computed now."""
        if self.cos is None:
            return cos_sin(self.q[:, columns].T)
        if len(columns) == self.cos.shape[0]:  # columns are ascending: all of them, in order
            return self.cos, self.sin
        return self.cos[columns], self.sin[columns]


@dataclass(frozen=True)
class Steps:
    """A robot structure's steps ``(rotates, axis, parameter index, joint)`` (``joint``: the
    revolute joint's row in :meth:`Chain.joint_trig` for a turning step, the reading's column for a
    sliding one, else None); ``slot``: each step's row among the rotation angles or the lengths;
    ``spread_rotations`` / ``spread_lengths``: the rows a pass needs per configuration where the
    parameters are per robot (no joint step's angle, no length after the last joint step), each
    step's row among them ``spread_slot``; ``first_joint`` / ``last_joint``: the first and last
    step a joint reading enters."""

    steps: tuple
    slot: tuple
    spread_rotations: np.ndarray
    spread_lengths: np.ndarray
    spread_slot: tuple
    rotation_index: np.ndarray
    length_index: np.ndarray
    theta_index: np.ndarray
    revolute: np.ndarray
    joint_steps: tuple
    tool_rotation: tuple
    first_joint: int
    last_joint: int


_STEPS: dict[tuple, Steps] = {}


def steps_of(robot) -> Steps:
    """The :class:`Steps` of ``robot``'s structure (built once per structure)."""
    types = None if robot.joint_types is None else tuple(robot.joint_types)
    key = (
        robot.convention,
        types,
        tuple(np.isnan(robot.beta)),
        None if robot.tool is None else len(robot.tool),
        robot.base is None,
    )
    found = _STEPS.get(key)
    if found is None:
        found = _STEPS[key] = _build_steps(robot)
    return found


def _build_steps(robot) -> Steps:
    rows, is_prismatic = robot.layout(), robot.is_prismatic
    revolute = np.flatnonzero(~is_prismatic)
    steps, joint_steps, slot, rotation_index, length_index = [], [], [], [], []

    def add(rotates, axis, index, joint=None):
        indices = rotation_index if rotates else length_index
        slot.append(len(indices))
        indices.append(index)
        steps.append((rotates, axis, index, joint))

    if robot.base is not None:
        b = robot.base_index()
        for axis, offset in ((0, 0), (1, 1), (2, 2)):
            add(False, axis, b + offset)
        for axis, offset in ((2, 5), (1, 4), (0, 3)):  # yaw, pitch, roll: Rz Ry Rx
            add(True, axis, b + offset)
    revolute_row = 0
    for i, (row, prismatic) in enumerate(zip(rows, is_prismatic)):
        for field in LINK_STEPS[robot.convention]:
            if row[field] is None:
                continue
            joint = None
            if field == ("d" if prismatic else "theta"):  # the step the joint reading enters
                joint = i if prismatic else revolute_row
                joint_steps.append(len(steps))
            add(field in ROTATIONS, STEP_AXIS[field], row[field], joint)
        revolute_row += int(not prismatic)
    tool_rotation = ()
    if robot.tool is not None:
        t = robot.tool_index()
        for axis in range(3):
            add(False, axis, t + axis)
        tool_rotation = tuple(range(t + 3, t + len(robot.tool)))  # moves no tip: zero columns
    last_joint = joint_steps[-1] if joint_steps else -1
    needed = [
        (rotates and joint is None) or (not rotates and s <= last_joint)
        for s, (rotates, _, _, joint) in enumerate(steps)
    ]
    spread = {True: [], False: []}  # per kind, the slots spread per configuration
    spread_slot = []
    for (rotates, *_), k, need in zip(steps, slot, needed):
        spread_slot.append(len(spread[rotates]) if need else None)
        if need:
            spread[rotates].append(k)

    def index(values):
        return np.array(values, dtype=np.intp)

    return Steps(
        tuple(steps),
        tuple(slot),
        index(spread[True]),
        index(spread[False]),
        tuple(spread_slot),
        index(rotation_index),
        index(length_index),
        index([rows[i]["theta"] for i in revolute]),
        revolute,
        tuple(joint_steps),
        tool_rotation,
        joint_steps[0] if joint_steps else len(steps),
        last_joint,
    )


class Chain:
    """One robot's steps at parameters ``p``: one vector, or one column per robot (P, R), which
    runs a pass through :meth:`at` with ``owner`` (m,) the column of each configuration."""

    def __init__(self, robot, p: np.ndarray):
        s = self.structure = steps_of(robot)
        self.steps, self.joint_steps, self.tool_rotation = s.steps, s.joint_steps, s.tool_rotation
        angles = p[s.rotation_index]
        cos, sin, lengths = np.cos(angles), np.sin(angles), p[s.length_index]
        self.owner = None
        theta = p[s.theta_index]
        self.theta_trig = (
            None if not theta.any() else _constant_trig(theta if p.ndim == 2 else theta[:, None])
        )
        if p.ndim == 2:
            self._spread = (
                cos[s.spread_rotations],
                sin[s.spread_rotations],
                lengths[s.spread_lengths],
            )
        else:
            cos, sin, lengths = (
                cos.tolist(),
                sin.tolist(),
                lengths.tolist(),
            )  # Python floats: the same bits
        self.robot_constants = _constants(self.steps, s.slot, cos, sin, lengths)
        self.constants = self.robot_constants

    def at(self, owner: np.ndarray) -> Chain:
        """This chain for a pass whose configurations belong to the robots ``owner`` (m,)."""
        part = object.__new__(Chain)
        part.__dict__.update(self.__dict__)
        cos, sin, lengths = (np.take(a, owner, axis=1) for a in self._spread)
        part.owner = owner
        if self.theta_trig is not None:
            part.theta_trig = tuple(np.take(a, owner, axis=1) for a in self.theta_trig)
        part.constants = _constants(self.steps, self.structure.spread_slot, cos, sin, lengths)
        return part

    def spread(self, x):
        """A component of one number per robot as one per configuration (numbers stay numbers)."""
        return x[self.owner] if self.owner is not None and isinstance(x, np.ndarray) else x

    def joint_trig(self, readings: Readings) -> tuple[np.ndarray, np.ndarray]:
        """cos and sin (n_revolute, m) of each revolute joint's theta + q (rows contiguous: every
        later step reads them a row at a time), by angle addition from the readings' cos q and
        sin q: cos(theta + q) = cos theta cos q - sin theta sin q, sin(theta + q) = cos theta
        sin q + sin theta cos q, as accurate as cos and sin of the rounded sum theta + q (more
        so for large angles, whose sum rounds coarsely).  Where every theta is 0, cos q and
        sin q themselves (what the addition gives)."""
        c, s = readings.trig(self.structure.revolute)
        if self.theta_trig is None:
            return c, s
        ct, st = self.theta_trig
        cos, sin = c * ct, s * ct
        cos -= s * st
        sin += c * st
        return cos, sin

    def _motion(self, s, q, trig, per_robot=False):
        """Step ``s``'s (cos, sin) or length: constant (one per robot where ``per_robot``), or with
        the joint reading (m,)."""
        rotates, _, _, joint = self.steps[s]
        if joint is None:
            return self.robot_constants[s] if per_robot else self.constants[s]
        return (trig[0][joint], trig[1][joint]) if rotates else q[:, joint] + self.constants[s]

    def tips(self, readings: Readings, trig=None, points: list | None = None) -> list:
        """The tip's components (each (m,) or a float) for the ``readings`` (m, n); ``trig``:
        their :meth:`joint_trig` where the caller has it; ``points``, if given, receives per step
        the tip in the frame after that step (one per robot after the last joint step; the
        backward pass then updates no array in place)."""
        trig = self.joint_trig(readings) if trig is None else trig
        q, point, last_joint = readings.q, [0.0, 0.0, 0.0], self.structure.last_joint
        for s in range(len(self.steps) - 1, -1, -1):
            if s == last_joint:
                point = [self.spread(x) for x in point]
            if points is not None:
                points.append(point)
                point = list(point)
            rotates, axis, _, _ = self.steps[s]
            motion = self._motion(s, q, trig, s > last_joint)
            if rotates:
                i, j = PLANES[axis]
                point[i], point[j] = _rotate(point[i], point[j], *motion)
            else:
                point[axis] = (
                    point[axis] + motion
                    if points is not None
                    else _add_in_place(point[axis], motion)
                )
        if last_joint < 0:
            point = [self.spread(x) for x in point]
        if points is not None:
            points.reverse()
        return point

    def columns_into(
        self,
        readings: Readings,
        tips: np.ndarray,
        outputs: dict[int, np.ndarray],
        directions: np.ndarray | None = None,
    ) -> None:
        """Tips (m, 3) and the Jacobian column of each step ``s`` in ``outputs`` into
        ``outputs[s]`` (3, m), or with ``directions`` (3, m), one per configuration, the column
        along it (m,): from the first joint step on, the frame's columns are carried as their
        components along the direction (a rotation mixes those as it mixes the columns), a third
        of the work, and no (3, m) column is written."""
        q, trig, points = readings.q, self.joint_trig(readings), []
        for k, component in enumerate(self.tips(readings, trig, points)):
            tips[:, k] = component
        first_joint, last_joint = self.structure.first_joint, self.structure.last_joint
        frame = list(np.eye(3)[:, :, None])  # the current frame's x, y, z columns, (3, 1) or (3, m)

        def along(columns):
            return (
                columns
                if directions is None
                else [
                    directions[0] * f[0] + directions[1] * f[1] + directions[2] * f[2]
                    for f in columns
                ]
            )

        for s in range(max(outputs, default=-1) + 1):
            per_robot = s < first_joint
            if s == first_joint:
                if self.owner is not None:
                    frame = [f[:, self.owner] if f.shape[1] > 1 else f for f in frame]
                frame = along(frame)
            rotates, axis, _, _ = self.steps[s]
            if rotates:
                i, j = PLANES[axis]
                c, sn = self._motion(s, q, trig, per_robot)
                frame[i], frame[j] = frame[i] * c + frame[j] * sn, frame[j] * c - frame[i] * sn
            out = outputs.get(s)
            if out is None:
                continue
            f = along([self._spread_frame(x) for x in frame]) if per_robot else frame
            if not rotates:
                out[:] = f[axis]
                continue
            p = [self.spread(x) for x in points[s]] if s > last_joint else points[s]
            np.multiply(
                f[j], p[i], out=out
            )  # e_axis x p = p_i e_j - p_j e_i, in the frame after the step
            out -= f[i] * p[j]

    def _spread_frame(self, column: np.ndarray) -> np.ndarray:
        return column[:, self.owner] if self.owner is not None and column.shape[1] > 1 else column


def _constants(steps, slots, cos, sin, lengths) -> list:
    """Each step's constant: (cos, sin) or length from its row ``slots[s]`` (None: not needed)."""
    return [
        None if k is None else (cos[k], sin[k]) if step[0] else lengths[k]
        for step, k in zip(steps, slots)
    ]


def _constant_trig(angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """cos and sin (rows contiguous) of a robot's constant angles, one per robot or per
    configuration: numpy's, cheaper than the table's for a handful (a pass's readings take
    :func:`.trig.cos_sin`, whose bits must not depend on how many are computed at once)."""
    return np.cos(angles, order="C"), np.sin(angles, order="C")


def is_zero(x) -> bool:
    """Whether ``x`` is the exact constant 0.0 (a Python float), which the chains fold away."""
    return isinstance(x, float) and x == 0.0


def _add_in_place(x, y):
    """``x + y``, in place where ``x`` is an array of this pass's own."""
    if isinstance(x, np.ndarray):
        x += y
        return x
    return x + y


def _rotate(u, v, c, s):
    """``(u c - v s, u s + v c)``, skipping the products of components still exactly zero."""
    if is_zero(v):
        return (0.0, 0.0) if is_zero(u) else (u * c, u * s)
    if is_zero(u):
        return v * -s, v * c
    return u * c - v * s, u * s + v * c


def tips_into(chain: Chain, readings: Readings, tips: np.ndarray) -> None:
    """Tip positions of the ``readings`` (m, n) into ``tips`` (m, 3)."""
    for k, component in enumerate(chain.tips(readings)):
        tips[:, k] = component


def jacobian_into(
    chain: Chain,
    readings: Readings,
    tips: np.ndarray,
    J: np.ndarray,
    columns: Sequence[int] | None = None,
) -> None:
    """Tips (m, 3) and the identification Jacobian into ``J`` (n_params, 3, m), or only its
    ``columns`` (ascending parameter indices) into ``J`` (len(columns), 3, m): the pass then stops
    at the last step they need and writes no other column."""
    if columns is None:
        outputs, zero = (
            {s: J[step[2]] for s, step in enumerate(chain.steps)},
            list(chain.tool_rotation),
        )
    else:
        row = {k: r for r, k in enumerate(columns)}
        outputs = {s: J[row[step[2]]] for s, step in enumerate(chain.steps) if step[2] in row}
        zero = [row[k] for k in chain.tool_rotation if k in row]
    chain.columns_into(readings, tips, outputs)
    J[zero] = 0.0


def jacobian_along_into(
    chain: Chain, readings: Readings, directions: np.ndarray, tips: np.ndarray, D: np.ndarray
) -> None:
    """Tips (m, 3) and the identification Jacobian along ``directions`` (3, m) into ``D``
    (n_params, m)."""
    chain.columns_into(
        readings, tips, {s: D[step[2]] for s, step in enumerate(chain.steps)}, directions
    )
    D[list(chain.tool_rotation)] = 0.0


def joint_jacobian_into(chain: Chain, readings: Readings, tips: np.ndarray, Jq: np.ndarray) -> None:
    """Tips (m, 3) and dP/dq into ``Jq`` (n_joints, 3, m): a joint reading enters as its step."""
    chain.columns_into(readings, tips, dict(zip(chain.joint_steps, Jq)))
