"""The formulations of DESIGN §3, one class each: which touches make a residual, the residual
(numpy or CasADi), its analytic Jacobian, and its homogeneity degree along uniform length scaling.

A formulation is built once per problem from the touches and their plane groups; the
:class:`~planecal.models.problem.Problem` owns the unknowns and hands itself to
:meth:`Formulation.jacobian` for their layout.  A new formulation is a new subclass listed in
:data:`FORMULATIONS`.
"""

from __future__ import annotations

import copy
from types import SimpleNamespace
from typing import ClassVar

import numpy as np

from .data import TouchSet
from .errors import InputError
from .kinematics import Robot, forward_kinematics, tip_jacobian
from .noise import NoiseModel, theta_columns
from .planes import TouchGroups

NUMPY_XP = SimpleNamespace(
    rows=lambda A, i: A[i],
    stack=lambda rows: np.stack(rows),
    sum_rows=lambda A: A.sum(axis=0),
    concat=lambda parts: np.concatenate([np.ravel(np.transpose(p)) for p in parts]),
    sqrt=np.sqrt,
    weigh=lambda r, w: r * w,
)


def casadi_xp():
    """The array operations :meth:`Formulation.residual_from_tips` needs, for CasADi matrices."""
    import casadi as ca

    return SimpleNamespace(
        rows=lambda A, i: A[i, :],
        stack=lambda rows: ca.vertcat(*rows),
        sum_rows=ca.sum1,
        concat=lambda parts: ca.vertcat(*[ca.vec(p) for p in parts]),
        sqrt=ca.sqrt,
        weigh=lambda r, w: r * ca.DM(w),
    )


def _cross(u, v, xp):
    """Cross product of (3, K) stacks of column vectors."""
    r = xp.rows
    return xp.stack(
        [
            r(u, 1) * r(v, 2) - r(u, 2) * r(v, 1),
            r(u, 2) * r(v, 0) - r(u, 0) * r(v, 2),
            r(u, 0) * r(v, 1) - r(u, 1) * r(v, 0),
        ]
    )


def _cross_jac(u, dv):
    """u x dv for u (K, 3) and dv (K, 3, k): the derivative of u x v along each column of dv."""
    return np.cross(u[:, :, None], dv, axisa=1, axisb=1, axisc=1)


def contract_along(J, N) -> np.ndarray:
    """N_t . dP_t/dp (n_params, m) of the tip Jacobian J (m, 3, n_params) for per-touch directions
    N (m, 3), computed in the (params, 3, m) layout tip_jacobian builds J in (J itself is its
    transposed view)."""
    Jn = J.transpose(2, 1, 0)
    along = Jn[:, 0] * N[:, 0]
    along += Jn[:, 1] * N[:, 1]
    along += Jn[:, 2] * N[:, 2]
    return along


def _jacobian_along(problem, J, N):
    """d(N_t . P_t)/dx for per-touch directions N (m, 3): (n_params, m)."""
    return contract_along(J, N)[problem.free_index] * problem.param_scale[:, None]


class Formulation:
    """Residuals of one formulation for given touches on given plane groups."""

    name: ClassVar[str]
    degree: ClassVar[int]  # r(s x_lengths) = s^degree r(x): the residual's homogeneity in length
    estimates_planes: ClassVar[bool] = False  # whether plane normals / offsets are unknowns
    uses_plane_poses: ClassVar[bool] = (
        True  # whether the planes file's normals, offsets and gauges enter
    )
    per_touch: ClassVar[bool] = False  # one residual per touch (touch_residual, touch_jacobian)
    whitened: ClassVar[bool] = (
        False  # residuals divided by their own standard deviation (unit variance)
    )

    def __init__(
        self, robot: Robot, touches: TouchSet, layout: TouchGroups, noise: NoiseModel | None = None
    ):
        self.layout = layout

    @property
    def n_residuals(self) -> int:
        raise NotImplementedError

    def residual_from_tips(self, P, normals, offsets, xp=NUMPY_XP):
        """Residuals from tip positions P (3, m) and plane state; generic over numpy and CasADi."""
        raise NotImplementedError

    def jacobian(self, problem, x, tips, J, normals) -> np.ndarray:
        """d r / d x (N, n_unknowns) at ``x`` given the
        tips (m, 3) and tip Jacobian (m, 3, n_params)."""
        raise NotImplementedError

    def symmetries(self, problem, r) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """Symmetry directions besides length scaling, as (name, v, J v) triples."""
        return []

    def touches_read(self) -> np.ndarray:
        """(N, k) the touches whose tips each residual reads (of a formulation whose residuals are
        elementwise in the tips: each row computed from its own touches' columns alone)."""
        raise NotImplementedError


