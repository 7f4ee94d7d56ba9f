"""The common problem spec every solver back-end consumes (DESIGN §3, §6).

A :class:`Problem` stacks the unknowns ``x`` = [free link-parameter errors, plane parameters],
each scaled so one unit is about one length unit of tip motion (angles are multiplied by the
robot's reach).  It yields residuals ``r(x)`` and their analytic Jacobian from its formulation
(:mod:`.formulations`), the diagonal regulariser ``Lambda`` of the paper's eq. 8, optional box
bounds, and maps a solution back to a robot and planes.  Every back-end minimises the same
objective ``0.5 |r(x)|^2 + 0.5 x' Lambda x`` from ``x0`` (0: the nominal robot, fitted planes,
unless :meth:`Problem.started_at` moved it).
Build one with :func:`planecal.models.build.build_problem`.
"""

from __future__ import annotations

import copy
import functools

import numpy as np

from .data import PlaneSet, TouchSet
from .errors import InputError
from .factor import Factor, FactorBuilder, factor_of
from .factor import triangular as triangular_factor
from .formulations import NUMPY_XP, contract_along, formulation_class
from .kinematics import CHUNK, Robot, forward_kinematics, tip_jacobian, tip_jacobian_along
from .noise import NoiseModel
from .numerics import one_blas_thread
from .planes import PlaneGroup, TouchGroups, plane_groups, tilted_normal


class Memo:
    """The values at the last ``size`` points x (and, kept apart, at the point ``keep`` marks)."""

    def __init__(self, size: int):
        self.size, self.recent, self.kept = size, {}, {}

    def get(self, x):
        key = np.asarray(x, dtype=float).tobytes()
        return self.kept.get(key, self.recent.get(key))

    def put(self, x, value, keep: bool = False) -> None:
        key = np.asarray(x, dtype=float).tobytes()
        store = self.kept if keep else self.recent
        store.pop(key, None)
        store[key] = value
        while len(self.recent) > self.size:
            del self.recent[next(iter(self.recent))]


