"""The kinematics passes the metrics share: tips remembered per (robot, configurations), and the
tips of many robots of one structure (a task's estimates, its trials' actual robots) computed in
one pass, one parameter column per robot.  A configuration's tip is the same bits alone, in any
batch or with its robot's parameters as one column among many (see :mod:`planecal.models.chain`),
so sharing a pass never changes a score."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .chain import Readings
from .data import TouchSet
from .kinematics import Robot, forward_kinematics
from .numerics import fit_plane
from .planes import touch_rows


class Tips:
    """:func:`forward_kinematics` remembered per (robot, configurations) pair of objects, so the
    metrics of one result share one pass per pair: ``tips(robot, q)``; ``prefetch(robot, qs)``
    evaluates several configuration sets of one robot in a single pass.  ``shared``: a memo to
    read first (a trial's actual and nominal robots, shared by every back-end's row);
    :meth:`readings`: a configuration set with its cos and sin, computed once per set for every
    pass over it (the same bits as a pass computing them, :mod:`planecal.models.chain`)."""

    def __init__(self, shared: Tips | None = None):
        self.memo: dict[tuple[int, int], tuple] = {}
        self.values: dict[tuple, tuple] = {}
        self.shared = shared
        self.touch_rows = shared.touch_rows if shared else _memoised(touch_rows)
        self.trig: dict[int, tuple] = shared.trig if shared else {}

    def __call__(self, robot: Robot, q) -> np.ndarray:
        key = (id(robot), id(q))
        for memo in (self.memo, self.shared.memo if self.shared else {}):
            if key in memo:
                return memo[key][0]
        self.prefetch(robot, [q])
        return self.memo[key][0]

    def readings(self, q) -> Readings:
        """``q`` with its cos and sin (computed once per configuration set, held with it)."""
        held = self.trig.get(id(q))
        if held is None:
            readings_of_all([(self, [q])])
            held = self.trig[id(q)]
        return held[0]

    def carry(self, *readings: Readings) -> None:
        """Readings whose trig is computed already (a touch set's): :meth:`readings` of their q."""
        for r in readings:
            self.trig.setdefault(id(r.q), (r, r.q))

    def prefetch(self, robot: Robot, qs) -> None:
        prefetch_many([(self, robot, qs)])

    def missing(self, robot: Robot, qs) -> list:
        """The configuration sets of ``qs`` whose tips with ``robot`` are not remembered here."""
        return [q for q in qs if (id(robot), id(q)) not in self.memo]

    def put(self, robot: Robot, q, tips: np.ndarray) -> None:
        self.memo[(id(robot), id(q))] = (tips, robot, q)  # the objects held: their ids stay theirs

    def once(self, objects: tuple, compute):
        """``compute()`` remembered here per tuple of objects (a metric's value from them)."""
        key = tuple(map(id, objects))
        if key not in self.values:
            self.values[key] = (compute(), objects)
        return self.values[key][0]


def structure_of(robot: Robot) -> tuple:
    """What robots must share to run in one pass of the chain (their parameters may differ; a
    compliant robot's pass takes the first robot's gravity torques, which depend on its masses
    and geometry, so a compliant robot shares a pass with no other)."""
    own = None if robot.compliance is None else id(robot)
    return robot.convention, robot.joint_types, tuple(robot.parameter_names), own


def parameter_columns(vectors: Sequence[np.ndarray], counts: Sequence[int]):
    """The parameters of robots of one structure for one pass of the chain, and each
    configuration's column, ``counts[r]`` configurations of robot r's in a row: one column per
    robot (P, R) with the owners, or for one robot its vector and None (the chain's faster path)."""
    if len(vectors) == 1:
        return vectors[0], None
    return np.stack(vectors, axis=1), np.repeat(
        np.arange(len(vectors)), np.asarray(counts, dtype=int)
    )


def prefetch_many(entries: Sequence[tuple[Tips, Robot, Sequence]]) -> None:
    """:meth:`Tips.prefetch` of every (memo, robot, configuration sets): the robots of one
    structure in one pass over all their missing configuration sets."""
    groups: dict[tuple, list[tuple[Tips, Robot, list]]] = {}
    for memo, robot, qs in entries:
        qs = memo.missing(robot, qs)
        if qs:
            groups.setdefault(structure_of(robot), []).append((memo, robot, qs))
    for group in groups.values():
        sizes = [[len(np.atleast_2d(q)) for q in qs] for _, _, qs in group]
        params, owner = parameter_columns(
            [robot.parameters for _, robot, _ in group], [sum(s) for s in sizes]
        )
        readings = Readings.joined([memo.readings(q) for memo, _, qs in group for q in qs])
        tips = forward_kinematics(group[0][1], readings, params, owner)
        parts = iter(np.split(tips, np.cumsum([n for s in sizes for n in s])[:-1]))
        for memo, robot, qs in group:
            for q in qs:
                memo.put(robot, q, next(parts))


def readings_of_all(entries: Sequence[tuple[Tips, Sequence]]) -> None:
    """:meth:`Tips.readings` of every (memo, configuration sets), the cos and sin of all the sets
    not yet held computed in one call (:meth:`~planecal.models.chain.Readings.many`)."""
    pending = {
        (id(memo.trig), id(q)): (memo, q)
        for memo, qs in entries
        for q in qs
        if id(q) not in memo.trig
    }
    arrays = [np.atleast_2d(np.asarray(q, dtype=float)) for _, q in pending.values()]
    for (memo, q), readings in zip(pending.values(), Readings.many(arrays)):
        memo.trig[id(q)] = (readings, q)


def _memoised(fn):
    """``fn(obj)`` remembered per object (held, so its id stays its own)."""
    memo = {}

    def call(obj):
        if id(obj) not in memo:
            memo[id(obj)] = (fn(obj), obj)
        return memo[id(obj)][0]

    return call


def plane_deviations(robot: Robot, touches: TouchSet, planes=None, tips=None) -> np.ndarray:
    """Signed distance of each touch's predicted tip from its plane: the given ``{label: (normal,
    offset)}`` or, where a plane is not given, the best-fit plane through that plane's touches.
    ``tips``: the touches' tips with ``robot`` (an array), or a :class:`Tips` (which remembers the
    deviations from given planes), where known."""
    if isinstance(tips, Tips) and planes is not None:
        return tips.once(
            (plane_deviations, robot, touches, planes),
            lambda: _deviations(robot, touches, planes, tips),
        )
    return _deviations(robot, touches, planes, tips)


def _deviations(robot: Robot, touches: TouchSet, planes, tips) -> np.ndarray:
    rows_of = tips.touch_rows(touches) if isinstance(tips, Tips) else touch_rows(touches)
    if tips is None:
        tips = forward_kinematics(robot, touches.readings)  # the touches' own trig, computed once
    elif callable(tips):
        tips = tips(robot, touches.q)
    out = np.empty(len(touches))
    for label, rows in rows_of.items():
        normal, offset = (
            planes[label] if planes is not None and label in planes else fit_plane(tips[rows])
        )
        out[rows] = tips[rows] @ normal - offset
    return out
