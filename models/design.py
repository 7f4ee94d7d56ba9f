"""Experiment design: which touches to record.  Candidate touches put the nominal tip on each
plane within the joint limits, reached by the probe approaching along the plane's normal
(:mod:`.approach`); from them a plan of N touches is chosen greedily, then refined by exchange,
for a criterion of the predicted covariance of the identifiable parameter combinations under the
noise model (the Cramér–Rao bound of the weighted point-to-plane fit, plane unknowns as
nuisances): ``A`` its trace, ``D`` its log-determinant, ``E`` its largest eigenvalue.  Adding a
touch is a rank-one update of the inverse information, so every candidate's effect on the
criterion is scored at once (A, D exactly by formula, E by a batched eigenvalue solve)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .approach import Request, approach_many, draw_starts
from .data import MIN_TOUCHES_PER_PLANE, PlaneSet, PlaneSpec, TouchSet
from .errors import InputError
from .identifiability import identified_basis, scale_observable
from .kinematics import Robot, tip_jacobian
from .noise import NoiseModel, theta_columns
from .problem import Problem

CRITERIA = ("A", "D", "E")
DESIGNS = ("random", *CRITERIA)  # how a simulated experiment chooses its calibration touches
DEFAULT_CANDIDATES = 1000
# Bounds on a plan's size, checked before any candidate is placed: the candidates' approaches and
# information rows grow with their number, and every step of the plan scores every candidate;
# no cell records more touches than this by plan.
MAX_CANDIDATES = 100_000
MAX_PLANNED_TOUCHES = 10_000
EXCHANGE_PASSES = 2
START_RIDGE = (
    1e-9  # F starts at this fraction of the mean candidate information (keeps it invertible)
)
E_SHORTLIST = 32  # candidates whose largest eigenvalue is computed exactly per E step
RANDOM_DRAWS = 20  # random designs the plan is compared with
CANDIDATE_HEIGHTS = (5.0, 150.0)  # start heights above the plane of the candidates' approaches


def plane_candidates(
    robot: Robot, normal, offset: float, count: int, rng, attempts: int = 200
) -> np.ndarray:
    """``count`` configurations (count, n) whose nominal tip lies on the plane, reached along the
    normal from a random start above it, within the joint limits."""
    n, found = np.asarray(normal, dtype=float) / np.linalg.norm(normal), []
    for _ in range(attempts):
        starts = draw_starts(robot, max(64, 2 * count), rng)
        q0, dq, s = approach_many(robot, [Request(robot, n, offset, starts, CANDIDATE_HEIGHTS)])[0]
        found.append(q0 + s[:, None] * dq)
        if sum(map(len, found)) >= count:
            return np.concatenate(found)[:count]
    raise InputError(
        f"found only {sum(map(len, found))} of {count} reachable touches on the plane n={normal}, "
        f"offset {offset}: is it inside the workspace?",
        field="planes",
    )


def placed_planes(planes: PlaneSet) -> dict[str, tuple[np.ndarray, float]]:
    """Each plane's (unit normal, offset): the planner needs both to place candidates."""
    missing = [label for label, p in planes.planes.items() if p.normal is None or p.offset is None]
    if missing:
        raise InputError(
            f"planning needs each plane's normal and (approximate) offset to place touches on it; "
            f"{', '.join(missing)} lack one",
            file=planes.source,
            field=f"planes.{missing[0]}",
        )
    return {
        label: (np.asarray(p.normal, dtype=float), float(p.offset))
        for label, p in planes.planes.items()
    }


def estimated_offsets(planes: PlaneSet) -> PlaneSet:
    """The planes as the calibration will see them: normals as given, offsets to be estimated."""
    return PlaneSet(
        {label: PlaneSpec(label, p.normal, None) for label, p in planes.planes.items()},
        planes.gauges,
        planes.source,
    )


@dataclass
class Information:
    """Whitened information rows of candidate touches: ``rows`` (M, r + k), the first ``r``
    columns on the identifiable basis ``basis`` (n_params, r, scaled units), the rest nuisances."""

    touches: TouchSet
    rows: np.ndarray
    r: int
    basis: np.ndarray
    problem: Problem


def information(
    robot: Robot, planes: PlaneSet, touches: TouchSet, noise: NoiseModel
) -> Information:
    """The information rows of ``touches`` on the nominal ``robot`` (offsets estimated)."""
    problem = Problem(
        robot,
        estimated_offsets(planes),
        touches,
        "point-to-plane",
        robot.parameter_names,
        None,
        None,
    )
    tips, J = tip_jacobian(robot, touches.q)
    _, residual_jacobian = problem.residual_jacobian_at_tips(problem.x0, tips, J)
    normals = np.array([g.normal for g in problem.groups])[
        problem.formulation_rule.layout.touch_group
    ]
    sigma = np.sqrt(noise.variance(J[:, :, theta_columns(robot)], normals))
    V, _ = identified_basis(problem)
    k = problem.n_params
    rows = np.hstack([residual_jacobian[:, :k] @ V, residual_jacobian[:, k:]]) / sigma[:, None]
    return Information(touches, rows, V.shape[1], V, problem)


