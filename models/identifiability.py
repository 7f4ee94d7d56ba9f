"""Identifiability of a plane-constraint problem: what the data can and cannot determine.

Along a symmetry direction v of the problem (uniform length scaling; for normal-consistency a base
rotation) J v = g(r) exactly, so away from a consistent point J looks "near-null" there by the
residual, not the data's geometry.  The analysis removes that part and takes the SVD of what
remains, the structure at a consistent point; :func:`identifiable_problem` builds the problem on
the minimal identifiable parameter set it picks.  Given the noise of one residual, a direction of
the robot block whose predicted standard deviation exceeds its prior scale
(:class:`.priors.PriorScales`) is weakly identified: the prior knows it better than the touches, so
:func:`weak_parameters` holds it at nominal.
"""

from __future__ import annotations

import re
import weakref
from dataclasses import asdict, dataclass

import numpy as np

from .data import PlaneSet, TouchSet
from .errors import InputError
from .kinematics import Robot
from .numerics import numerical_rank, pivoted_qr, project_out
from .planes import plane_groups
from .priors import PriorScales
from .problem import Problem

DEFAULT_RANK_TOLERANCE = 1e-8
COEFFICIENT_CUTOFF = 1e-6
TIE_BREAK = 1e-10
PIVOT_CUTOFF = 1e-6  # smallest pivot of a null basis' row echelon form (entries <= 1)
WEAK_TERM_CUTOFF = 0.05  # terms of a weak direction below this share of its largest are not named
STRUCTURAL_MEMO = 4  # structural Jacobians remembered per problem
SHOWN_DIRECTIONS = 8  # directions a text summary lists (the JSON and the report list them all)
SHOWN_TERMS = 3  # terms of a direction a text summary shows, the largest
_STRUCTURAL: weakref.WeakKeyDictionary[Problem, dict] = weakref.WeakKeyDictionary()


@dataclass
class WeakDirection:
    """A direction of the robot block that the touches determine worse than the prior:
    ``sigma`` is its predicted standard deviation in prior scales (> 1)."""

    direction: str
    sigma: float


