"""Planes and gauges: the plane groups that gauges tie together, their initial fits, and which
group (and shift along its normal) each touch belongs to."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .data import PlaneSet, TouchSet
from .errors import InputError
from .kinematics import Robot, forward_kinematics
from .numerics import common_normal


@dataclass
class PlaneGroup:
    """Planes tied by gauges: one normal, one offset;
    member ``label`` sits ``shift`` further along it."""

    labels: list[str]
    shifts: dict[str, float]
    normal: np.ndarray
    offset: float
    normal_known: bool
    offset_known: bool
    tangents: tuple[np.ndarray, np.ndarray] | None = None


class TouchGroups:
    """The touched plane groups and, per touch, its group and its shift along the group normal."""

    def __init__(self, groups: list[PlaneGroup], touches: TouchSet):
        self.groups = groups
        self.rows_of = touch_rows(touches)
        self.group_of = {label: g for g, grp in enumerate(groups) for label in grp.labels}
        self.touch_group = np.empty(len(touches), dtype=int)
        self.touch_shift = np.empty(len(touches))
        for label, idx in self.rows_of.items():
            self.touch_group[idx] = self.group_of[label]
            self.touch_shift[idx] = groups[self.group_of[label]].shifts[label]
        self.group_rows = [np.flatnonzero(self.touch_group == g) for g in range(len(groups))]
        self.touch_order = np.argsort(np.concatenate(self.group_rows), kind="stable")


def touch_rows(touches: TouchSet) -> dict[str, np.ndarray]:
    """The touch indices (read-only) of each plane label, labels in order of first appearance."""
    return dict(touches.rows_of)


def plane_groups(robot: Robot, planes: PlaneSet, touches: TouchSet, tips=None) -> list[PlaneGroup]:
    """Planes tied by gauges form one group, fitted to the touches' tips with ``robot``; each
    member's shift along the group normal follows the gauges from the first member, a gauge's
    distance counting along its first plane's normal (so antiparallel faces of a block subtract).
    Groups with no touch are left out.  ``tips``: the touches' tips with ``robot``, where known."""
    rows_of = touch_rows(touches)
    for label in rows_of:
        if label not in planes.planes:
            raise InputError(
                f"touches use plane {label!r} that the planes file does not define "
                f"(defined: {', '.join(planes.labels)})",
                file=touches.source,
                field="plane",
            )
    links = {label: [] for label in planes.labels}
    for g in planes.gauges:
        links[g.first].append((g.second, g, 1.0))
        links[g.second].append((g.first, g, -1.0))
    tips = forward_kinematics(robot, touches.readings) if tips is None else tips
    tips_of = {label: tips[rows] for label, rows in rows_of.items()}
    groups, seen = [], set()
    for start in planes.labels:
        if start in seen:
            continue
        members, edges, stack = [], set(), [start]
        while stack:
            label = stack.pop()
            if label in members:
                continue
            members.append(label)
            for other, gauge, _ in links[label]:
                edges.add(id(gauge))
                stack.append(other)
        if len(edges) >= len(members):
            raise InputError(
                f"gauges tie the planes {', '.join(members)} in a loop; give each pair once",
                field="gauges",
            )
        seen.update(members)
        members = [label for label in planes.labels if label in members]
        if set(members) & set(rows_of):
            groups.append(_initial_group(planes, members, links, tips_of))
    return groups


def _initial_group(planes: PlaneSet, members, links, tips_of) -> PlaneGroup:
    """The group of ``members`` with its known normal and offset, or least-squares fits of them
    to the tips ``tips_of[label]`` (m, 3) of its touched members."""
    specs = [planes.planes[label] for label in members]
    known_normals = [s.normal for s in specs if s.normal is not None]
    normal = known_normals[0] if known_normals else None

    def along(label):  # +1/-1: a member's normal relative to the group's (unknown: the group's)
        n = planes.planes[label].normal
        return 1.0 if n is None or normal is None else float(np.sign(n @ normal))

    shifts, stack = {members[0]: 0.0}, [members[0]]
    while stack:
        label = stack.pop()
        for other, gauge, direction in links[label]:
            if other not in shifts:
                shifts[other] = shifts[label] + direction * along(gauge.first) * gauge.distance
                stack.append(other)
    touched = [label for label in members if label in tips_of]
    if normal is None:
        normal = common_normal([tips_of[label] for label in touched])
        if len(touched) > 1:
            a, b = touched[0], touched[1]
            gap = (tips_of[b] @ normal).mean() - (tips_of[a] @ normal).mean()
            if np.sign(gap) != np.sign(shifts[b] - shifts[a]):
                normal = -normal
    known_offsets = [
        (s.label, along(s.label) * s.offset - shifts[s.label])
        for s in specs
        if s.offset is not None
    ]
    if known_offsets:
        offset = known_offsets[0][1]
        for label, value in known_offsets[1:]:
            if abs(value - offset) > 1e-9 * max(1.0, abs(offset)):
                raise InputError(
                    f"known offsets of {known_offsets[0][0]!r} and {label!r} contradict the "
                    "gauge distance between them",
                    field=f"planes.{label}.offset",
                )
    else:
        offset = float(
            np.mean(np.concatenate([tips_of[label] @ normal - shifts[label] for label in touched]))
        )
    return PlaneGroup(
        members,
        shifts,
        normal,
        offset,
        bool(known_normals),
        bool(known_offsets),
        None if known_normals else tangent_basis(normal),
    )


def tangent_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors completing the unit normal ``n`` to an orthonormal frame."""
    helper = np.eye(3)[np.argmin(np.abs(n))]
    t1 = np.cross(n, helper)
    t1 /= np.linalg.norm(t1)
    return t1, np.cross(n, t1)


def tilted_normal(group: PlaneGroup, u, v, sqrt=np.sqrt) -> list:
    """The three components of the unit normal of ``group`` (whose normal is unknown) tilted by
    ``u``, ``v`` along its tangents; ``sqrt`` lets CasADi symbols through."""
    n, (t1, t2) = group.normal, group.tangents
    w = [n[c] + u * t1[c] + v * t2[c] for c in range(3)]
    norm = sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    return [w[c] / norm for c in range(3)]


def fit_planes(
    robot: Robot, planes: PlaneSet, touches: TouchSet, tips=None
) -> dict[str, tuple[np.ndarray, float]]:
    """``{label: (unit normal, offset)}`` of every plane in a touched group: least squares through
    the touches' tips with ``robot`` (``tips``, where known), the planes file's known normals,
    offsets and gauges held."""
    fits = {}
    for grp in plane_groups(robot, planes, touches, tips):
        normal = np.array(
            grp.normal if grp.normal_known else tilted_normal(grp, 0.0, 0.0), dtype=float
        )
        fits.update(
            {label: (normal.copy(), float(grp.offset) + grp.shifts[label]) for label in grp.labels}
        )
    return fits