class Problem:
    """Plane-constraint identification problem: the unknowns' layout, scales, ridge and bounds;
    residuals and Jacobians come from ``formulation_rule``, its :class:`.formulations.Formulation`
    (``formulation`` is that one's name)."""

    def __init__(
        self,
        robot: Robot,
        planes: PlaneSet,
        touches: TouchSet,
        formulation: str,
        free_names: list[str],
        ridge,
        bounds,
        groups: list[PlaneGroup] | None = None,
        noise: NoiseModel | None = None,
    ):
        formulation_rule = formulation_class(formulation)
        self.robot, self.planes, self.touches, self.formulation = (
            robot,
            planes,
            touches,
            formulation,
        )
        self.noise = noise
        self.parameter_names = robot.parameter_names
        position = {name: k for k, name in enumerate(self.parameter_names)}
        unknown = [n for n in free_names if n not in position]
        if unknown:
            raise InputError(
                f"unknown parameter(s) {', '.join(unknown)} (the robot has "
                f"{', '.join(self.parameter_names)})",
                field="free",
            )
        if len(set(free_names)) < len(free_names):
            twice = sorted({n for n in free_names if list(free_names).count(n) > 1})
            raise InputError(
                f"parameter(s) {', '.join(twice)} named more than once: each is one unknown",
                field="free",
            )
        self.free_index = np.array([position[n] for n in free_names], dtype=int)
        self.free_names = list(free_names)
        self.p0 = robot.parameters
        self._forget()
        self._fold_both = False  # a Gram factor here once needed its triangle: fold both
        self.start = None
        self.reach = robot.reach
        self.param_scale = 1.0 / robot.tip_motion_per_unit()[self.free_index]
        # the plane groups do not depend on the free set: problems on the same data may share them
        self.groups = plane_groups(robot, planes, touches) if groups is None else groups
        self.formulation_rule = formulation_rule(
            robot, touches, TouchGroups(self.groups, touches), noise
        )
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
            raise InputError(
                f"lower bound above upper bound for {', '.join(empty)}", field="bounds"
            )
        self.lower, self.upper = (lo / self.scale, hi / self.scale) if bounds else (None, None)

    # -- structure ------------------------------------------------------------------------------
    def _layout_planes(self):
        """Plane unknowns: two tangent-tilt coordinates
        per unknown normal, one per unknown offset."""
        names, scale, self.normal_slot, self.offset_slot = [], [], {}, {}
        if self.formulation_rule.estimates_planes:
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
            out[: len(self.free_names)] = float(value)
            return out
        allowed = self.unknown_names if allow_planes else self.free_names
        position = {name: k for k, name in enumerate(allowed)}  # the free names lead unknown_names
        for name, v in value.items():
            if name not in position:
                raise InputError(
                    f"{name!r} is not a free unknown (free: {', '.join(allowed)})", field=what
                )
            out[position[name]] = float(v)
        return out

    def __repr__(self) -> str:
        """The sizes and the free parameters, not the arrays."""
        held = [n for n in self.parameter_names if n not in self.free_names]
        return (
            f"Problem({self.formulation} on {self.robot.name!r}: {self.n_residuals} residuals, "
            f"{self.n_unknowns} unknowns ({self.n_params} robot parameters free: "
            f"{', '.join(self.free_names) or 'none'}; held: {', '.join(held) or 'none'}; "
            f"{len(self.plane_names)} plane unknowns)"
            + ("" if self.noise is None else f", weighted by {self.noise.describe()}")
            + ("" if self.start is None else ", started away from the nominal")
            + ")"
        )

    # -- sizes and maps -------------------------------------------------------------------------
    @property
    def n_unknowns(self) -> int:
        return len(self.free_names) + len(self.plane_names)

    @property
    def n_params(self) -> int:
        return len(self.free_names)

    @property
    def n_residuals(self) -> int:
        return self.formulation_rule.n_residuals

    @property
    def n_equations(self) -> int:
        """Rows of the stacked eq. 8 system: the residuals plus one prior (ridge) row per parameter
        Lambda covers; the fit is well posed only with more rows than unknowns."""
        return self.n_residuals + int(np.count_nonzero(self.ridge))

    @property
    def has_unknown_planes(self) -> bool:
        return bool(self.plane_names)

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Box bounds (lower, upper) on the scaled unknowns, or None when unbounded."""
        return None if self.lower is None else (self.lower, self.upper)

    @property
    def x0(self) -> np.ndarray:
        """Where back-ends start: zeros (the nominal robot,
        fitted planes) unless :meth:`started_at` moved it."""
        return np.zeros(self.n_unknowns) if self.start is None else self.start.copy()

    def started_at(self, x) -> Problem:
        """This problem with back-ends starting from ``x`` (a second start, to compare minima)."""
        moved = copy.copy(self)
        moved.start = np.array(x, dtype=float)
        moved._forget()
        moved.__dict__.pop("start_cost", None)
        return moved

    def on_touches(self, touches: TouchSet, share_groups: bool = True) -> Problem:
        """This problem (free set, Lambda, noise model; no bounds) on other touches of its planes:
        with its plane groups, so that x means the same unknowns (a refit without some touches),
        or, ``share_groups`` False, with the groups those touches make (a plane they lack)."""
        return Problem(
            self.robot,
            self.planes,
            touches,
            self.formulation,
            self.free_names,
            dict(zip(self.free_names, self.ridge[: self.n_params])),
            None,
            self.groups if share_groups else None,
            self.noise,
        )

    def parameters_at(self, x) -> np.ndarray:
        p = self.p0.copy()
        p[self.free_index] += self.param_scale * np.asarray(x)[: self.n_params]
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
            if g in self.normal_slot:
                k = self.normal_slot[g]
                n = tilted_normal(
                    grp, x_planes[k] / self.reach, x_planes[k + 1] / self.reach, xp.sqrt
                )
            else:
                n = [float(c) for c in grp.normal]
            normals.append(n)
            offsets.append(
                grp.offset + x_planes[self.offset_slot[g]] if g in self.offset_slot else grp.offset
            )
        return normals, offsets

    def planes_at(self, x) -> dict[str, tuple[np.ndarray, float]]:
        """Each touched plane's (unit normal, offset) at ``x`` (point-to-plane estimates them;
        the other formulations keep the initial fit)."""
        normals, offsets = self.plane_state(np.asarray(x)[self.n_params :])
        return {
            label: (np.array(normals[g], dtype=float), float(offsets[g]) + grp.shifts[label])
            for g, grp in enumerate(self.groups)
            for label in grp.labels
        }

    @property
    def judged_planes(self) -> PlaneSet:
        """What a fit of this problem is judged against: the planes file, or where the formulation
        uses no plane pose (normal-consistency) every touched plane free, so that the base rotation
        and scale it cannot see do not count as misfit."""
        if self.formulation_rule.uses_plane_poses:
            return self.planes
        return PlaneSet.unposed(self.touches.plane_labels, self.planes.source)

    def length_direction(self, x=None) -> np.ndarray:
        """The uniform length-scaling direction in x-space (every length and unknown offset grows
        in proportion); the residual is homogeneous along it unless a gauge or known offset
        sets the scale."""
        x = self.x0 if x is None else np.asarray(x)
        p = self.parameters_at(x)
        ell = np.zeros(self.n_unknowns)
        is_length = self.robot.is_length[self.free_index]
        ell[: self.n_params][is_length] = (
            p[self.free_index][is_length] / self.param_scale[is_length]
        )
        _, offsets = self.plane_state(x[self.n_params :])
        for g, k in self.offset_slot.items():
            ell[self.n_params + k] = offsets[g]
        return ell

    def length_ratio(self, x) -> float:
        """|link lengths at x| / |nominal link lengths|:
        near zero means the collapse of DESIGN §2."""
        lengths = self.robot.is_length
        return float(
            np.linalg.norm(self.parameters_at(x)[lengths]) / np.linalg.norm(self.p0[lengths])
        )

    def symmetry_directions(
        self, x=None, residual=None
    ) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """Directions v along which the residual only transforms, J v = g(r): uniform length
        scaling for every formulation (g = deg * r), and those of the formulation (for
        normal-consistency, which no plane pose anchors, a rotation of the base about z).
        Returns (name, v, g) triples; a direction is unobservable exactly when data consistent
        with the model cannot tell it apart.  ``residual``: r(x), where the caller has it."""
        x = self.x0 if x is None else np.asarray(x)
        r = self.residual(x) if residual is None else residual
        scaling = (
            "length scale (all lengths and unknown plane offsets in proportion)",
            self.length_direction(x),
            self.formulation_rule.degree * r,
        )
        return [scaling] + self.formulation_rule.symmetries(self, r)

    @property
    def is_weighted(self) -> bool:
        """Whether the residuals are weighted by a noise model evaluated at the start."""
        return hasattr(self.formulation_rule, "reweighted")

    def reweighted(self, x) -> tuple[Problem, float]:
        """This problem with its noise weights evaluated at ``x`` (same unknowns, same start),
        and the largest relative change of a touch's standard deviation (0 if unweighted)."""
        if not self.is_weighted:
            return self, 0.0
        normals, _ = self.plane_state(np.asarray(x)[self.n_params :])
        rule, change = self.formulation_rule.reweighted(self.robot, self.parameters_at(x), normals)
        other = copy.copy(self)
        other.__dict__.pop("start_cost", None)
        other.formulation_rule = rule
        other._forget()
        return other, change

    def _forget(self) -> None:
        """Empty memos of the residuals, factors and tips last evaluated: a solver ends at one of
        its last two points, and the shared checks, the covariance and the report then reuse them
        (the start's are kept too)."""
        self._residuals, self._factors, self._tips = Memo(3), Memo(4), Memo(2)

    def tips(self, x) -> np.ndarray:
        """The touches' tip positions (m, 3) at ``x``: those of the last residual or factor
        evaluated there, else one kinematics pass."""
        x = np.asarray(x, dtype=float)
        known = self._tips.get(x)
        return (
            known
            if known is not None
            else forward_kinematics(self.robot, self.touches.readings, self.parameters_at(x))
        )

    # -- residuals ------------------------------------------------------------------------------
    def residual_from_tips(self, P, normals, offsets, xp=NUMPY_XP):
        """Residuals from tip positions P (3, m) and plane state; generic over numpy and CasADi."""
        return self.formulation_rule.residual_from_tips(P, normals, offsets, xp)

    def residual(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        known = self._residuals.get(x)
        if known is not None:
            return known.copy()
        return self._take_tips(
            x, forward_kinematics(self.robot, self.touches.readings, self.parameters_at(x))
        )

    def _take_tips(self, x, tips) -> np.ndarray:
        """Keep the tips at x and the residual they give, and return that residual."""
        self._tips.put(x, tips, keep=self._is_start(x))
        return self._remember(x, self.residual_at_tips(x, tips))

    def _is_start(self, x) -> bool:
        return np.array_equal(x, self.x0)

    def _remember(self, x, r):
        """Keep the residual evaluated (with the last few and x0's): solvers end where they last
        evaluated or one step before, and the shared checks then score that point again without
        another kinematics pass."""
        self._residuals.put(x, r.copy(), keep=self._is_start(x))
        return r

    def residual_at_tips(self, x, tips) -> np.ndarray:
        """Residuals at x given the touches' tip positions (m, 3) computed at x."""
        normals, offsets = self.plane_state(np.asarray(x)[self.n_params :])
        return self.residual_from_tips(tips.T, normals, offsets)

    def residual_jacobian(self, x) -> tuple[np.ndarray, np.ndarray]:
        """Residuals (N,) and their analytic Jacobian (N, n_unknowns) with
        respect to x; where the formulation has one residual per touch, built
        touch chunk by touch chunk into the one (N, n_unknowns) array (the
        tip Jacobian, 3 n_params numbers a touch, is never held whole)."""
        x = np.asarray(x, dtype=float)
        if not self.formulation_rule.per_touch:
            r, jac = self.residual_jacobian_at_tips(
                x, *tip_jacobian(self.robot, self.touches.readings, self.parameters_at(x))
            )
            return self._remember(x, r), jac
        tips, jac = np.empty((len(self.touches), 3)), np.empty((len(self.touches), self.n_unknowns))
        for index, chunk_tips, chunk_jac in self._touch_chunks(x, directional=False):
            tips[index], jac[index] = chunk_tips, chunk_jac
        return self._remember(
            x, self.residual_at_tips(x, tips)
        ), jac  # the residuals as residual(x) has them

    def residual_jacobian_at_tips(self, x, tips, J) -> tuple[np.ndarray, np.ndarray]:
        """Residuals and Jacobian at x given the tips
        (m, 3) and tip Jacobian (m, 3, n_params) at x."""
        normals, offsets = self.plane_state(x[self.n_params :])
        r = self.residual_from_tips(tips.T, normals, offsets)
        return r, self.formulation_rule.jacobian(self, x, tips, J, normals)

    def factor(self, x, triangular: bool = False) -> Factor:
        """The normal equations at x, with the R factor of [J | r] where ``triangular``
        (:mod:`.factor`), built touch chunk by touch chunk where the formulation has one residual
        per touch, so the Jacobian is never held whole.  The last few are kept, as residuals are."""
        x = np.asarray(x, dtype=float)
        known = self._factors.get(x)
        if known is not None:
            if not triangular:
                return known
            if known.top is not None:  # the triangle's own J'J where asked
                return triangular_factor(known.top, known.rss) if known.summed else known
            # a consumer of the Gram matrix needs the triangle (lm's fallback on a nearly
            # singular system, which recurs at its next points): fold both from now on
            self._fold_both = True
        with one_blas_thread():
            result = self._factor(x, triangular)
        self._factors.put(x, result, keep=self._is_start(x))
        return result

    def kept_linearisation(self, x) -> tuple[Factor, np.ndarray] | None:
        """The factor and residual at ``x`` where both are kept from an earlier evaluation, else
        None (no kinematics pass)."""
        x = np.asarray(x, dtype=float)
        factor, residual = self._factors.get(x), self._residuals.get(x)
        return None if factor is None or residual is None else (factor, residual.copy())

    def touch_factor(self, x, index) -> tuple[Factor, np.ndarray]:
        """The normal equations of the rows of the touches ``index`` (integers) alone at ``x``,
        and their residuals, from a kinematics pass over those touches only (a formulation with
        one residual per touch): what a factor over a set of touches gains or loses with them."""
        x, index = np.asarray(x, dtype=float), np.asarray(index, dtype=int)
        rule, p = self.formulation_rule, self.parameters_at(x)
        normals, offsets = self.plane_state(x[self.n_params :])
        builder, parts = FactorBuilder(self.n_unknowns, False), []
        with one_blas_thread():
            for lo in range(0, len(index), CHUNK):
                part = index[lo : lo + CHUNK]
                readings, directions = (
                    self.touches.readings[part],
                    rule.touch_directions(part, normals),
                )
                tips, along = tip_jacobian_along(self.robot, readings, directions, p)
                parts.append(rule.touch_residual(part, tips, normals, offsets))
                builder.add(rule.touch_jacobian(self, x, part, tips, along, normals), parts[-1])
        return builder.factor(), np.concatenate(parts) if parts else np.zeros(0)

    def seed_start(self, factor: Factor, residual) -> None:
        """Take the factor and residual at x0 computed elsewhere (a larger problem's factor there
        with the rows of the touches this one lacks taken out, :meth:`Factor.updated`), so that a
        back-end's first linearisation costs no kinematics pass."""
        self._factors.put(self.x0, factor, keep=True)
        self._remember(self.x0, np.asarray(residual, dtype=float))

    def evaluated(self, x, jacobian: bool) -> bool:
        """Whether the factor (``jacobian``) or the residual at ``x`` is kept: asking for it then
        costs no kinematics pass."""
        memo = self._factors if jacobian else self._residuals
        return memo.get(np.asarray(x, dtype=float)) is not None

    def take_pass(self, x, tips, along=None) -> None:
        """Keep a kinematics pass over these touches at ``x`` made elsewhere (one pass over many
        problems, :func:`.build.batch_pass`) as this problem's own evaluation there keeps it: the
        tips (m, 3) and the residual, and with ``along``, the tip Jacobian (n_params, m) along
        each touch's direction (a formulation with one residual per touch, at most CHUNK
        touches), the factor, folded as its own pass folds its one chunk."""
        x = np.asarray(x, dtype=float)
        if along is None:
            self._take_tips(x, tips)
            return
        normals, _ = self.plane_state(x[self.n_params :])
        index = slice(0, len(self.touches))
        J = self.formulation_rule.touch_jacobian(self, x, index, tips, along, normals)
        with one_blas_thread():
            factor = self._fold(x, [(index, tips, J)], triangular=False)
        self._factors.put(x, factor, keep=self._is_start(x))

    def _factor(self, x, triangular: bool) -> Factor:
        if not self.formulation_rule.per_touch:  # a residual spans touches: the whole Jacobian
            r, J = self.residual_jacobian(x)
            return factor_of(J, r, CHUNK, triangular, self._fold_both)
        return self._fold(x, self._touch_chunks(x, directional=True), triangular)

    def _fold(self, x, chunks, triangular: bool) -> Factor:
        """The factor at x folded from its touch ``chunks`` (slice, tips, Jacobian rows), the
        tips and residual kept; a Gram factor with its triangle where one was asked of this
        problem after its Gram factor (``_fold_both``)."""
        rule = self.formulation_rule
        normals, offsets = self.plane_state(x[self.n_params :])
        builder, parts, every_tip = (
            FactorBuilder(self.n_unknowns, triangular, self._fold_both),
            [],
            np.empty((len(self.touches), 3)),
        )
        for index, tips, J in chunks:
            every_tip[index] = tips
            parts.append(rule.touch_residual(index, tips, normals, offsets))
            builder.add(J, parts[-1])
        self._tips.put(x, every_tip, keep=self._is_start(x))
        self._remember(x, np.concatenate(parts))
        return builder.factor()

    def _touch_chunks(self, x, directional: bool):
        """Per chunk of CHUNK touches (a formulation with one residual per touch): its slice, tips
        and Jacobian rows at x, from one kinematics pass over the chunk while it is in cache.
        ``directional`` (the factor's passes): the tip Jacobian along each touch's direction
        straight from the chain, a third of the work and the same to rounding; else contracted
        from the full tip Jacobian, bit for bit what a batched pass
        (:func:`.problem.batch_residual_jacobian`) gives."""
        rule, p, (normals, _) = (
            self.formulation_rule,
            self.parameters_at(x),
            self.plane_state(x[self.n_params :]),
        )
        for lo in range(0, len(self.touches), CHUNK):
            index = slice(lo, lo + CHUNK)
            readings, directions = (
                self.touches.readings[index],
                rule.touch_directions(index, normals),
            )
            if directional:
                tips, along = tip_jacobian_along(self.robot, readings, directions, p)
            else:
                tips, J = tip_jacobian(self.robot, readings, p)
                along = contract_along(J, directions)
            yield index, tips, rule.touch_jacobian(self, x, index, tips, along, normals)

    def start_from(self, other: Problem) -> None:
        """Take the start factor of ``other``, a problem on the same robot, planes and touches
        whose unknowns include all of this one's: at x0 both have the same residual, and this
        one's Jacobian is a subset of the other's columns."""
        columns = [other.unknown_names.index(name) for name in self.unknown_names]
        self._factors.put(
            self.x0, other.factor(other.x0, triangular=True).select(columns), keep=True
        )
        self._remember(self.x0, other.residual(other.x0))

    def jacobian(self, x) -> np.ndarray:
        return self.residual_jacobian(x)[1]

    @functools.cached_property
    def start_cost(self) -> float:
        """The objective at x0 (the nominal robot and fitted planes)."""
        return self.cost(self.x0)

    def cost(self, x, residual=None) -> float:
        """The objective every back-end minimises: 0.5 |r|^2 + 0.5 x' Lambda x."""
        r = self.residual(x) if residual is None else residual
        return 0.5 * float(r @ r) + 0.5 * float(np.asarray(x) @ (self.ridge * np.asarray(x)))