@dataclass
class WeakParameter:
    """A parameter held at nominal because its predicted standard deviation exceeds its prior
    scale (both in the robot's units: its length unit or rad)."""

    name: str
    sigma: float
    prior: float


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
    parameter_rank: int
    n_parameters: int
    n_plane_unknowns: int
    robot_observability: dict[str, float]
    noise: float | None
    weak: list[WeakDirection]

    @property
    def n_identified(self) -> int:
        """Directions of the robot block the touches determine better than the prior (all of the
        parameter rank when no noise level is known)."""
        return self.parameter_rank - len(self.weak)

    @property
    def n_unidentifiable(self) -> int:
        """Directions of the robot block the touches cannot determine at all: its null space.  With
        :attr:`n_identified` and the weak ones they add up to the robot parameters; each is one of
        :attr:`unidentifiable` (which also names any the plane unknowns leave alone)."""
        return self.n_parameters - self.parameter_rank

    @property
    def n_weak(self) -> int | None:
        """Directions of the robot block known better from the prior than from the touches at
        :attr:`noise` (None where no noise level is known: not judged)."""
        return None if self.noise is None else len(self.weak)

    def counts_text(self) -> str:
        """The robot block three ways, as ``planecal identifiability`` and the calibration summary
        both print it: the counts add up to the robot's parameters."""
        weak = (
            f"{self.n_weak} weakly identified"
            if self.n_weak is not None
            else "weakly identified not judged (no noise level)"
        )
        return (
            f"identified {self.n_identified} of the {self.n_parameters} robot parameters' "
            f"directions, {weak}, {self.n_unidentifiable} unidentifiable (the robot as given, "
            "every parameter free, plane unknowns eliminated)"
        )

    def to_dict(self) -> dict:
        """The analysis as plain data, with the three counts of :meth:`counts_text`."""
        return {
            **asdict(self),
            "n_identified": self.n_identified,
            "n_weak": self.n_weak,
            "n_unidentifiable": self.n_unidentifiable,
        }

    def summary(self, shown: int | None = None, more: str = "") -> str:
        """The analysis as text; ``shown``: list at most that many unidentifiable and weak
        directions, each by its largest terms (:func:`short_direction`), and count the rest,
        saying ``more`` (where to find them all)."""
        lines = [
            f"{self.n_residuals} residuals, {self.n_unknowns} unknowns ({len(self.parameters)} "
            f"robot parameters + {self.n_unknowns - len(self.parameters)} plane parameters)",
            f"numerical rank {self.rank} of {self.n_unknowns}; condition number "
            f"{self.condition_number:.3g} (of the identifiable part: largest / smallest of the "
            "first `rank` singular values)",
            "observability: " + ", ".join(f"{k} = {v:.3g}" for k, v in self.observability.items()),
            f"robot block (plane unknowns eliminated): rank {self.parameter_rank} of "
            f"{self.n_parameters} parameters; observability "
            + ", ".join(f"{k} = {v:.3g}" for k, v in self.robot_observability.items()),
            self.counts_text(),
            "length scale: "
            + (
                "observable"
                if self.scale_observable
                else "NOT observable (no gauge or known plane offset fixes it)"
            ),
        ]
        if self.unidentifiable:
            lines.append(
                f"{unidentifiable_heading(self)} (held at nominal by the default free set):"
            )
            lines += listed(self.unidentifiable, shown, more=more)
            lines.append("parameters held at nominal: " + ", ".join(self.fixed))
        else:
            lines.append("every parameter is identifiable")
        if self.noise is None:
            lines.append("weakly identified directions: not judged (no noise level known)")
        elif self.weak:
            lines.append(
                f"{len(self.weak)} weakly identified directions (predicted sigma above the prior "
                f"scale, residual noise {self.noise:.3g}; held at nominal by the default free set):"
            )
            lines += listed(
                [w.direction for w in self.weak],
                shown,
                [f": sigma {w.sigma:.3g} prior scales" for w in self.weak],
                more,
            )
        else:
            lines.append(f"no weakly identified direction (residual noise {self.noise:.3g})")
        return "\n".join(lines)


def unidentifiable_heading(report: IdentifiabilityReport) -> str:
    """``"10 unidentifiable directions"``: as many as :attr:`~IdentifiabilityReport.unidentifiable`
    names, and where that is more than the robot block's null space, how many of them the plane
    unknowns alone leave free."""
    n, robot = len(report.unidentifiable), report.n_unidentifiable
    text = f"{n} unidentifiable direction{'' if n == 1 else 's'}"
    if n > robot:
        text += f" ({robot} of the robot parameters, {n - robot} of the plane unknowns alone)"
    return text


def short_direction(text: str, terms: int = SHOWN_TERMS) -> str:
    """A direction (as :func:`_format_direction` writes it) by its ``terms`` largest terms by
    |coefficient|, largest first, with ``+ … (N terms)`` where some are cut: a 20-term combination
    stays readable on one line.  A text of no more terms, or a named direction (the length
    scale), is returned unchanged."""
    parts = re.split(r" ([+-]) ", text)
    if len(parts) <= 2 * terms - 1:
        return text
    signs = ["+", *parts[1::2]]
    words = parts[::2]

    def size(j: int) -> float:
        number = words[j].partition(" ")[0]
        try:
            return abs(float(number))
        except ValueError:  # no coefficient written: 1
            return 1.0

    top = sorted(range(len(words)), key=lambda j: -size(j))[:terms]  # stable: ties keep their order
    if signs[top[0]] == "-":  # a direction and its negative are one: lead with a plus
        signs = ["-" if sign == "+" else "+" for sign in signs]
    return (
        words[top[0]]
        + "".join(f" {signs[j]} {words[j]}" for j in top[1:])
        + f" + … ({len(words)} terms)"
    )