class AlignedDifference(Formulation):
    """Eq. 7: along a known normal, the difference of consecutive touches of a plane (the offset
    cancels), and of the j-th touches of planes a gauge ties."""

    name, degree = "aligned-difference", 1

    def __init__(self, robot, touches, layout, noise=None):
        super().__init__(robot, touches, layout)
        first, second = [], []
        for grp in layout.groups:
            if not grp.normal_known:
                raise InputError(
                    "aligned-difference needs every plane's normal; add one or use point-to-plane",
                    field=f"planes.{grp.labels[0]}.normal",
                )
            members = [layout.rows_of[label] for label in grp.labels if label in layout.rows_of]
            for idx in members:  # consecutive touches of one plane (eq. 7)
                first.append(idx[:-1])
                second.append(idx[1:])
            for idx in members[1:]:  # across a gauge: the j-th touch of each tied plane
                k = min(len(idx), len(members[0]))
                first.append(members[0][:k])
                second.append(idx[:k])
        self.pair_first, self.pair_second = np.concatenate(first), np.concatenate(second)
        self.pair_normals = np.array(
            [layout.groups[g].normal for g in layout.touch_group[self.pair_second]]
        ).T
        self.pair_target = (
            layout.touch_shift[self.pair_second] - layout.touch_shift[self.pair_first]
        )

    @property
    def n_residuals(self) -> int:
        return len(self.pair_first)

    def touches_read(self) -> np.ndarray:
        return np.column_stack([self.pair_first, self.pair_second])

    def residual_from_tips(self, P, normals, offsets, xp=NUMPY_XP):
        return xp.concat(
            [
                xp.sum_rows(self.pair_normals * (P[:, self.pair_second] - P[:, self.pair_first]))
                - self.pair_target[None, :]
            ]
        )

    def jacobian(self, problem, x, tips, J, normals):
        along = _jacobian_along(problem, J, np.array(normals, dtype=float)[self.layout.touch_group])
        return (along[:, self.pair_second] - along[:, self.pair_first]).T


class NormalConsistency(Formulation):
    """Eqs. 3-6: the normals of consecutive touch triples of a plane are parallel (no plane pose
    needed), each residual triple weighted by one over the normals' sizes at the start."""

    name, degree, uses_plane_poses = "normal-consistency", 4, False

    def __init__(self, robot, touches, layout, noise=None):
        super().__init__(robot, touches, layout)
        quads = []
        for idx in layout.rows_of.values():
            quads += [idx[j : j + 4] for j in range(len(idx) - 3)]
        if not quads:
            raise InputError(
                "normal-consistency needs at least 4 touches on one plane", field="plane"
            )
        self.quads = np.array(quads)
        z1, z2 = self._normals_of_quads(forward_kinematics(robot, touches.readings).T, NUMPY_XP)
        size = np.linalg.norm(z1, axis=0) * np.linalg.norm(z2, axis=0)
        degenerate = size <= 1e-12 * max(float(size.max()), 1e-300)
        if degenerate.any():
            lines = touches.lines[self.quads[degenerate][0]] if touches.lines is not None else None
            raise InputError(
                "three consecutive touches of a plane are collinear or repeated, so they define "
                "no normal for normal-consistency"
                + (f" (lines {', '.join(map(str, lines))})" if lines is not None else "")
                + ": remove the repeated reading or use point-to-plane",
                file=touches.source,
                field="plane",
            )
        self.quad_weight = 1.0 / size

    @property
    def n_residuals(self) -> int:
        return 3 * len(self.quads)

    def _normals_of_quads(self, P, xp):
        a, b, c, d = (self.quads[:, j] for j in range(4))
        z1 = _cross(P[:, c] - P[:, b], P[:, b] - P[:, a], xp)
        z2 = _cross(P[:, d] - P[:, c], P[:, c] - P[:, b], xp)
        return z1, z2

    def residual_from_tips(self, P, normals, offsets, xp=NUMPY_XP):
        z1, z2 = self._normals_of_quads(P, xp)
        return xp.concat([_cross(z2, z1, xp) * np.tile(self.quad_weight, (3, 1))])

    def jacobian(self, problem, x, tips, J, normals):
        Jx = J[:, :, problem.free_index] * problem.param_scale
        a, b, c, d = (self.quads[:, j] for j in range(4))
        u1, v1, u2 = tips[c] - tips[b], tips[b] - tips[a], tips[d] - tips[c]
        du1, dv1, du2 = Jx[c] - Jx[b], Jx[b] - Jx[a], Jx[d] - Jx[c]
        z1, z2 = np.cross(u1, v1), np.cross(u2, u1)
        dz1 = _cross_jac(u1, dv1) - _cross_jac(v1, du1)
        dz2 = _cross_jac(u2, du1) - _cross_jac(u1, du2)
        dr = (_cross_jac(z2, dz1) - _cross_jac(z1, dz2)) * self.quad_weight[:, None, None]
        return dr.reshape(
            3 * len(self.quads), Jx.shape[2]
        )  # explicit rows: also with no free parameter

    def symmetries(self, problem, r):
        """No plane pose anchors the base's rotation about z (theta1): J v = e_z x r per triple."""
        if "theta1" not in problem.free_names:
            return []
        v = np.zeros(problem.n_unknowns)
        k = problem.free_names.index("theta1")
        v[k] = 1.0 / problem.param_scale[k]
        return [
            (
                "base rotation about z (theta1)",
                v,
                np.cross(np.array([0.0, 0.0, 1.0]), r.reshape(-1, 3)).ravel(),
            )
        ]