def criterion_value(F: np.ndarray, r: int, criterion: str) -> float:
    """The criterion of the parameter block of F^-1 (inf where F is singular)."""
    try:
        C = np.linalg.inv(F)[:r, :r]
    except np.linalg.LinAlgError:
        return float("inf")
    eig = np.linalg.eigvalsh(C)
    if eig[0] <= 0:
        return float("inf")
    return float({"A": eig.sum(), "D": np.log(eig).sum(), "E": eig[-1]}[criterion])


def _scores(C: np.ndarray, U: np.ndarray, r: int, criterion: str) -> np.ndarray:
    """The criterion after adding each row of U to the design whose F^-1 is C (lower is better),
    up to a constant common to all rows.  E: exactly for the E_SHORTLIST rows that lower the
    largest eigenvalue most to first order, inf for the others."""
    CU = U @ C  # (M, d): C u per row (C symmetric)
    denominator = 1.0 + np.einsum("md,md->m", CU, U)
    if criterion == "A":
        return -np.einsum("mi,mi->m", CU[:, :r], CU[:, :r]) / denominator
    if criterion == "D":  # log det C_pp = log det D - log det F, D the nuisance block of F
        return _nuisance_gain(C, U, r) - np.log(denominator)
    top = np.linalg.eigh(C[:r, :r])[1][:, -1]
    shortlist = np.argsort(-((CU[:, :r] @ top) ** 2) / denominator)[:E_SHORTLIST]
    W = CU[shortlist, :r]
    block = C[:r, :r][None] - np.einsum("mi,mj->mij", W, W) / denominator[shortlist, None, None]
    scores = np.full(len(U), np.inf)
    scores[shortlist] = np.linalg.eigvalsh(block)[:, -1]
    return scores


def _nuisance_gain(C: np.ndarray, U: np.ndarray, r: int) -> np.ndarray:
    """log(1 + u_o' D^-1 u_o) per row, D the nuisance block of F (= inverse of the Schur complement
    of C's parameter block)."""
    Coo, Cop, Cpp = C[r:, r:], C[r:, :r], C[:r, :r]
    D_inverse = Coo - Cop @ np.linalg.solve(Cpp, Cop.T)
    Uo = U[:, r:]
    return np.log1p(np.einsum("md,de,me->m", Uo, D_inverse, Uo))


def _add(C: np.ndarray, u: np.ndarray, sign: float = 1.0) -> np.ndarray:
    """F^-1 after adding (sign 1) or removing (sign -1) the row u (Sherman-Morrison)."""
    Cu = C @ u
    return C - sign * np.outer(Cu, Cu) / (1.0 + sign * u @ Cu)


@dataclass
class Plan:
    touches: TouchSet
    chosen: np.ndarray  # indices into the candidates
    criterion: str
    value: float
    random_values: np.ndarray
    crb_trace: float
    random_crb_trace: float
    largest_variance: tuple[
        float, np.ndarray
    ]  # (its share of the trace, direction in scaled parameter units)
    scale_observable: bool
    candidates: int