def listed(texts: list[str], shown: int | None = None, suffixes=None, more: str = "") -> list[str]:
    """``texts`` as indented list lines, each followed by its suffix; with ``shown``, only the
    first that many, each by its largest terms (:func:`short_direction`), then how many more and
    ``more`` (where they are all listed)."""
    suffixes = list(suffixes) if suffixes is not None else [""] * len(texts)
    if shown is None:
        return [f"  - {text}{suffix}" for text, suffix in zip(texts, suffixes, strict=True)]
    lines = [
        f"  - {short_direction(t)}{s}" for t, s in zip(texts[:shown], suffixes[:shown], strict=True)
    ]
    if len(texts) > shown:
        lines.append(f"  … and {len(texts) - shown} more" + (f" ({more})" if more else ""))
    return lines


def structural_jacobian(problem: Problem, x=None, rank_tolerance: float = DEFAULT_RANK_TOLERANCE):
    """The Jacobian with the residual-driven part along each symmetry direction removed, the
    symmetry directions as (name, v) pairs, and an orthonormal basis of J's own null space.

    The matrix is returned as its R factor (at most n_unknowns rows, the same Gram matrix, hence
    the same singular values, right singular vectors and pivoted-QR order), so the analysis
    costs one QR of the tall Jacobian whatever the number of touches: the problem's
    :meth:`~.spec.Problem.factor`, which the solver and the covariance share.  Remembered per
    problem for its last few (x, tolerance) (the analysis of a problem and its identified basis
    share one; the arrays are read-only)."""
    x = problem.x0 if x is None else np.asarray(x, dtype=float)
    memo = _STRUCTURAL.setdefault(problem, {})
    key = (x.tobytes(), float(rank_tolerance))
    if key not in memo:
        while len(memo) >= STRUCTURAL_MEMO:
            del memo[next(iter(memo))]
        memo[key] = found = _structural(problem, x, rank_tolerance)
        for array in (found[0], found[2], *(v for _, v in found[1])):
            array.flags.writeable = False
    return memo[key]


def _structural(problem: Problem, x: np.ndarray, rank_tolerance: float):
    factor = problem.factor(x, triangular=True)
    symmetries = problem.symmetry_directions(x, problem.residual(x))
    n = problem.n_unknowns
    if (
        len(symmetries) == 1
    ):  # length scaling alone, g = degree r: the factor of [J | r] is that of [J | G]
        RJ, RG = factor.R, factor.z[:, None] * problem.formulation_rule.degree
    else:
        r, J = problem.residual_jacobian(x)
        R = np.linalg.qr(np.hstack([J, np.array([g for _, _, g in symmetries]).T]), mode="r")
        RJ, RG = R[:, :n], R[:, n:]
    _, s, Vt = np.linalg.svd(
        RJ
    )  # small (at most n_unknowns rows): all of Vt, also when rows < columns
    exact_null = Vt[numerical_rank(s, rank_tolerance) :].T
    V = np.array([v - exact_null @ (exact_null.T @ v) for _, v, _ in symmetries]).T
    W = V @ np.linalg.pinv(V.T @ np.array([v for _, v, _ in symmetries]).T).T
    return RJ - RG @ W.T, [(name, v) for name, v, _ in symmetries], exact_null


def identified_basis(problem: Problem, rank_tolerance: float = DEFAULT_RANK_TOLERANCE):
    """Orthonormal bases (identified, unidentifiable) of the robot-parameter space (scaled units):
    the right singular vectors of the structural Jacobian's parameter block with the plane
    unknowns eliminated, split at the numerical rank."""
    J, _, _ = structural_jacobian(problem, problem.x0, rank_tolerance)
    k = problem.n_params
    Jp = project_out(J[:, :k], J[:, k:])
    _, s, Vt = np.linalg.svd(
        Jp, full_matrices=Jp.shape[0] < Jp.shape[1]
    )  # all of Vt, never a big U
    rank = numerical_rank(s, rank_tolerance)
    return Vt[:rank].T, Vt[rank:].T


def scale_observable(problem: Problem, identified: np.ndarray) -> bool:
    """Whether the uniform length scaling leaves the identified subspace (a gauge fixes it)."""
    lengths = problem.length_direction()[: problem.n_params]
    return bool(np.linalg.norm(identified.T @ lengths) > 1e-6 * np.linalg.norm(lengths))


