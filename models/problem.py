"""The common problem spec every solver back-end consumes (DESIGN §3, §6).

A :class:`Problem` stacks the unknowns ``x`` = [free link-parameter errors, plane parameters],
each scaled so one unit is about one length unit of tip motion (angles are multiplied by the
robot's reach).  It yields residuals ``r(x)`` and their analytic Jacobian for one of three
formulations, the diagonal regulariser ``Lambda`` of the paper's eq. 8, optional box bounds,
and maps a solution back to a robot and planes.  Every back-end minimises the same objective
``0.5 |r(x)|^2 + 0.5 x' Lambda x`` from ``x = 0`` (the nominal robot, fitted planes).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from .data import PlaneSet, TouchSet
from .errors import InputError
from .kinematics import Robot, forward_kinematics, tip_jacobian

FORMULATIONS = ("aligned-difference", "normal-consistency", "point-to-plane")
HOMOGENEITY_DEGREE = {"aligned-difference": 1, "normal-consistency": 4, "point-to-plane": 1}
NUMPY_XP = SimpleNamespace(
    rows=lambda A, i: A[i], stack=lambda rows: np.stack(rows), sum_rows=lambda A: A.sum(axis=0),
    concat=lambda parts: np.concatenate([np.ravel(np.transpose(p)) for p in parts]), sqrt=np.sqrt)


def casadi_xp():
    """The array operations :meth:`Problem.residual_from_tips` needs, for CasADi matrices."""
    import casadi as ca

    return SimpleNamespace(rows=lambda A, i: A[i, :], stack=lambda rows: ca.vertcat(*rows),
                           sum_rows=ca.sum1, concat=lambda parts: ca.vertcat(*[ca.vec(p) for p in parts]),
                           sqrt=ca.sqrt)


def _cross(u, v, xp):
    """Cross product of (3, K) stacks of column vectors."""
    r = xp.rows
    return xp.stack([r(u, 1) * r(v, 2) - r(u, 2) * r(v, 1), r(u, 2) * r(v, 0) - r(u, 0) * r(v, 2),
                     r(u, 0) * r(v, 1) - r(u, 1) * r(v, 0)])


def _cross_jac(u, dv):
    """u x dv for u (K, 3) and dv (K, 3, k): the derivative of u x v along each column of dv."""
    return np.cross(u[:, :, None], dv, axisa=1, axisb=1, axisc=1)


def _tangent_basis(n):
    helper = np.eye(3)[np.argmin(np.abs(n))]
    t1 = np.cross(n, helper)
    t1 /= np.linalg.norm(t1)
    return t1, np.cross(n, t1)


@dataclass
class PlaneGroup:
    """Planes tied by gauges: one normal, one offset; member ``label`` sits ``shift`` further along it."""

    labels: list[str]
    shifts: dict[str, float]
    normal: np.ndarray
    offset: float
    normal_known: bool
    offset_known: bool
    tangents: tuple[np.ndarray, np.ndarray] | None = None


class Problem:
    """Plane-constraint identification problem; build it with :func:`build_problem`."""

    def __init__(self, robot: Robot, planes: PlaneSet, touches: TouchSet, formulation: str,
                 free_names: list[str], ridge, bounds, groups: list[PlaneGroup] | None = None):
        if formulation not in FORMULATIONS:
            raise InputError(f"unknown formulation {formulation!r} (choose from {', '.join(FORMULATIONS)})",
                             field="formulation")
        self.robot, self.planes, self.touches, self.formulation = robot, planes, touches, formulation
        self.parameter_names = robot.parameter_names
        unknown = [n for n in free_names if n not in self.parameter_names]
        if unknown:
            raise InputError(f"unknown parameter(s) {', '.join(unknown)} (the robot has "
                             f"{', '.join(self.parameter_names)})", field="free")
        self.free_index = np.array([self.parameter_names.index(n) for n in free_names], dtype=int)
        self.free_names = list(free_names)
        self.p0 = robot.parameters
        self._last_residual = None
        self.reach = robot.reach
        self.param_scale = np.where(robot.is_length, 1.0, 1.0 / self.reach)[self.free_index]
        labels = touches.labels
        _, first = np.unique(labels, return_index=True)
        self.rows_of = {str(labels[i]): np.flatnonzero(labels == labels[i]) for i in sorted(first)}
        self._check_labels()
        self.groups = self._plane_groups() if groups is None else groups  # independent of the free set
        self.group_of = {label: g for g, grp in enumerate(self.groups) for label in grp.labels}
        self._build_rows()
        self._layout_planes()
        self.scale = np.concatenate([self.param_scale, self.plane_scale])
        self.ridge = self._per_unknown(ridge, "ridge", default=0.0, allow_planes=False)
        if not np.all(np.isfinite(self.ridge) & (self.ridge >= 0)):
            raise InputError("the ridge (Lambda) must be finite and non-negative", field="ridge")
        lo = self._per_unknown(bounds and {k: v[0] for k, v in bounds.items()}, "bounds", -np.inf)
        hi = self._per_unknown(bounds and {k: v[1] for k, v in bounds.items()}, "bounds", np.inf)
        if np.isnan(lo).any() or np.isnan(hi).any():
            raise InputError("bounds must be numbers (use -inf / inf for no bound)", field="bounds")
        empty = [name for name, a, b in zip(self.unknown_names, lo, hi) if a > b]
        if empty:
            raise InputError(f"lower bound above upper bound for {', '.join(empty)}", field="bounds")
        self.lower, self.upper = (lo / self.scale, hi / self.scale) if bounds else (None, None)

    # -- structure ------------------------------------------------------------------------------
    def _check_labels(self):
        for label in self.rows_of:
            if label not in self.planes.planes:
                raise InputError(f"touches use plane {label!r} that the planes file does not define "
                                 f"(defined: {', '.join(self.planes.labels)})", file=self.touches.source,
                                 field="plane")

    def _plane_groups(self) -> list[PlaneGroup]:
        """Planes tied by gauges form one group; each member's shift along the group normal
        follows the gauges from the first member, a gauge's distance counting along its first
        plane's normal (so antiparallel faces of a block subtract)."""
        links = {label: [] for label in self.planes.labels}
        for g in self.planes.gauges:
            links[g.first].append((g.second, g, 1.0))
            links[g.second].append((g.first, g, -1.0))
        tips = forward_kinematics(self.robot, self.touches.q)
        groups, seen = [], set()
        for start in self.planes.labels:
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
                raise InputError(f"gauges tie the planes {', '.join(members)} in a loop; give each pair once",
                                 field="gauges")
            seen.update(members)
            members = [label for label in self.planes.labels if label in members]
            if set(members) & set(self.rows_of):
                groups.append(self._initial_group(members, links, tips))
        return groups

    def _initial_group(self, members, links, tips) -> PlaneGroup:
        specs = [self.planes.planes[label] for label in members]
        known_normals = [s.normal for s in specs if s.normal is not None]
        normal = known_normals[0] if known_normals else None

        def along(label):  # +1/-1: a member's normal relative to the group's (unknown: the group's)
            n = self.planes.planes[label].normal
            return 1.0 if n is None or normal is None else float(np.sign(n @ normal))

        shifts, stack = {members[0]: 0.0}, [members[0]]
        while stack:
            label = stack.pop()
            for other, gauge, direction in links[label]:
                if other not in shifts:
                    shifts[other] = shifts[label] + direction * along(gauge.first) * gauge.distance
                    stack.append(other)
        touched = [label for label in members if label in self.rows_of]
        if normal is None:
            centred = np.vstack([tips[self.rows_of[label]] - tips[self.rows_of[label]].mean(0) for label in touched])
            normal = np.linalg.svd(centred, full_matrices=False)[2][-1]
            if len(touched) > 1:
                a, b = touched[0], touched[1]
                gap = (tips[self.rows_of[b]] @ normal).mean() - (tips[self.rows_of[a]] @ normal).mean()
                if np.sign(gap) != np.sign(shifts[b] - shifts[a]):
                    normal = -normal
        known_offsets = [(s.label, along(s.label) * s.offset - shifts[s.label]) for s in specs if s.offset is not None]
        if known_offsets:
            offset = known_offsets[0][1]
            for label, value in known_offsets[1:]:
                if abs(value - offset) > 1e-9 * max(1.0, abs(offset)):
                    raise InputError(f"known offsets of {known_offsets[0][0]!r} and {label!r} contradict the "
                                     "gauge distance between them", field=f"planes.{label}.offset")
        else:
            offset = float(np.mean(np.concatenate([tips[self.rows_of[label]] @ normal - shifts[label]
                                                   for label in touched])))
        return PlaneGroup(members, shifts, normal, offset, bool(known_normals), bool(known_offsets),
                          None if known_normals else _tangent_basis(normal))

    def _build_rows(self):
        labels = self.touches.labels
        if self.formulation == "aligned-difference":
            first, second = [], []
            for g, grp in enumerate(self.groups):
                if not grp.normal_known:
                    raise InputError("aligned-difference needs every plane's normal; add one or use "
                                     "point-to-plane", field=f"planes.{grp.labels[0]}.normal")
                members = [self.rows_of[label] for label in grp.labels if label in self.rows_of]
                for idx in members:  # consecutive touches of one plane (eq. 7)
                    first.append(idx[:-1])
                    second.append(idx[1:])
                for idx in members[1:]:  # across a gauge: the j-th touch of each tied plane
                    k = min(len(idx), len(members[0]))
                    first.append(members[0][:k])
                    second.append(idx[:k])
            self.pair_first, self.pair_second = np.concatenate(first), np.concatenate(second)
        elif self.formulation == "normal-consistency":
            quads = []
            for idx in self.rows_of.values():
                quads += [idx[j:j + 4] for j in range(len(idx) - 3)]
            if not quads:
                raise InputError("normal-consistency needs at least 4 touches on one plane", field="plane")
            self.quads = np.array(quads)
            z1, z2 = self._normals_of_quads(forward_kinematics(self.robot, self.touches.q).T, NUMPY_XP)
            size = np.linalg.norm(z1, axis=0) * np.linalg.norm(z2, axis=0)
            degenerate = size <= 1e-12 * max(float(size.max()), 1e-300)
            if degenerate.any():
                lines = self.touches.lines[self.quads[degenerate][0]] if self.touches.lines is not None else None
                raise InputError("three consecutive touches of a plane are collinear or repeated, so they define "
                                 "no normal for normal-consistency" + (f" (lines {', '.join(map(str, lines))})"
                                                                        if lines is not None else "")
                                 + ": remove the repeated reading or use point-to-plane",
                                 file=self.touches.source, field="plane")
            self.quad_weight = 1.0 / size
        self.touch_group = np.empty(len(labels), dtype=int)
        self.touch_shift = np.empty(len(labels))
        for label, idx in self.rows_of.items():
            self.touch_group[idx] = self.group_of[label]
            self.touch_shift[idx] = self.groups[self.group_of[label]].shifts[label]
        self.group_rows = [np.flatnonzero(self.touch_group == g) for g in range(len(self.groups))]
        self.touch_order = np.argsort(np.concatenate(self.group_rows), kind="stable")
        if self.formulation == "aligned-difference":
            self.pair_normals = np.array([self.groups[g].normal for g in self.touch_group[self.pair_second]]).T
            self.pair_target = self.touch_shift[self.pair_second] - self.touch_shift[self.pair_first]

    def _layout_planes(self):
        """Plane unknowns: two tangent-tilt coordinates per unknown normal, one per unknown offset."""
        names, scale, self.normal_slot, self.offset_slot = [], [], {}, {}
        if self.formulation == "point-to-plane":
            for g, grp in enumerate(self.groups):
                tag = "+".join(grp.labels)
                if not grp.normal_known:
                    self.normal_slot[g] = len(names)
                    names += [f"tilt1_{tag}", f"tilt2_{tag}"]
                    scale += [1.0 / self.reach] * 2
                if not grp.offset_known:
                    self.offset_slot[g] = len(names)
                    names.append(f"offset_{tag}")
                    scale.append(1.0)
        self.plane_names, self.plane_scale = names, np.array(scale)
        self.unknown_names = self.free_names + names

    def _per_unknown(self, value, what, default, allow_planes=True) -> np.ndarray:
        out = np.full(self.n_unknowns, float(default))
        if value is None:
            return out
        if np.isscalar(value):
            out[:len(self.free_names)] = float(value)
            return out
        for name, v in value.items():
            allowed = self.unknown_names if allow_planes else self.free_names
            if name not in allowed:
                raise InputError(f"{name!r} is not a free unknown (free: {', '.join(allowed)})", field=what)
            out[self.unknown_names.index(name)] = float(v)
        return out

    # -- sizes and maps -------------------------------------------------------------------------
    @property
    def n_unknowns(self) -> int:
        return len(self.free_names) + len(self.plane_names)

    @property
    def n_params(self) -> int:
        return len(self.free_names)

    @property
    def n_residuals(self) -> int:
        return {"aligned-difference": lambda: len(self.pair_first),
                "normal-consistency": lambda: 3 * len(self.quads),
                "point-to-plane": lambda: len(self.touches)}[self.formulation]()

    @property
    def has_unknown_planes(self) -> bool:
        return bool(self.plane_names)

    @property
    def x0(self) -> np.ndarray:
        return np.zeros(self.n_unknowns)

    def parameters_at(self, x) -> np.ndarray:
        p = self.p0.copy()
        p[self.free_index] += self.param_scale * np.asarray(x)[:self.n_params]
        return p

    def robot_at(self, x) -> Robot:
        return self.robot.with_parameters(self.parameters_at(x))

    def parameter_errors(self, x) -> dict[str, float]:
        """Identified error of every robot parameter (zero where held at nominal)."""
        return dict(zip(self.parameter_names, self.parameters_at(x) - self.p0))

    def plane_state(self, x_planes, xp=NUMPY_XP):
        """Per plane group, its unit normal (3, G) and offset (G,) for the plane unknowns given."""
        normals, offsets = [], []
        for g, grp in enumerate(self.groups):
            n = grp.normal
            if g in self.normal_slot:
                k = self.normal_slot[g]
                t1, t2 = grp.tangents
                u, v = x_planes[k] / self.reach, x_planes[k + 1] / self.reach
                w = [n[c] + u * t1[c] + v * t2[c] for c in range(3)]
                norm = xp.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
                n = [w[c] / norm for c in range(3)]
            else:
                n = [float(c) for c in n]
            normals.append(n)
            offsets.append(grp.offset + x_planes[self.offset_slot[g]] if g in self.offset_slot else grp.offset)
        return normals, offsets

    def planes_at(self, x) -> dict[str, tuple[np.ndarray, float]]:
        """Each touched plane's (unit normal, offset) at ``x`` (point-to-plane estimates them;
        the other formulations keep the initial fit)."""
        normals, offsets = self.plane_state(np.asarray(x)[self.n_params:])
        return {label: (np.array(normals[g], dtype=float), float(offsets[g]) + grp.shifts[label])
                for g, grp in enumerate(self.groups) for label in grp.labels}

    def length_direction(self, x=None) -> np.ndarray:
        """The uniform length-scaling direction in x-space (every length and unknown offset grows
        in proportion); the residual is homogeneous along it unless a gauge or known offset
        sets the scale."""
        x = self.x0 if x is None else np.asarray(x)
        p = self.parameters_at(x)
        ell = np.zeros(self.n_unknowns)
        is_length = self.robot.is_length[self.free_index]
        ell[:self.n_params][is_length] = p[self.free_index][is_length] / self.param_scale[is_length]
        _, offsets = self.plane_state(x[self.n_params:])
        for g, k in self.offset_slot.items():
            ell[self.n_params + k] = offsets[g]
        return ell

    def length_ratio(self, x) -> float:
        """|link lengths at x| / |nominal link lengths|: near zero means the collapse of DESIGN §2."""
        lengths = self.robot.is_length
        return float(np.linalg.norm(self.parameters_at(x)[lengths]) / np.linalg.norm(self.p0[lengths]))

    def symmetry_directions(self, x=None, residual=None) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """Directions v along which the residual only transforms, J v = g(r): uniform length
        scaling for every formulation (g = deg * r), and, for normal-consistency, which no plane
        pose anchors, a rotation of the base about z (theta1; g = e_z x r per residual triple).
        Returns (name, v, g) triples; a direction is unobservable exactly when data consistent
        with the model cannot tell it apart.  ``residual``: r(x), where the caller has it."""
        x = self.x0 if x is None else np.asarray(x)
        r = self.residual(x) if residual is None else residual
        out = [("length scale (all lengths and unknown plane offsets in proportion)",
                self.length_direction(x), HOMOGENEITY_DEGREE[self.formulation] * r)]
        if self.formulation == "normal-consistency" and "theta1" in self.free_names:
            v = np.zeros(self.n_unknowns)
            k = self.free_names.index("theta1")
            v[k] = 1.0 / self.param_scale[k]
            rows = r.reshape(-1, 3)
            out.append(("base rotation about z (theta1)", v,
                        np.cross(np.array([0.0, 0.0, 1.0]), rows).ravel()))
        return out

    # -- residuals ------------------------------------------------------------------------------
    def _normals_of_quads(self, P, xp):
        a, b, c, d = (self.quads[:, j] for j in range(4))
        z1 = _cross(P[:, c] - P[:, b], P[:, b] - P[:, a], xp)
        z2 = _cross(P[:, d] - P[:, c], P[:, c] - P[:, b], xp)
        return z1, z2

    def residual_from_tips(self, P, normals, offsets, xp=NUMPY_XP):
        """Residuals from tip positions P (3, m) and plane state; generic over numpy and CasADi."""
        if self.formulation == "aligned-difference":
            return xp.concat([xp.sum_rows(self.pair_normals * (P[:, self.pair_second] - P[:, self.pair_first]))
                              - self.pair_target[None, :]])
        if self.formulation == "normal-consistency":
            z1, z2 = self._normals_of_quads(P, xp)
            return xp.concat([_cross(z2, z1, xp) * np.tile(self.quad_weight, (3, 1))])
        rows = []
        for g, idx in enumerate(self.group_rows):
            n, Pg = normals[g], P[:, idx]
            rows.append(n[0] * Pg[0:1, :] + n[1] * Pg[1:2, :] + n[2] * Pg[2:3, :]
                        - (offsets[g] + self.touch_shift[idx][None, :]))
        stacked = xp.concat(rows)  # group by group: put back in touch order
        return stacked[self.touch_order if xp is NUMPY_XP else self.touch_order.tolist()]

    def residual(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if self._last_residual is not None and np.array_equal(self._last_residual[0], x):
            return self._last_residual[1].copy()
        return self._remember(x, self.residual_at_tips(x, forward_kinematics(self.robot, self.touches.q,
                                                                              self.parameters_at(x))))

    def _remember(self, x, r):
        """Keep the last residual evaluated: solvers end where they last evaluated, and the shared
        checks then score that point again without another kinematics pass."""
        self._last_residual = (x.copy(), r.copy())
        return r

    def residual_at_tips(self, x, tips) -> np.ndarray:
        """Residuals at x given the touches' tip positions (m, 3) computed at x."""
        normals, offsets = self.plane_state(np.asarray(x)[self.n_params:])
        return self.residual_from_tips(tips.T, normals, offsets)

    def residual_jacobian(self, x) -> tuple[np.ndarray, np.ndarray]:
        """Residuals (N,) and their analytic Jacobian (N, n_unknowns) with respect to x."""
        x = np.asarray(x, dtype=float)
        r, jac = self.residual_jacobian_at_tips(x, *tip_jacobian(self.robot, self.touches.q, self.parameters_at(x)))
        return self._remember(x, r), jac

    def residual_jacobian_at_tips(self, x, tips, J) -> tuple[np.ndarray, np.ndarray]:
        """Residuals and Jacobian at x given the tips (m, 3) and tip Jacobian (m, 3, n_params) at x."""
        normals, offsets = self.plane_state(x[self.n_params:])
        r = self.residual_from_tips(tips.T, normals, offsets)
        if self.formulation == "normal-consistency":
            return r, self._normal_consistency_jacobian(tips, J[:, :, self.free_index] * self.param_scale)
        N = np.array(normals, dtype=float)[self.touch_group]
        along = self._jacobian_along(J, N)
        if self.formulation == "aligned-difference":
            return r, (along[:, self.pair_second] - along[:, self.pair_first]).T
        jac = np.zeros((len(r), self.n_unknowns))
        jac[:, :self.n_params] = along.T
        for g, grp in enumerate(self.groups):
            rows = self.group_rows[g]
            if g in self.normal_slot:
                k = self.n_params + self.normal_slot[g]
                t1, t2 = grp.tangents
                u, v = x[k] / self.reach, x[k + 1] / self.reach
                w = grp.normal + u * t1 + v * t2
                n = w / np.linalg.norm(w)
                for j, t in enumerate((t1, t2)):
                    dn = (t - n * (n @ t)) / np.linalg.norm(w)
                    jac[rows, k + j] = tips[rows] @ dn / self.reach
            if g in self.offset_slot:
                jac[rows, self.n_params + self.offset_slot[g]] = -1.0
        return r, jac

    def _jacobian_along(self, J, N):
        """d(N_t . P_t)/dx for per-touch directions N (m, 3): (n_params, m), computed in the
        (params, 3, m) layout tip_jacobian builds J in (J itself is its transposed view)."""
        Jn = J.transpose(2, 1, 0)
        return (Jn[:, 0] * N[:, 0] + Jn[:, 1] * N[:, 1] + Jn[:, 2] * N[:, 2])[self.free_index] \
            * self.param_scale[:, None]

    def _normal_consistency_jacobian(self, tips, Jx):
        a, b, c, d = (self.quads[:, j] for j in range(4))
        u1, v1, u2 = tips[c] - tips[b], tips[b] - tips[a], tips[d] - tips[c]
        du1, dv1, du2 = Jx[c] - Jx[b], Jx[b] - Jx[a], Jx[d] - Jx[c]
        z1, z2 = np.cross(u1, v1), np.cross(u2, u1)
        dz1 = _cross_jac(u1, dv1) - _cross_jac(v1, du1)
        dz2 = _cross_jac(u2, du1) - _cross_jac(u1, du2)
        dr = (_cross_jac(z2, dz1) - _cross_jac(z1, dz2)) * self.quad_weight[:, None, None]
        return dr.reshape(-1, Jx.shape[2])

    def jacobian(self, x) -> np.ndarray:
        return self.residual_jacobian(x)[1]

    @functools.cached_property
    def start_cost(self) -> float:
        """The objective at x0 (the nominal robot and fitted planes)."""
        return self.cost(self.x0)

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Box bounds (lower, upper) on the scaled unknowns, or None when unbounded."""
        return None if self.lower is None else (self.lower, self.upper)

    def cost(self, x, residual=None) -> float:
        """The objective every back-end minimises: 0.5 |r|^2 + 0.5 x' Lambda x."""
        r = self.residual(x) if residual is None else residual
        return 0.5 * float(r @ r) + 0.5 * float(np.asarray(x) @ (self.ridge * np.asarray(x)))


def _batch_kinematics(problems: list[Problem], X, jacobian: bool):
    """One kinematics pass over the touches of many problems on robots of one structure, each at
    its own x (the FK takes one parameter vector per configuration), split back per problem."""
    robot = problems[0].robot
    if any(p.robot.parameter_names != robot.parameter_names or p.robot.convention != robot.convention
           for p in problems):
        raise InputError("a batch needs robots of one kinematic structure", field="problems")
    counts = [len(p.touches) for p in problems]
    q = np.vstack([p.touches.q for p in problems])
    params = np.repeat(np.array([p.parameters_at(x) for p, x in zip(problems, X)]).T, counts, axis=1)
    cuts = np.cumsum(counts)[:-1]
    if jacobian:
        tips, J = tip_jacobian(robot, q, params)
        return list(zip(np.split(tips, cuts), np.split(J, cuts)))
    return np.split(forward_kinematics(robot, q, params), cuts)


def batch_residual_jacobian(problems: list[Problem], X) -> list[tuple[np.ndarray, np.ndarray]]:
    """``[p.residual_jacobian(x) for p, x in zip(problems, X)]`` with one kinematics pass."""
    return [p.residual_jacobian_at_tips(x, tips, J)
            for p, x, (tips, J) in zip(problems, X, _batch_kinematics(problems, X, jacobian=True))]


def batch_residual(problems: list[Problem], X) -> list[np.ndarray]:
    """``[p.residual(x) for p, x in zip(problems, X)]`` with one kinematics pass."""
    return [p.residual_at_tips(x, tips) for p, x, tips in zip(problems, X, _batch_kinematics(problems, X, False))]


def build_problem(robot: Robot, planes: PlaneSet, touches: TouchSet, formulation: str = "point-to-plane",
                  free="identifiable", ridge=None, bounds=None, rank_tolerance: float | None = None) -> Problem:
    """Build the spec.  ``free``: ``"identifiable"`` (default: a minimal identifiable parameter set
    chosen by QR with column pivoting), ``"all"``, or a list of parameter names.  ``ridge``: a
    scalar or ``{name: value}`` diagonal of Lambda on the parameter unknowns.  ``bounds``:
    ``{name: (lower, upper)}`` on parameter errors, in the parameter's unit."""
    names = robot.parameter_names
    if isinstance(free, str) and free == "all":
        free = names
    elif isinstance(free, str) and free == "identifiable":
        from .identifiability import analyze

        full = Problem(robot, planes, touches, formulation, names, None, None)
        free = analyze(full, rank_tolerance=rank_tolerance).minimal_set
        return Problem(robot, planes, touches, formulation, list(free), ridge, bounds, full.groups)
    elif isinstance(free, str):
        raise InputError(f"free must be 'identifiable', 'all' or a list of names, got {free!r}", field="free")
    return Problem(robot, planes, touches, formulation, list(free), ridge, bounds)