def choose(
    info: Information, count: int, criterion: str, minimum: int = MIN_TOUCHES_PER_PLANE
) -> np.ndarray:
    """Greedy choice of ``count`` rows, at least ``minimum`` per plane, then exchange passes; an
    InputError where ``count`` is too few for the planes or the unknowns, or the rows chosen
    leave an identifiable combination undetermined (its criterion is infinite)."""
    U, r = info.rows, info.r
    labels = info.touches.labels
    planes = list(dict.fromkeys(labels))
    if count < minimum * len(planes):
        raise InputError(
            f"{count} touches cannot give each of the {len(planes)} planes {minimum}",
            field="count",
        )
    if count < U.shape[1]:
        raise InputError(
            f"{count} touches cannot determine the {r} identifiable parameter combinations and "
            f"{U.shape[1] - r} plane unknowns: plan at least {U.shape[1]}",
            field="count",
        )
    C = np.eye(U.shape[1]) / (START_RIDGE * np.mean(np.sum(U**2, axis=0)))
    chosen: list[int] = []
    free = np.ones(len(U), bool)

    def best_of(C, pool):
        """The free candidate of ``pool`` (a mask) that the criterion prefers and its score, or
        (-1, inf) where the pool has none left."""
        idx = np.flatnonzero(free & pool)
        if not len(idx):
            return -1, np.inf
        scores = _scores(C, U[idx], r, criterion)
        k = int(np.argmin(scores))
        return int(idx[k]), scores[k]

    everywhere = np.ones(len(U), bool)
    for label in planes + [None] * (count - minimum * len(planes)):
        for _ in range(minimum if label is not None else 1):
            best, _ = best_of(C, labels == label if label is not None else everywhere)
            C, free[best] = _add(C, U[best]), False
            chosen.append(best)
    F = U[chosen].T @ U[chosen]
    if not np.isfinite(criterion_value(F, r, criterion)):
        raise InputError(
            f"the {count} touches chosen from {len(U)} candidates do not determine every "
            "identifiable parameter combination: plan more touches or give more candidates",
            field="count",
        )
    C = np.linalg.inv(F)
    for _ in range(EXCHANGE_PASSES):
        swapped = False
        for slot in range(len(chosen)):
            i = chosen[slot]
            if U[i] @ C @ U[i] > 1.0 - 1e-9:  # the design without touch i is singular: keep it
                continue
            at_minimum = np.sum(labels[chosen] == labels[i]) <= minimum
            without = _add(C, U[i], -1.0)
            j, score = best_of(without, labels == labels[i] if at_minimum else everywhere)
            kept = _scores(without, U[i : i + 1], r, criterion)[0]
            if j >= 0 and score < kept - 1e-12 * abs(score):
                C, chosen[slot] = _add(without, U[j]), j
                free[i], free[j], swapped = True, False, True
        if not swapped:
            break
    return np.array(chosen)


def random_choice(labels: np.ndarray, count: int, rng) -> np.ndarray:
    """A random design: ``count`` candidates spread evenly over the planes."""
    planes = list(dict.fromkeys(labels))
    shares = [count // len(planes) + (k < count % len(planes)) for k in range(len(planes))]
    return np.concatenate(
        [
            rng.choice(np.flatnonzero(labels == label), share, replace=False)
            for label, share in zip(planes, shares, strict=True)
        ]
    )


def plan_touches(
    robot: Robot,
    planes: PlaneSet,
    count: int,
    noise: NoiseModel,
    criterion: str = "A",
    candidates: int = DEFAULT_CANDIDATES,
    seed: int = 0,
    poses=None,
) -> Plan:
    """Plan ``count`` touches on ``planes`` for the criterion, from ``candidates`` candidate
    touches spread evenly over the planes.  ``poses`` ({label: (unit normal, offset)}) places the
    candidates; default: the normals and offsets of ``planes``.  The information assumes the
    calibration estimates every offset (normals as ``planes`` gives them, gauges as it has them)."""
    if criterion not in CRITERIA:
        raise InputError(
            f"unknown criterion {criterion!r} (choose from {', '.join(CRITERIA)})",
            field="criterion",
        )
    for name, value, bound in (
        ("count", count, MAX_PLANNED_TOUCHES),
        ("candidates", candidates, MAX_CANDIDATES),
    ):
        if value > bound:
            raise InputError(f"must be at most {bound}, got {value}", field=name)
    poses = placed_planes(planes) if poses is None else poses
    if candidates < count:
        raise InputError(f"{candidates} candidates cannot give {count} touches", field="candidates")
    rng = np.random.default_rng(seed)
    shares = [candidates // len(poses) + (k < candidates % len(poses)) for k in range(len(poses))]
    q = [
        plane_candidates(robot, n, c, share, rng)
        for (n, c), share in zip(poses.values(), shares, strict=True)
    ]
    labels = np.concatenate(
        [np.full(len(block), label) for label, block in zip(poses, q, strict=True)]
    )
    info = information(robot, planes, TouchSet(labels, np.vstack(q), "candidate touches"), noise)
    chosen = np.sort(choose(info, count, criterion))
    F = info.rows[chosen].T @ info.rows[chosen]
    random_F = [
        info.rows[d].T @ info.rows[d]
        for d in (random_choice(labels, count, rng) for _ in range(RANDOM_DRAWS))
    ]
    eig, vec = np.linalg.eigh(np.linalg.inv(F)[: info.r, : info.r])
    return Plan(
        info.touches.subset(chosen),
        chosen,
        criterion,
        criterion_value(F, info.r, criterion),
        np.array([criterion_value(G, info.r, criterion) for G in random_F]),
        criterion_value(F, info.r, "A"),
        float(np.mean([criterion_value(G, info.r, "A") for G in random_F])),
        (float(eig[-1] / eig.sum()), info.basis @ vec[:, -1]),
        scale_observable(info.problem, info.basis),
        candidates,
    )
