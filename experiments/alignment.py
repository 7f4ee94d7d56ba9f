"""The alignment behind the position metrics (:func:`aligned_tips`): the estimate moved, over what
plane data cannot fix, onto the truth before its tips are compared; and the identified basis of a
problem, computed once per problem for every back-end scored against it."""

from __future__ import annotations

import weakref

import numpy as np
import scipy.linalg

from planecal.models.chain import Readings
from planecal.models.identifiability import DEFAULT_RANK_TOLERANCE, identified_basis
from planecal.models.identifiability import scale_observable as observable
from planecal.models.kinematics import Robot, forward_kinematics, tip_jacobian
from planecal.models.numerics import min_norm_lstsq
from planecal.models.problem import Problem
from planecal.models.tips import parameter_columns, structure_of

_BASES: weakref.WeakKeyDictionary[Problem, tuple] = weakref.WeakKeyDictionary()


def identifiable_basis(problem: Problem):
    """:func:`~planecal.models.identifiability.identified_basis` of the problem at its start,
    computed once per problem: every back-end of a trial is scored against the same problem."""
    return _basis_facts(problem)[:2]


def scale_observable(problem: Problem) -> bool:
    """:func:`~planecal.models.identifiability.scale_observable`
    on that basis (once per problem)."""
    return _basis_facts(problem)[2]


def _basis_facts(problem: Problem) -> tuple:
    if problem not in _BASES:
        identified, null = identified_basis(problem)
        # the alignment's moves: the unidentifiable directions in physical units, every parameter
        moves = _sparse_basis(null) * problem.param_scale[:, None]
        _BASES[problem] = identified, null, observable(problem, identified), moves
    return _BASES[problem]


def _sparse_basis(null: np.ndarray) -> np.ndarray:
    """A basis of the span of the orthonormal ``null`` (P, k) whose vectors touch as few parameters
    as that span allows: the identity on the k rows a pivoted QR of null^T picks (row echelon
    form), entries below the span's resolution exactly 0.  The SVD's basis mixes the directions (d1,
    the d2/d3 split, alpha6, ...) over most of the parameters; this one's touch only those the
    directions involve, and the alignment's passes need only those columns.  Cutting the SVD's own
    small entries instead drops genuine ones (and the alignment then fails to converge), and the
    echelon form that names the directions (:func:`planecal.models.identifiability._sparse_basis`)
    pivots in column order, where a small genuine pivot would amplify the rounding; a pivoted QR
    picks the best-conditioned rows."""
    if not null.shape[1]:
        return null
    pivots = scipy.linalg.qr(null.T, pivoting=True, mode="r")[1][: null.shape[1]]
    basis = null @ np.linalg.inv(null[pivots])
    basis[np.abs(basis) <= BASIS_RESOLUTION * np.abs(basis).max(axis=0)] = 0.0
    return basis


ALIGNMENT_ITERATIONS, ALIGNMENT_TOLERANCE = 30, 1e-12
# how finely the unidentifiable span itself is known, relative to a basis vector's largest entry:
# an SVD split at DEFAULT_RANK_TOLERANCE times the largest singular value fixes the subspace to
# eps / DEFAULT_RANK_TOLERANCE (2e-8; PUMA's bases hold entries above 1e-2 and rounding below 1e-13)
BASIS_RESOLUTION = np.finfo(float).eps / DEFAULT_RANK_TOLERANCE


def aligned_tips(
    problem_all: Problem, estimated: Robot, actual: Robot, align_q, q, tips=None
) -> np.ndarray:
    """The estimate's tips on ``q`` after one joint nonlinear alignment to the truth, fitted on the
    configurations ``align_q``: over exactly what plane data cannot fix, a translation of every
    tip, the parameter directions the identifiability analysis finds unidentifiable (d1, the d2/d3
    split, alpha6, ...), and where no gauge fixes it the length scale (all lengths times s scale
    every tip by s, exactly).  Minimises sum |s FK(p + D c, align_q) + t - FK(truth, align_q)|^2
    over (c, t, s) by Gauss-Newton in (u = s c, t, s): FK is affine in the lengths, so along
    length moves s FK(p + D u / s) = s FK(p) + J D u is linear in (u, s) where (c, s) couple, and
    one step reaches the optimum that (c, t, s) took two to approach (the next confirms it).  The
    moves reachable from p and from p + D c' (or s' p) are the same, so an estimate moved along
    any of them scores the same.  ``tips``: a :class:`.tips.Tips` (it is given the estimate's tips
    on ``align_q``, which the first iteration computes)."""
    return aligned_tips_many([(problem_all, estimated, actual, align_q, q)], [tips])[0]