def readable_name(unknown: str) -> str:
    """``"Z offset"`` for ``offset_Z+Z2`` (a plane group is named by its first plane),
    ``"Z tilt 1"`` for ``tilt1_Z``; a robot parameter's name unchanged."""
    for prefix, word in (("offset_", "offset"), ("tilt1_", "tilt 1"), ("tilt2_", "tilt 2")):
        if unknown.startswith(prefix):
            return f"{unknown[len(prefix) :].split('+')[0]} {word}"
    return unknown


def readable_names(problem: Problem) -> list[str]:
    return [readable_name(n) for n in problem.unknown_names]


def _format_direction(
    coefficients: np.ndarray, names: list[str], cutoff: float = COEFFICIENT_CUTOFF
) -> str:
    """``"d3 - d2"``-style text for a direction given in physical units (terms below ``cutoff``
    of the largest left out; a coefficient that rounds to 1 not written)."""
    c = coefficients / np.abs(coefficients).max()
    keep = np.flatnonzero(np.abs(c) > cutoff)
    if c[keep[-1]] < 0:
        c = -c
    terms = sorted(keep, key=lambda j: (c[j] < 0, j))
    words = [
        names[j] if f"{abs(c[j]):.3g}" == "1" else f"{abs(c[j]):.3g} {names[j]}" for j in terms
    ]
    return words[0] + "".join(
        f" {'-' if c[j] < 0 else '+'} {w}" for j, w in zip(terms[1:], words[1:], strict=True)
    )


def observability_indices(s: np.ndarray, n_residuals: int) -> dict[str, float]:
    """Observability indices O1-O4 of an identification Jacobian from its non-zero singular
    values: Borm & Menq's O1 and Sun & Hollerbach's O2-O4, larger meaning better determined.

    Parameters
    ----------
    s : ndarray
        The non-zero singular values, descending.
    n_residuals : int
        The Jacobian's rows (O1 is normalised by their root).

    Returns
    -------
    dict
        ``O1`` = (s1...sm)^(1/m) / sqrt(n_residuals), ``O2`` = smin / smax, ``O3`` = smin and
        ``O4 (noise amplification)`` = smin^2 / smax.
    """
    return {
        "O1": float(np.prod(s ** (1.0 / len(s))) / np.sqrt(n_residuals)),
        "O2": float(s[-1] / s[0]),
        "O3": float(s[-1]),
        "O4 (noise amplification)": float(s[-1] ** 2 / s[0]),
    }


def residual_sigma(problem: Problem, x) -> tuple[float, int]:
    """The residual-based noise estimate of a fit at ``x``, sqrt(|r|^2 / (N - n)), and its degrees
    of freedom N - n (sigma is NaN where they are not positive)."""
    r = problem.residual(x)
    dof = len(r) - problem.n_unknowns
    return (float(np.sqrt(r @ r / dof)) if dof > 0 else float("nan")), dof


@dataclass
class RobotBlock:
    """The robot block of a problem's structural Jacobian at one x with the plane unknowns
    eliminated, each column in units of its prior scale; those scales (the robot's units) and the
    readable names of the free parameters.  Computed once, judged at any noise level."""

    matrix: np.ndarray
    prior: np.ndarray
    names: list[str]


def robot_block(problem: Problem, x=None, priors: PriorScales | None = None) -> RobotBlock:
    """:class:`RobotBlock` of ``problem`` at ``x`` (default x0) against ``priors`` (default
    :class:`.priors.PriorScales`): one structural Jacobian."""
    return _whiten(problem, structural_jacobian(problem, x)[0], priors)


def _whiten(problem: Problem, J: np.ndarray, priors: PriorScales | None) -> RobotBlock:
    k = problem.n_params
    prior = (priors or PriorScales()).per_parameter(problem.robot)[problem.free_index]
    return RobotBlock(
        project_out(J[:, :k], J[:, k:]) * (prior / problem.param_scale),
        prior,
        readable_names(problem)[:k],
    )


@dataclass
class Classification:
    """The free parameters' directions split three ways (see the module text)."""

    n_identified: int
    weak: list[WeakDirection]
    n_unidentifiable: int


