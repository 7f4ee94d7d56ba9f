"""The probe's approach to a plane (Sect. 4): from a configuration above the plane, the
controller moves the tip toward it along the normal (a resolved-rate line in joint space,
planned on the nominal model) until the actual tip meets the plane.  Shared by the simulator
(random starts) and the touch planner (candidate touches on the nominal model).

:func:`approach_many` runs the approaches of many requests (planes, actual robots of many
simulated trials) in one batch of kinematics passes; each request's numbers are those
:func:`approach` gives it alone, bit for bit (every row's arithmetic is its own)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .kinematics import Robot, forward_kinematics, joint_jacobian

MAX_JOINT_SPEED = 0.01  # rad per mm of approach: slower approaches are too near a singularity
NEWTON_STEPS = 8
NEWTON_TOLERANCE = (
    1e-12  # a row stops once its travel's step is below this fraction of (1 + travel):
)
# Newton's next step would be of its square, below the rounding of the travel
ON_PLANE = 1e-9  # |distance| of an accepted touch from its plane (length unit)
CLOSED_FORM_CONDITION = 1e6  # bound on cond(J J') below which the direction takes the closed form


@dataclass(frozen=True)
class Request:
    """Approaches of the ``actual`` robot from the starts ``q0`` (m, n) to the plane ``normal . x =
    offset`` (unit normal); with ``heights``, only from the starts whose actual tip is that high
    above the plane (the starts as :func:`draw_starts` gives them)."""

    actual: Robot
    normal: np.ndarray
    offset: float
    q0: np.ndarray
    heights: tuple[float, float] | None = None


def approach_direction(nominal: Robot, q0: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Joint-space direction (m, n) moving the nominal tip by -normal per unit length, the
    least-norm one (the pseudo-inverse of the joint Jacobian J); ``normal`` one (3,) or one per
    start (m, 3).  Where J J' (3 x 3) is well conditioned that is J' (J J')^-1 (-normal), the
    small inverse by its adjugate; elsewhere (a planar robot's rank-2 J, near a singularity) the
    SVD's pseudo-inverse."""
    _, Jq = joint_jacobian(nominal, q0)
    target = -np.broadcast_to(normal, (len(q0), 3))
    G = np.einsum("mcj,mdj->mcd", Jq, Jq)
    cross = np.stack(
        [np.cross(G[:, 1], G[:, 2]), np.cross(G[:, 2], G[:, 0]), np.cross(G[:, 0], G[:, 1])], axis=1
    )
    det = np.einsum("mc,mc->m", G[:, 0], cross[:, 0])
    trace = np.einsum("mcc->m", G)
    closed = det * 4 * CLOSED_FORM_CONDITION > trace**3  # cond(G) <= trace^3 / (4 det)
    out = np.empty(Jq.shape[::2])
    y = (
        np.einsum("mkc,mk->mc", cross[closed], target[closed]) / det[closed, None]
    )  # (J J')^-1 (-normal)
    out[closed] = np.einsum("mcj,mc->mj", Jq[closed], y)
    if not closed.all():
        out[~closed] = np.einsum("mjc,mc->mj", np.linalg.pinv(Jq[~closed]), target[~closed])
    return out


def approach(nominal: Robot, actual: Robot, normal, offset: float, q0: np.ndarray):
    """Where the approach from each start ``q0`` (m, n) meets the plane ``normal . x = offset``
    with the ``actual`` robot: (q0, direction, travel s) of the starts that get there within the
    joint limits, moving forward and fast enough, the touch being ``q0 + s * direction``."""
    n = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    return approach_many(nominal, [Request(actual, n, offset, q0)])[0]