class _Alignment:
    """One case's Gauss-Newton state (see :func:`aligned_tips`); its readings of ``align_q`` and
    ``q`` carry their cos and sin (the memo's, :meth:`.tips.Tips.readings`, where it has one)."""

    def __init__(self, problem_all: Problem, estimated: Robot, actual: Robot, align_q, q, tips):
        self.D, self.with_scale = _moves(problem_all)
        self.target = (tips or forward_kinematics)(actual, align_q)
        self.estimated, self.align_q, self.q, self.tips = estimated, align_q, q, tips
        self.p0, self.u, self.t, self.s = (
            estimated.parameters,
            np.zeros(self.D.shape[1]),
            np.zeros(3),
            1.0,
        )
        readings = tips.readings if tips is not None else Readings.with_trig
        self.align_readings, self.q_readings = readings(align_q), readings(q)
        self.A = None  # its row of the group's step matrices (:func:`_step_matrices`)

    @property
    def shape(self) -> tuple[int, int]:
        """Rows and columns of the step's matrix [J D, tiled I, (FK - J D c)]."""
        return 3 * len(self.target), self.D.shape[1] + 3 + int(self.with_scale)

    def params(self) -> np.ndarray:
        """The parameters at the current moves, p + D c with c = u / s."""
        return self.p0 + self.D @ (self.u / self.s)

    def step(self, tips_at: np.ndarray, J: np.ndarray, columns: np.ndarray, first: bool) -> bool:
        """One Gauss-Newton step in (u, t, s) from the tips and the Jacobian's ``columns`` at
        :meth:`params` (the model's derivatives: J D along u, FK - J D c along s); whether it
        converged."""
        if first and self.tips is not None:
            self.tips.put(self.estimated, self.align_q, tips_at)
        n_c = self.D.shape[1]
        residual = (self.s * tips_at + self.t - self.target).ravel()
        along_moves = np.matmul(J.reshape(-1, J.shape[2]), self.D[columns], out=self.A[:, :n_c])
        if self.with_scale:
            np.subtract(tips_at.ravel(), along_moves @ (self.u / self.s), out=self.A[:, -1])
        step = min_norm_lstsq(self.A, -residual)
        self.u, self.t = self.u + step[:n_c], self.t + step[n_c : n_c + 3]
        if self.with_scale:
            self.s = self.s + step[-1]
        return np.linalg.norm(step) <= ALIGNMENT_TOLERANCE * (1.0 + np.linalg.norm(self.p0))


def _moves(problem: Problem) -> tuple[np.ndarray, bool]:
    """The alignment's parameter moves and whether it scales (once per problem)."""
    _, _, observable_scale, moves = _basis_facts(problem)
    return moves, not observable_scale


def _step_matrices(states) -> None:
    """Each state's step matrix: those of one layout (shape and count of moves, which place the
    translation's columns) are the rows of one array, the tiled identity written into it once."""
    layouts: dict[tuple, list[_Alignment]] = {}
    for state in states:
        layouts.setdefault((*state.shape, state.D.shape[1]), []).append(state)
    for (rows, columns, n_c), members in layouts.items():
        A = np.empty((len(members), rows, columns))
        A[:, :, n_c : n_c + 3] = np.tile(np.eye(3), (rows // 3, 1))
        for state, matrix in zip(members, A):
            state.A = matrix


def aligned_tips_many(cases, tips=None) -> list[np.ndarray]:
    """:func:`aligned_tips` of every case ``(problem_all, estimated, actual, align_q, q)`` (with
    ``tips[k]`` its :class:`.tips.Tips` or None): the Gauss-Newton steps of the cases of one robot
    structure in step, one Jacobian pass per iteration over those still moving (only the columns
    of parameters their moves touch), on the configurations' trig computed once; each case's
    numbers are those it gets alone."""
    states = [_Alignment(*case, memo) for case, memo in zip(cases, tips or [None] * len(cases))]
    _step_matrices(states)
    groups: dict[tuple, list[_Alignment]] = {}
    for state in states:
        groups.setdefault(structure_of(state.estimated), []).append(state)
    out = {}
    for group in groups.values():
        columns = np.flatnonzero(np.any([a.D.any(axis=1) for a in group], axis=0))
        moving = group
        for k in range(ALIGNMENT_ITERATIONS):
            tips_at, J = _batched(tip_jacobian, moving, "align", columns=columns)
            moving = [
                a
                for a, sl in zip(moving, _runs(moving, "align"))
                if not a.step(tips_at[sl], J[sl], columns, k == 0)
            ]
            if not moving:
                break
        final = _batched(forward_kinematics, group, "q")
        out.update((id(a), a.s * final[sl] + a.t) for a, sl in zip(group, _runs(group, "q")))
    return [out[id(a)] for a in states]


def _runs(states, which: str) -> list[slice]:
    bounds = np.cumsum([0] + [len(getattr(a, f"{which}_readings")) for a in states])
    return [slice(lo, hi) for lo, hi in zip(bounds, bounds[1:])]


def _batched(kinematics, states, which: str, **options):
    """``kinematics`` of every state's robot at its :meth:`~_Alignment.params` on its ``which``
    readings, in one pass (one parameter column each)."""
    readings = [getattr(a, f"{which}_readings") for a in states]
    params, owner = parameter_columns([a.params() for a in states], [len(r) for r in readings])
    return kinematics(states[0].estimated, Readings.joined(readings), params, owner, **options)