def classify(
    block: RobotBlock, noise: float, rank_tolerance: float = DEFAULT_RANK_TOLERANCE
) -> Classification:
    """Identified / weakly identified (weakest first) / unidentifiable directions of the free
    parameters of ``block`` (:func:`robot_block`), with ``noise`` per residual."""
    if not block.names:
        return Classification(0, [], 0)
    _, s, Vt = np.linalg.svd(block.matrix)
    rank = numerical_rank(s, rank_tolerance)
    weak = [
        WeakDirection(
            _format_direction(Vt[j] * block.prior, block.names, WEAK_TERM_CUTOFF),
            float(noise / s[j]),
        )
        for j in range(rank - 1, -1, -1)
        if noise > s[j]
    ]
    return Classification(rank - len(weak), weak, len(block.names) - rank)


def weak_parameters(block: RobotBlock, noise: float) -> list[WeakParameter]:
    """Free parameters of ``block`` (:func:`robot_block` of a minimal identifiable set) to hold at
    nominal so that no direction of those left is weakly identified (``noise`` per residual):
    while one is, the parameter with the largest predicted standard deviation relative to its
    prior scale (the others free) is held, and the rest judged again."""
    keep, held = list(range(len(block.names))), []
    while keep:
        _, s, Vt = np.linalg.svd(block.matrix[:, keep], full_matrices=False)
        if noise <= s[-1]:
            break
        ratio = noise * np.sqrt(((Vt / s[:, None]) ** 2).sum(axis=0))
        worst = int(np.argmax(ratio))
        j = keep.pop(worst)
        held.append(
            WeakParameter(
                block.names[j], float(ratio[worst] * block.prior[j]), float(block.prior[j])
            )
        )
    return held


def _orthonormal(A: np.ndarray) -> np.ndarray:
    """An orthonormal basis of the column space of ``A`` (singular values above 1e-6)."""
    u, sv, _ = np.linalg.svd(A, full_matrices=False)
    return u[:, sv > 1e-6]


def _sparse_basis(null: np.ndarray) -> np.ndarray:
    """Rows spanning the same space as the orthonormal columns of ``null``, in reduced row echelon
    form.  A pivot must reach PIVOT_CUTOFF: the basis is known only to about the rank tolerance,
    and dividing by an entry at that level would blow its rounding up until every row reads as
    the same few terms."""
    A = null.T.copy()
    row = 0
    for col in range(A.shape[1]):
        if row == len(A):
            break
        pivot = row + np.argmax(np.abs(A[row:, col]))
        if abs(A[pivot, col]) < PIVOT_CUTOFF:
            continue
        A[[row, pivot]] = A[[pivot, row]]
        A[row] /= A[row, col]
        others = np.arange(len(A)) != row
        A[others] -= np.outer(A[others, col], A[row])
        row += 1
    return A[:row]