class _Rows:
    """The rows of many requests stacked, each request's a contiguous run (kept so by filtering;
    ``owner``: each row's request, ``normals`` and ``offsets`` its plane); ``columns``: the actual
    robots' parameters, one column per distinct robot (P, robots) with ``column_of`` each row's,
    or one vector where all share it (``column_of`` None)."""

    def __init__(
        self,
        requests: Sequence[Request],
        columns: np.ndarray,
        column_of,
        q0: np.ndarray,
        owner: np.ndarray,
        normals: np.ndarray,
        offsets: np.ndarray,
    ):
        self.requests, self.columns, self.column_of, self.q0, self.owner = (
            requests,
            columns,
            column_of,
            q0,
            owner,
        )
        self.normals, self.offsets = normals, offsets
        bounds = np.searchsorted(owner, np.arange(len(requests) + 1))
        self.slices = [slice(a, b) for a, b in zip(bounds, bounds[1:])]

    @classmethod
    def of(cls, requests: Sequence[Request]) -> _Rows:
        actuals: dict[int, tuple[int, Robot]] = {}
        robot_of = np.array(
            [actuals.setdefault(id(r.actual), (len(actuals), r.actual))[0] for r in requests]
        )
        owner = np.repeat(np.arange(len(requests)), [len(r.q0) for r in requests])
        first = requests[0].actual
        structure = (first.convention, first.joint_types, first.parameter_names)
        if any(
            (a.convention, a.joint_types, a.parameter_names) != structure
            for _, a in actuals.values()
        ):
            raise ValueError(
                "one approach batch runs the kinematics of one robot structure: batch its robots "
                "apart"
            )
        columns, column_of = first.parameters, None
        if len(actuals) > 1:
            columns, column_of = (
                np.stack([a.parameters for _, a in actuals.values()], axis=1),
                robot_of[owner],
            )
        return cls(
            requests,
            columns,
            column_of,
            np.concatenate([r.q0 for r in requests]),
            owner,
            np.stack([r.normal for r in requests])[owner],
            np.array([r.offset for r in requests])[owner],
        )

    def keep(self, mask: np.ndarray) -> _Rows:
        column_of = None if self.column_of is None else self.column_of[mask]
        return _Rows(
            self.requests,
            self.columns,
            column_of,
            self.q0[mask],
            self.owner[mask],
            self.normals[mask],
            self.offsets[mask],
        )

    def heights(self, tips: np.ndarray, at=slice(None)) -> np.ndarray:
        """Signed height of each row's tip (of the rows ``at``) above its request's plane."""
        return np.einsum("mc,mc->m", tips, self.normals[at]) - self.offsets[at]

    def actual(self, kinematics, q, at=slice(None)):
        """``kinematics`` of the rows ``at``'s actual robots at ``q``."""
        owner = None if self.column_of is None else self.column_of[at]
        return kinematics(self.requests[0].actual, q, self.columns, owner)

    def split(self, *arrays) -> list[tuple]:
        return [tuple(a[sl] for a in arrays) for sl in self.slices]


def approach_many(
    nominal: Robot, requests: Sequence[Request]
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """:func:`approach` of every request, (q0, direction, travel s) each, in one batch of
    kinematics passes (the actual robots share the nominal one's structure).  Newton's method
    finds each row's travel to its plane, a row stopping once its step is below NEWTON_TOLERANCE."""
    rows, start_tips = _Rows.of(requests), None
    if any(r.heights is not None for r in requests):
        start_tips = rows.actual(forward_kinematics, rows.q0)
        height = rows.heights(start_tips)
        band = np.array(
            [r.heights if r.heights is not None else (-np.inf, np.inf) for r in requests]
        )[rows.owner]
        inside = (height > band[:, 0]) & (height < band[:, 1])
        rows, start_tips = rows.keep(inside), start_tips[inside]
    dq = approach_direction(nominal, rows.q0, rows.normals)
    fast = np.linalg.norm(dq, axis=1) < MAX_JOINT_SPEED
    rows, dq = rows.keep(fast), dq[fast]
    q0 = rows.q0
    s = rows.heights(
        rows.actual(forward_kinematics, q0) if start_tips is None else start_tips[fast]
    )
    moving = np.arange(len(s))
    for _ in range(NEWTON_STEPS):
        tips, Ja = rows.actual(joint_jacobian, q0[moving] + s[moving, None] * dq[moving], moving)
        step = rows.heights(tips, moving) / np.einsum(
            "mc,mcj,mj->m", rows.normals[moving], Ja, dq[moving]
        )
        s[moving] = s[moving] - step
        moving = moving[
            ~(np.abs(step) <= NEWTON_TOLERANCE * (1.0 + np.abs(s[moving])))
        ]  # (NaN keeps moving)
        if not len(moving):
            break
    end = q0 + s[:, None] * dq
    lo, hi = nominal.joint_bounds
    ok = (
        (np.abs(rows.heights(rows.actual(forward_kinematics, end))) < ON_PLANE)
        & (s > 0)
        & np.all((end >= lo) & (end <= hi), axis=1)
    )
    final = rows.keep(ok)
    return final.split(q0[ok], dq[ok], s[ok])


def draw_starts(nominal: Robot, count: int, rng) -> np.ndarray:
    """``count`` random configurations (count, n) uniform within the joint limits: the starts a
    :class:`Request` with ``heights`` then keeps those of at the right height above its plane."""
    lo, hi = nominal.joint_bounds
    return rng.uniform(lo, hi, (count, nominal.n_joints))
