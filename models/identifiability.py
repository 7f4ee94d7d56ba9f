"""Identifiability of a plane-constraint problem: what the data can and cannot determine.

Along a symmetry direction v of the problem (uniform length scaling, and for
normal-consistency a base rotation) the Jacobian obeys J v = g(r) exactly, so away from a
consistent point it looks "near-null" with a size set by the residual, not by the data's
geometry.  The analysis therefore removes that part (J - sum_k g_k w_k', with w_k dual to the v_k
and orthogonal to the exact null directions of J, which it thus keeps) and takes the SVD of what
remains: the structure the data would have at a consistent point.  :func:`identifiable_problem`
builds the problem on the minimal identifiable parameter set this analysis picks.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import scipy.linalg

from .data import PlaneSet, TouchSet
from .errors import InputError
from .kinematics import Robot
from .numerics import numerical_rank, project_out
from .spec import Problem

DEFAULT_RANK_TOLERANCE = 1e-8
COEFFICIENT_CUTOFF = 1e-6
TIE_BREAK = 1e-10


@dataclass
class IdentifiabilityReport:
    """``condition_number`` is that of the identifiable part (sigma_1 / sigma_rank of the
    scaled structural Jacobian); ``singular_values`` lists them all."""

    parameters: list[str]
    unknowns: list[str]
    rank: int
    n_unknowns: int
    n_residuals: int
    condition_number: float
    singular_values: list[float]
    observability: dict[str, float]
    unidentifiable: list[str]
    scale_observable: bool
    minimal_set: list[str]
    fixed: list[str]

    def to_dict(self) -> dict:
        return asdict(self)

    def summary(self) -> str:
        lines = [
            f"{self.n_residuals} residuals, {self.n_unknowns} unknowns ({len(self.parameters)} robot "
            f"parameters + {self.n_unknowns - len(self.parameters)} plane parameters)",
            f"numerical rank {self.rank} of {self.n_unknowns}; condition number {self.condition_number:.3g} "
            "(of the identifiable part: largest / smallest of the first `rank` singular values)",
            "observability: " + ", ".join(f"{k} = {v:.3g}" for k, v in self.observability.items()),
            "length scale: " + ("observable" if self.scale_observable else
                                "NOT observable (no gauge or known plane offset fixes it)"),
        ]
        if self.unidentifiable:
            lines.append("unidentifiable directions (held at nominal by the default free set):")
            lines += [f"  - {d}" for d in self.unidentifiable]
            lines.append("parameters held at nominal: " + ", ".join(self.fixed))
        else:
            lines.append("every parameter is identifiable")
        return "\n".join(lines)


def structural_jacobian(problem: Problem, x=None, rank_tolerance: float = DEFAULT_RANK_TOLERANCE):
    """The Jacobian with the residual-driven part along each symmetry direction removed, the
    symmetry directions as (name, v) pairs, and an orthonormal basis of J's own null space.

    The matrix is returned as its R factor (at most n_unknowns rows, the same Gram matrix, hence
    the same singular values, right singular vectors and pivoted-QR order), so the analysis
    costs one QR of the tall Jacobian whatever the number of touches: the problem's
    :meth:`~.spec.Problem.factor`, which the solver and the covariance share."""
    x = problem.x0 if x is None else np.asarray(x)
    factor = problem.factor(x, triangular=True)
    symmetries = problem.symmetry_directions(x, problem.residual(x))
    n = problem.n_unknowns
    if len(symmetries) == 1:  # length scaling alone, g = degree r: the factor of [J | r] is that of [J | G]
        RJ, RG = factor.R, factor.z[:, None] * problem.formulation_rule.degree
    else:
        r, J = problem.residual_jacobian(x)
        R = np.linalg.qr(np.hstack([J, np.array([g for _, _, g in symmetries]).T]), mode="r")
        RJ, RG = R[:, :n], R[:, n:]
    _, s, Vt = np.linalg.svd(RJ)  # small (at most n_unknowns rows): all of Vt, also when rows < columns
    exact_null = Vt[numerical_rank(s, rank_tolerance):].T
    V = np.array([v - exact_null @ (exact_null.T @ v) for _, v, _ in symmetries]).T
    W = V @ np.linalg.pinv(V.T @ np.array([v for _, v, _ in symmetries]).T).T
    return RJ - RG @ W.T, [(name, v) for name, v, _ in symmetries], exact_null


def _format_direction(coefficients: np.ndarray, names: list[str]) -> str:
    """``"d3 - d2"``-style text for a null direction given in physical units."""
    c = coefficients / np.abs(coefficients).max()
    keep = np.flatnonzero(np.abs(c) > COEFFICIENT_CUTOFF)
    if c[keep[-1]] < 0:
        c = -c
    terms = sorted(keep, key=lambda j: (c[j] < 0, j))
    words = [names[j] if abs(abs(c[j]) - 1) < 1e-6 else f"{abs(c[j]):.3g} {names[j]}" for j in terms]
    return words[0] + "".join(f" {'-' if c[j] < 0 else '+'} {w}" for j, w in zip(terms[1:], words[1:]))


def _sparse_basis(null: np.ndarray) -> np.ndarray:
    """Rows spanning the same space as the columns of ``null``, in reduced row echelon form."""
    A = null.T.copy()
    row = 0
    for col in range(A.shape[1]):
        if row == len(A):
            break
        pivot = row + np.argmax(np.abs(A[row:, col]))
        if abs(A[pivot, col]) < 1e-9:
            continue
        A[[row, pivot]] = A[[pivot, row]]
        A[row] /= A[row, col]
        others = np.arange(len(A)) != row
        A[others] -= np.outer(A[others, col], A[row])
        row += 1
    return A[:row]


def analyze(problem: Problem, x=None, rank_tolerance: float | None = None) -> IdentifiabilityReport:
    """Rank, conditioning, observability indices, named null directions, scale observability and
    a minimal identifiable parameter set (QR with column pivoting, planes always free)."""
    tol = DEFAULT_RANK_TOLERANCE if rank_tolerance is None else rank_tolerance
    J, symmetries, exact_null = structural_jacobian(problem, x, tol)
    _, s, Vt = np.linalg.svd(J)
    rank = numerical_rank(s, tol)
    null = Vt[rank:].T
    names = problem.unknown_names
    directions = [_format_direction(row * problem.scale, names) for row in _sparse_basis(exact_null)]
    explained = [exact_null]
    scale_observable = True
    for k, (name, v) in enumerate(symmetries):
        if null.shape[1] and np.linalg.norm(null.T @ v) > (1 - 1e-6) * np.linalg.norm(v):
            scale_observable &= k != 0
            directions.append(name)
            explained.append(v[:, None] / np.linalg.norm(v))
    rest = project_out(null, np.hstack(explained))
    u, sv, _ = np.linalg.svd(rest, full_matrices=False)
    rest = u[:, sv > 1e-6]
    directions += [_format_direction(row * problem.scale, names) for row in _sparse_basis(rest)]
    k = problem.n_params
    Jp = project_out(J[:, :k], J[:, k:])
    # columns equal to rounding (d2 and d3 of parallel axes) tie: prefer the earlier parameter,
    # so the choice of what to hold at nominal does not flip between data sets
    tie_break = 1.0 - TIE_BREAK * np.arange(k)
    _, R, piv = scipy.linalg.qr(Jp * tie_break, mode="economic", pivoting=True)
    param_rank = numerical_rank(np.diag(R), tol)
    minimal = [problem.free_names[j] for j in sorted(piv[:param_rank])]
    sr = s[:rank]
    observability = {
        "O1": float(np.prod(sr ** (1.0 / rank)) / np.sqrt(problem.n_residuals)),
        "O2": float(sr[-1] / sr[0]),
        "O3": float(sr[-1]),
        "O4 (noise amplification)": float(sr[-1] ** 2 / sr[0]),
    }
    return IdentifiabilityReport(
        parameters=list(problem.free_names), unknowns=list(names), rank=rank, n_unknowns=len(names),
        n_residuals=problem.n_residuals, condition_number=float(sr[0] / sr[-1]), singular_values=[float(v) for v in s],
        observability=observability, unidentifiable=directions, scale_observable=scale_observable,
        minimal_set=minimal, fixed=[n for n in problem.free_names if n not in minimal])


def identifiable_problem(robot: Robot, planes: PlaneSet, touches: TouchSet, formulation: str, *, free="identifiable",
                         ridge=None, bounds=None, rank_tolerance: float | None = None
                         ) -> tuple[Problem, Problem, IdentifiabilityReport]:
    """The problem to solve, the all-free problem its free set is judged on (both on the same
    plane groups), and the analysis of the all-free problem.  ``free``: ``"identifiable"`` (the
    minimal identifiable set of that analysis), ``"all"``, or a list of parameter names."""
    full = Problem(robot, planes, touches, formulation, robot.parameter_names, None, None)
    report = analyze(full, rank_tolerance=rank_tolerance)
    if free == "identifiable":
        names = report.minimal_set
    elif free == "all":
        names = robot.parameter_names
    elif isinstance(free, str):
        raise InputError(f"free must be 'identifiable', 'all' or a list of names, got {free!r}", field="free")
    else:
        names = free
    problem = Problem(robot, planes, touches, formulation, list(names), ridge, bounds, full.groups)
    problem.start_from(full)
    return problem, full, report