def analyze(
    problem: Problem,
    x=None,
    rank_tolerance: float | None = None,
    noise: float | None = None,
    priors: PriorScales | None = None,
    held=(),
) -> IdentifiabilityReport:
    """Rank, conditioning, observability indices (of all unknowns and of the robot block), named
    null directions, scale observability, a minimal identifiable parameter set (QR with column
    pivoting, planes always free, never one of ``held``) and, given the ``noise`` of one residual,
    the weakly identified directions (against ``priors``, default :class:`.priors.PriorScales`)."""
    tol = DEFAULT_RANK_TOLERANCE if rank_tolerance is None else rank_tolerance
    J, symmetries, exact_null = structural_jacobian(problem, x, tol)
    _, s, Vt = np.linalg.svd(J)
    rank = numerical_rank(s, tol)
    null = Vt[rank:].T
    names = readable_names(problem)
    named, scale_observable = [], True
    for k, (name, v) in enumerate(symmetries):
        if null.shape[1] and np.linalg.norm(null.T @ v) > (1 - 1e-6) * np.linalg.norm(v):
            scale_observable &= k != 0
            named.append((name, v / np.linalg.norm(v)))
    # one basis vector per null direction: a named symmetry that J itself leaves null (at a
    # consistent point) is listed by its name, not also among the exact null directions
    exact = exact_null
    inside = [v for _, v in named if np.linalg.norm(v - exact @ (exact.T @ v)) < 1e-6]
    if inside:
        exact = _orthonormal(project_out(exact, np.array(inside).T))
    explained = np.hstack([exact, *(v[:, None] for _, v in named)])
    rest = _orthonormal(project_out(null, _orthonormal(explained)))
    directions = [
        *(_format_direction(row * problem.scale, names) for row in _sparse_basis(exact)),
        *(name for name, _ in named),
        *(_format_direction(row * problem.scale, names) for row in _sparse_basis(rest)),
    ]
    k = problem.n_params
    Jp = project_out(J[:, :k], J[:, k:])
    sp = np.linalg.svd(Jp, compute_uv=False)
    # columns equal to rounding (d2 and d3 of parallel axes) tie: prefer the earlier parameter,
    # so the choice of what to hold at nominal does not flip between data sets
    candidates = np.array(
        [j for j, name in enumerate(problem.free_names) if name not in held], dtype=int
    )
    tie_break = 1.0 - TIE_BREAK * np.arange(len(candidates))
    R, piv = pivoted_qr(Jp[:, candidates] * tie_break)
    minimal = [
        problem.free_names[j] for j in sorted(candidates[piv[: numerical_rank(np.diag(R), tol)]])
    ]
    param_rank = numerical_rank(sp, tol)
    sr = s[:rank]
    weak = [] if noise is None else classify(_whiten(problem, J, priors), noise, tol).weak
    return IdentifiabilityReport(
        parameters=list(problem.free_names),
        unknowns=list(problem.unknown_names),
        rank=rank,
        n_unknowns=len(names),
        n_residuals=problem.n_residuals,
        condition_number=float(sr[0] / sr[-1]),
        singular_values=[float(v) for v in s],
        observability=observability_indices(sr, problem.n_residuals),
        unidentifiable=directions,
        scale_observable=scale_observable,
        minimal_set=minimal,
        fixed=[n for n in problem.free_names if n not in minimal],
        parameter_rank=param_rank,
        n_parameters=k,
        n_plane_unknowns=len(names) - k,
        robot_observability=observability_indices(sp[:param_rank], problem.n_residuals),
        noise=noise,
        weak=weak,
    )


def identifiable_problem(
    robot: Robot,
    planes: PlaneSet,
    touches: TouchSet,
    formulation: str,
    *,
    free="identifiable",
    ridge=None,
    bounds=None,
    rank_tolerance: float | None = None,
    held=(),
    noise=None,
    tips=None,
) -> tuple[Problem, Problem, IdentifiabilityReport]:
    """The problem to solve, the all-free problem its free set is judged on (both on the same
    plane groups), and the analysis of the all-free problem.  ``free``: ``"identifiable"`` (the
    minimal identifiable set of that analysis), ``"all"``, or a list of parameter names.
    ``held``: parameters the parameterisation holds at nominal (e.g. Hayati's d, see
    :mod:`.parallel_axes`): analysed with the rest (scaling every length is a symmetry only with
    them), but left out of "identifiable" and "all".  ``noise``: the :class:`.noise.NoiseModel` a
    weighted formulation weighs by; ``tips``: the touches' tips with ``robot``, where known (the
    plane groups start from them)."""
    every = [n for n in robot.parameter_names if n not in held]
    groups = None if tips is None else plane_groups(robot, planes, touches, tips)
    full = Problem(
        robot, planes, touches, formulation, robot.parameter_names, None, None, groups, noise
    )
    report = analyze(full, rank_tolerance=rank_tolerance, held=held)
    if free == "identifiable":
        names = report.minimal_set
    elif free == "all":
        names = every
    elif isinstance(free, str):
        raise InputError(
            f"free must be 'identifiable', 'all' or a list of names, got {free!r}", field="free"
        )
    else:
        names = free
    problem = Problem(
        robot, planes, touches, formulation, list(names), ridge, bounds, full.groups, noise
    )
    problem.start_from(full)
    return problem, full, report