class PointToPlane(Formulation):
    """The signed distance of each touch's tip from its plane, whose unknown normal and offset
    are unknowns of the problem."""

    name, degree, estimates_planes, per_touch = "point-to-plane", 1, True, True

    @property
    def n_residuals(self) -> int:
        return len(self.layout.touch_group)

    def touches_read(self) -> np.ndarray:
        return np.arange(len(self.layout.touch_group))[:, None]  # the residuals are in touch order

    def residual_from_tips(self, P, normals, offsets, xp=NUMPY_XP):
        rows = []
        for g, idx in enumerate(self.layout.group_rows):
            n, Pg = normals[g], P[:, idx]
            rows.append(
                n[0] * Pg[0:1, :]
                + n[1] * Pg[1:2, :]
                + n[2] * Pg[2:3, :]
                - (offsets[g] + self.layout.touch_shift[idx][None, :])
            )
        stacked = xp.concat(rows)  # group by group: put back in touch order
        order = self.layout.touch_order
        return stacked[order if xp is NUMPY_XP else order.tolist()]

    def jacobian(self, problem, x, tips, J, normals):
        every = slice(None)
        return self.touch_jacobian(
            problem,
            x,
            every,
            tips,
            contract_along(J, self.touch_directions(every, normals)),
            normals,
        )

    def touch_directions(self, index, normals) -> np.ndarray:
        """The direction each of the touches ``index`` reads its tip along (m, 3): its plane's
        normal (``take`` gathers the rows faster than indexing does)."""
        return np.take(np.array(normals, dtype=float), self.layout.touch_group[index], axis=0)

    def touch_residual(self, index, tips, normals, offsets) -> np.ndarray:
        """The residuals of the touches ``index`` (one per touch, in touch order) from their tips
        (m, 3); the same arithmetic as :meth:`residual_from_tips`, so the same numbers."""
        n, group = self.touch_directions(index, normals), self.layout.touch_group[index]
        return (
            n[:, 0] * tips[:, 0]
            + n[:, 1] * tips[:, 1]
            + n[:, 2] * tips[:, 2]
            - (np.asarray(offsets, dtype=float)[group] + self.layout.touch_shift[index])
        )

    def touch_jacobian(self, problem, x, index, tips, along, normals) -> np.ndarray:
        """The Jacobian rows of the touches ``index`` given their tips (m, 3) and tip Jacobian
        along their :meth:`touch_directions` (n_params, m), as the transposed view of an
        (n_unknowns, m) array (each unknown's column contiguous, as the factor's column-major
        blocks take them)."""
        group = self.layout.touch_group[index]
        jac = np.zeros((problem.n_unknowns, len(group)))
        np.multiply(
            along[problem.free_index], problem.param_scale[:, None], out=jac[: problem.n_params]
        )
        jac = jac.T
        for g, grp in enumerate(self.layout.groups):
            rows = np.flatnonzero(group == g)
            if g in problem.normal_slot:
                k = problem.n_params + problem.normal_slot[g]
                t1, t2 = grp.tangents
                u, v = x[k] / problem.reach, x[k + 1] / problem.reach
                w = grp.normal + u * t1 + v * t2
                n = w / np.linalg.norm(w)
                for j, t in enumerate((t1, t2)):
                    dn = (t - n * (n @ t)) / np.linalg.norm(w)
                    jac[rows, k + j] = tips[rows] @ dn / problem.reach
            if g in problem.offset_slot:
                jac[rows, problem.n_params + problem.offset_slot[g]] = -1.0
        return jac


class WeightedPointToPlane(PointToPlane):
    """Point-to-plane weighted by the noise model (generalised least squares): each signed
    distance divided by its standard deviation (:mod:`.noise`), so the fit is the maximum-
    likelihood one under Gaussian noise of that variance.  The weights are constants of the
    problem, evaluated on the robot and plane normals it is built at (the nominal model and the
    initial fits); :meth:`reweighted` evaluates them at an estimate, which the back-ends' shared
    solve does until they settle (:func:`planecal.solvers.base.settle_weights`)."""

    name = "weighted-point-to-plane"
    whitened = True

    def __init__(self, robot, touches, layout, noise=None):
        super().__init__(robot, touches, layout)
        if noise is None:
            raise InputError(
                "weighted-point-to-plane needs a noise model (encoder noise, probe step, "
                "repeatability), given or estimated from an unweighted fit",
                field="noise",
            )
        self.noise, self._readings, self._thetas = noise, touches.readings, theta_columns(robot)
        _, Jq = tip_jacobian(robot, self._readings, columns=self._thetas)
        self.sigma = self.sigma_at(Jq, [grp.normal for grp in layout.groups])

    def sigma_at(self, Jq, normals) -> np.ndarray:
        """Standard deviation of each touch's signed distance, from the joint Jacobian (m, 3, n):
        the theta columns of the tip Jacobian of the robot, and the plane normals (per group) at
        which it is evaluated."""
        per_touch = np.array(normals, dtype=float)[self.layout.touch_group]
        return np.sqrt(self.noise.variance(Jq, per_touch))

    def reweighted(self, robot: Robot, params, normals) -> tuple[WeightedPointToPlane, float]:
        """A copy weighted at the robot ``params`` and per-group ``normals``, and the largest
        relative change of a standard deviation."""
        _, Jq = tip_jacobian(robot, self._readings, params, columns=self._thetas)
        other = copy.copy(self)
        other.sigma = self.sigma_at(Jq, normals)
        return other, float(np.max(np.abs(other.sigma / self.sigma - 1.0)))

    def residual_from_tips(self, P, normals, offsets, xp=NUMPY_XP):
        return xp.weigh(super().residual_from_tips(P, normals, offsets, xp), 1.0 / self.sigma)

    # the Jacobian (point-to-plane's is its touch_jacobian over every touch) and the chunked factor
    # both come from the per-touch rows, weighted here once
    def touch_residual(self, index, tips, normals, offsets) -> np.ndarray:
        return super().touch_residual(index, tips, normals, offsets) / self.sigma[index]

    def touch_jacobian(self, problem, x, index, tips, along, normals) -> np.ndarray:
        return (
            super().touch_jacobian(problem, x, index, tips, along, normals)
            / self.sigma[index, None]
        )


FORMULATIONS: dict[str, type[Formulation]] = {
    cls.name: cls
    for cls in (AlignedDifference, NormalConsistency, PointToPlane, WeightedPointToPlane)
}


def formulation_class(name: str) -> type[Formulation]:
    """The formulation called ``name``, or an InputError listing them."""
    if not isinstance(name, str) or name not in FORMULATIONS:
        raise InputError(
            f"unknown formulation {name!r} (choose from {', '.join(FORMULATIONS)})",
            field="formulation",
        )
    return FORMULATIONS[name]
