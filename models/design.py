"""Experiment design: which touches to record.  Candidate touches put the nominal tip on each
plane within the joint limits, reached by the probe approaching along the plane's normal
(:mod:`.approach`); from them a plan of N touches is chosen greedily, then refined by exchange,
for a criterion of the predicted covariance C of the identifiable parameter combinations under
the noise model (the Cramér–Rao bound of the weighted point-to-plane fit, plane unknowns as
nuisances): ``A`` its trace, ``D`` its log-determinant, ``E`` its largest eigenvalue, and on the
predicted tip error over a task region (configurations, by default spread over the joint limits)
``I`` its mean squared value, ``G`` its largest.  The tip error is taken after the alignment the
position metrics make (a translation, the unidentifiable directions, the length scale where no
gauge fixes it: :func:`aligned_tip_sensitivity`), so the region's tip sensitivities G_j give the
predicted tip variance trace(G_j C G_j') at each configuration.  Adding a touch is a rank-one
update of the inverse information, so every candidate's effect on the criterion is scored at
once (A, D, I exactly by formula, E and G exactly on a first-order shortlist).  Touches already
recorded (``given``) start the information; ``until_rms`` adds touches until the predicted tip
RMS over the region reaches a target."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from .approach import Request, approach_many, draw_starts
from .checks import shown
from .data import MIN_TOUCHES_PER_PLANE, PlaneSet, PlaneSpec, TouchSet
from .errors import InputError
from .identifiability import identified_basis, observability_indices, scale_observable
from .kinematics import Robot, tip_jacobian
from .noise import NoiseModel, theta_columns
from .numerics import project_out
from .problem import Problem

CRITERIA = ("A", "D", "E", "I", "G")
DEFAULT_CRITERION = "I"  # the user's criterion: the predicted tip error over the task region
TIP_CRITERIA = ("I", "G")  # the criteria on the region's predicted tip variance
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
G_SHORTLIST = 32  # candidates whose largest region variance is computed exactly per G step
RANDOM_DRAWS = 20  # random designs the plan is compared with
CANDIDATE_HEIGHTS = (5.0, 150.0)  # start heights above the plane of the candidates' approaches
# The default task region: configurations uniform within the joint limits, from a random stream
# of its own beside the candidates' (the same seed gives the same region whatever the planes).
REGION_CONFIGURATIONS = 200
REGION_STREAM = 1
MIN_REGION_CONFIGURATIONS = 10  # fewer cannot tell a tip error from the alignment's moves
MAX_REGION_CONFIGURATIONS = 100_000
UNTIL_RMS_CAP = 500  # touches ``until_rms`` adds at most where no count is given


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
    """Whitened information rows of touches: ``rows`` (M, r + k), the first ``r`` columns on the
    identifiable basis ``basis`` (n_params, r, scaled units; ``null`` the unidentifiable rest),
    the others nuisances; ``sigma`` each row's noise (its whitening)."""

    touches: TouchSet
    rows: np.ndarray
    r: int
    basis: np.ndarray
    null: np.ndarray
    sigma: np.ndarray
    problem: Problem

    def part(self, index) -> Information:
        """The rows of the touches ``index``, on the same basis."""
        return Information(
            self.touches.subset(index),
            self.rows[index],
            self.r,
            self.basis,
            self.null,
            self.sigma[index],
            self.problem,
        )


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
    V, null = identified_basis(problem)
    k = problem.n_params
    rows = np.hstack([residual_jacobian[:, :k] @ V, residual_jacobian[:, k:]]) / sigma[:, None]
    return Information(touches, rows, V.shape[1], V, null, sigma, problem)


def aligned_tip_sensitivity(
    robot: Robot,
    param_scale: np.ndarray,
    basis: np.ndarray,
    null: np.ndarray,
    scale_free: bool,
    q,
    align_q=None,
) -> np.ndarray:
    """The first-order tip error (N, 3, r) at the configurations ``q`` per unit of each
    identifiable combination ``basis`` (scaled units: parameters = ``param_scale`` times them),
    after the alignment the position metrics make (:mod:`planecal.experiments.alignment`), to
    first order, fitted on ``align_q`` (default ``q``): the least-squares fit over what plane data
    cannot fix, a translation of every tip, the unidentifiable directions ``null`` and, where
    ``scale_free``, the length scale (which scales every tip), removed.  The tip variance at
    configuration j of an estimate of covariance C is then trace(G_j C G_j')."""
    q = np.asarray(q, dtype=float)
    T, M = _tip_moves(robot, param_scale, basis, null, scale_free, q)
    if align_q is None:
        coefficients = np.linalg.lstsq(M, T, rcond=None)[0]
        G = T - M @ coefficients
    else:
        Ta, Ma = _tip_moves(robot, param_scale, basis, null, scale_free, align_q)
        G = T - M @ np.linalg.lstsq(Ma, Ta, rcond=None)[0]
    return G.reshape(len(q), 3, basis.shape[1])


def _tip_moves(robot, param_scale, basis, null, scale_free, q) -> tuple[np.ndarray, np.ndarray]:
    """The stacked tip sensitivities (3N, r) of the identifiable combinations at ``q`` and the
    alignment's moves (3N, m): translation, unidentifiable directions, the scale where free."""
    q = np.asarray(q, dtype=float)
    tips, J = tip_jacobian(robot, q)
    moves = [
        np.tile(np.eye(3), (len(q), 1)),
        (J @ (param_scale[:, None] * null)).reshape(-1, null.shape[1]),
    ]
    if scale_free:
        moves.append(tips.reshape(-1, 1))
    return (J @ (param_scale[:, None] * basis)).reshape(-1, basis.shape[1]), np.hstack(moves)


@dataclass
class Region:
    """The task region: configurations ``q`` (N, n) and their aligned tip sensitivities ``G``
    (N, 3, r, :func:`aligned_tip_sensitivity`); ``source`` says where the configurations are
    from."""

    q: np.ndarray
    G: np.ndarray
    source: str

    @functools.cached_property
    def W(self) -> np.ndarray:
        """The region's averaged tip-sensitivity matrix (r, r): mean of G_j' G_j."""
        return np.einsum("nki,nkj->ij", self.G, self.G) / len(self.G)

    @functools.cached_property
    def root(self) -> np.ndarray:
        """A factor L (r, r) of W = L L' (its eigenvectors times the roots of its eigenvalues)."""
        w, E = np.linalg.eigh(self.W)
        return E * np.sqrt(np.clip(w, 0.0, None))

    def mean_square(self, C: np.ndarray) -> float:
        """The predicted mean squared tip error over the region, trace(W C), for the covariance C
        (r, r) of the identifiable combinations."""
        return float(np.einsum("ij,ji->", self.W, C))

    def variances(self, C: np.ndarray) -> np.ndarray:
        """The predicted squared tip error at each configuration (N,): trace(G_j C G_j')."""
        return np.einsum("nki,ij,nkj->n", self.G, C, self.G)


def task_region(robot: Robot, info: Information, q=None, seed: int = 0, source=None) -> Region:
    """The task region of the configurations ``q`` (default: REGION_CONFIGURATIONS uniform within
    the joint limits, from the seed's region stream) on the basis of ``info``."""
    if q is None:
        q = draw_starts(robot, REGION_CONFIGURATIONS, np.random.default_rng((seed, REGION_STREAM)))
        source = source or (
            f"{REGION_CONFIGURATIONS} configurations spread over the joint limits (seed {seed})"
        )
    G = aligned_tip_sensitivity(
        robot,
        info.problem.param_scale,
        info.basis,
        info.null,
        not scale_observable(info.problem, info.basis),
        q,
    )
    return Region(np.asarray(q, dtype=float), G, source or f"{len(q)} configurations")


def criterion_value(F: np.ndarray, r: int, criterion: str, region: Region | None = None) -> float:
    """The criterion of the parameter block of F^-1 (inf where F is singular); I and G on the
    ``region``'s predicted tip variance."""
    try:
        C = np.linalg.inv(F)[:r, :r]
    except np.linalg.LinAlgError:
        return float("inf")
    eig = np.linalg.eigvalsh(C)
    if eig[0] <= 0:
        return float("inf")
    if criterion == "I":
        return region.mean_square(C)
    if criterion == "G":
        return float(region.variances(C).max())
    return float({"A": eig.sum(), "D": np.log(eig).sum(), "E": eig[-1]}[criterion])


def _scores(
    C: np.ndarray, U: np.ndarray, r: int, criterion: str, region: Region | None = None
) -> np.ndarray:
    """The criterion after adding each row of U to the design whose F^-1 is C (lower is better),
    up to a constant common to all rows.  E and G: exactly for the shortlist of rows that lower
    the largest eigenvalue (E) or the variance at the region's worst configuration (G) most to
    first order, inf for the others."""
    CU = U @ C  # (M, d): C u per row (C symmetric)
    denominator = 1.0 + np.einsum("md,md->m", CU, U)
    if criterion == "A":
        return -np.einsum("mi,mi->m", CU[:, :r], CU[:, :r]) / denominator
    if criterion == "I":  # trace(W C') = trace(W C) - (Cu)' W (Cu) / (1 + u' C u)
        along = CU[:, :r] @ region.root
        return -np.einsum("mi,mi->m", along, along) / denominator
    if criterion == "D":  # log det C_pp = log det D - log det F, D the nuisance block of F
        return _nuisance_gain(C, U, r) - np.log(denominator)
    if criterion == "G":
        base = region.variances(C[:r, :r])
        worst = region.G[np.argmax(base)]  # (3, r)
        gain = np.sum((CU[:, :r] @ worst.T) ** 2, axis=1) / denominator
        shortlist = np.argsort(-gain)[:G_SHORTLIST]
        G = region.G.reshape(-1, r)
        drop = (G @ CU[shortlist, :r].T) ** 2  # (3N, S)
        drop = drop.reshape(len(base), 3, -1).sum(axis=1) / denominator[shortlist]
        scores = np.full(len(U), np.inf)
        scores[shortlist] = (base[:, None] - drop).max(axis=0)
        return scores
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
    """A plan of touches and how it compares with random designs of as many touches (each after
    the ``given`` touches where there are): the criterion, the Cramér–Rao trace, the predicted tip
    RMS and maximum over the task region (``region``, in the robot's length unit) and the
    observability indices of the scaled identification Jacobian."""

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
    tip_rms: float
    tip_max: float
    random_tip_rms: float  # means over the random designs
    random_tip_max: float
    observability: dict[str, float]
    random_observability: dict[str, float]
    region: Region
    given: int = 0  # touches already recorded, the plan's starting information
    target_rms: float | None = None  # ``until_rms``: the predicted tip RMS to reach
    reached: bool | None = None


def choose(
    info: Information,
    count: int,
    criterion: str,
    minimum: int = MIN_TOUCHES_PER_PLANE,
    region: Region | None = None,
    given: Information | None = None,
    until: float | None = None,
) -> np.ndarray:
    """Greedy choice of ``count`` rows, at least ``minimum`` per plane (the ``given`` touches
    counted, their information the start), then exchange passes.  With ``until`` (a predicted
    tip RMS over ``region``) ``count`` is the cap: the greedy order runs until it reaches the
    target, and the fewest of its first touches that reach it after the exchange passes are
    chosen (a bisection over the count).  An InputError where ``count`` is too few for the
    planes or the unknowns, or the rows chosen leave an identifiable combination undetermined
    (its criterion is infinite)."""
    U, r = info.rows, info.r
    labels = info.touches.labels
    planes = list(dict.fromkeys(labels))
    given_rows = np.zeros((0, U.shape[1])) if given is None else given.rows
    given_labels = np.array([], dtype=labels.dtype) if given is None else given.touches.labels
    need = {label: max(0, minimum - int(np.sum(given_labels == label))) for label in planes}
    if count < sum(need.values()):
        recorded = f" besides the {len(given_rows)} given" if len(given_rows) else ""
        raise InputError(
            f"{count} touches{recorded} cannot give each of the {len(planes)} planes {minimum}",
            field="count",
        )
    if count + len(given_rows) < U.shape[1]:
        recorded = f" and the {len(given_rows)} given" if len(given_rows) else ""
        raise InputError(
            f"{count} touches{recorded} cannot determine the {r} identifiable parameter "
            f"combinations and {U.shape[1] - r} plane unknowns: plan at least "
            f"{U.shape[1] - len(given_rows)}",
            field="count",
        )
    F0 = given_rows.T @ given_rows
    ridge = START_RIDGE * np.mean(np.sum(U**2, axis=0))
    C = (
        np.linalg.inv(F0 + ridge * np.eye(U.shape[1]))
        if len(given_rows)
        else np.eye(len(F0)) / ridge
    )

    def best_of(C, pool, free):
        """The free candidate of ``pool`` (a mask) that the criterion prefers and its score, or
        (-1, inf) where the pool has none left."""
        idx = np.flatnonzero(free & pool)
        if not len(idx):
            return -1, np.inf
        scores = _scores(C, U[idx], r, criterion, region)
        k = int(np.argmin(scores))
        return int(idx[k]), scores[k]

    def tip_ms(index) -> float:
        return region.mean_square(np.linalg.inv(F0 + U[index].T @ U[index])[:r, :r])

    everywhere = np.ones(len(U), bool)
    mandatory = [label for label in planes for _ in range(need[label])]
    floor = max(len(mandatory), U.shape[1] - len(given_rows))  # before the target may stop it
    order: list[int] = []
    free = np.ones(len(U), bool)
    for label in mandatory + [None] * (count - len(mandatory)):
        best, _ = best_of(C, labels == label if label is not None else everywhere, free)
        C, free[best] = _add(C, U[best]), False
        order.append(best)
        if until is not None and len(order) >= floor:
            if region.mean_square(C[:r, :r]) <= until**2:
                break
    if not np.isfinite(criterion_value(F0 + U[order].T @ U[order], r, criterion, region)):
        raise InputError(
            f"the {len(order)} touches chosen from {len(U)} candidates do not determine every "
            "identifiable parameter combination: plan more touches or give more candidates",
            field="count",
        )

    def exchanged(chosen: list[int]) -> list[int]:
        """``chosen`` after the exchange passes (each swap lowers the criterion)."""
        chosen = list(chosen)
        free = np.ones(len(U), bool)
        free[chosen] = False
        C = np.linalg.inv(F0 + U[chosen].T @ U[chosen])
        for _ in range(EXCHANGE_PASSES):
            swapped = False
            for slot in range(len(chosen)):
                i = chosen[slot]
                if U[i] @ C @ U[i] > 1.0 - 1e-9:  # the design without touch i is singular
                    continue
                on_plane = np.sum(labels[chosen] == labels[i]) + np.sum(given_labels == labels[i])
                without = _add(C, U[i], -1.0)
                pool = labels == labels[i] if on_plane <= minimum else everywhere
                j, score = best_of(without, pool, free)
                kept = _scores(without, U[i : i + 1], r, criterion, region)[0]
                if j >= 0 and score < kept - 1e-12 * abs(score):
                    C, chosen[slot] = _add(without, U[j]), j
                    free[i], free[j], swapped = True, False, True
            if not swapped:
                break
        return chosen

    if until is None or tip_ms(order) > until**2:
        return np.array(exchanged(order), dtype=int)
    # the fewest first touches of the greedy order that reach the target after the exchange
    # (an exchange for another criterion than I may raise the tip RMS: the greedy touches stand)
    low, high, found = floor, len(order), order
    while low < high:
        middle = (low + high) // 2
        trial = exchanged(order[:middle])
        if np.isfinite(criterion_value(F0 + U[trial].T @ U[trial], r, criterion, region)) and (
            tip_ms(trial) <= until**2
        ):
            high, found = middle, trial
        else:
            low = middle + 1
    if len(found) == len(order):
        trial = exchanged(order)
        found = trial if tip_ms(trial) <= until**2 else order
    return np.array(found, dtype=int)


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


def observability(info: Information, index, given: Information | None = None) -> dict[str, float]:
    """Observability indices O1-O4 (:func:`.identifiability.analyze`'s, of the robot block) of the
    scaled identification Jacobian of the touches ``index`` of ``info`` (after the ``given``
    ones): its rows unwhitened, the plane unknowns projected out, on the identifiable basis."""
    rows = info.rows[index] * info.sigma[index, None]
    if given is not None and len(given.rows):
        rows = np.vstack([given.rows * given.sigma[:, None], rows])
    s = np.linalg.svd(project_out(rows[:, : info.r], rows[:, info.r :]), compute_uv=False)
    return observability_indices(s, len(rows))


def _checked_given(given, poses: dict, n_joints: int) -> TouchSet:
    if not isinstance(given, TouchSet):
        raise InputError(
            f"expected a TouchSet of the touches already recorded, got {type(given).__name__}",
            field="given",
        )
    if given.q.ndim != 2 or given.q.shape[1] != n_joints:
        raise InputError(
            f"the given touches have {given.q.shape[-1]} joints, the robot {n_joints}",
            file=given.source,
            field="given",
        )
    if not np.all(np.isfinite(given.q)):
        raise InputError("the given touches hold a reading that is not finite", field="given")
    unknown = [label for label in given.plane_labels if label not in poses]
    if unknown:
        raise InputError(
            f"the given touches are on plane {unknown[0]!r}, which the planes do not define "
            f"(defined: {', '.join(poses)})",
            file=given.source,
            field="given",
        )
    return given


def _checked_region(region, n_joints: int, file=None) -> np.ndarray:
    """The task region's configurations as an array (N, n_joints) of finite readings, their
    number within the bounds; errors name ``file``, where the configurations were read from."""
    try:
        q = np.asarray(region, dtype=float)
    except (TypeError, ValueError):
        raise InputError(
            f"expected an array of configurations, got {shown(region)}", file=file, field="region"
        ) from None
    if q.ndim != 2 or q.shape[1] != n_joints:
        raise InputError(
            f"expected configurations of {n_joints} joints, one a row, got shape {q.shape}",
            file=file,
            field="region",
        )
    if not MIN_REGION_CONFIGURATIONS <= len(q) <= MAX_REGION_CONFIGURATIONS:
        raise InputError(
            f"expected {MIN_REGION_CONFIGURATIONS} to {MAX_REGION_CONFIGURATIONS} configurations "
            f"(fewer cannot tell a tip error from the alignment's translation), got {len(q)}",
            file=file,
            field="region",
        )
    if not np.all(np.isfinite(q)):
        raise InputError(
            "a configuration holds a reading that is not finite", file=file, field="region"
        )
    return q


def plan_touches(
    robot: Robot,
    planes: PlaneSet,
    count: int,
    noise: NoiseModel,
    criterion: str = DEFAULT_CRITERION,
    candidates: int = DEFAULT_CANDIDATES,
    seed: int = 0,
    poses=None,
    *,
    region=None,
    region_source: str | None = None,
    region_file=None,
    given: TouchSet | None = None,
    until_rms: float | None = None,
) -> Plan:
    """Plan ``count`` touches on ``planes`` for the criterion, from ``candidates`` candidate
    touches spread evenly over the planes.  ``poses`` ({label: (unit normal, offset)}) places the
    candidates; default: the normals and offsets of ``planes``.  The information assumes the
    calibration estimates every offset (normals as ``planes`` gives them, gauges as it has them).
    ``region``: the task region's configurations (N, n) for I, G and the predicted tip RMS
    (default: spread over the joint limits), ``region_source`` saying where they are from and
    ``region_file`` the file they were read from, named by their errors; ``given``: touches
    already recorded, whose information the plan starts from; ``until_rms``: add touches,
    ``count`` at most, until the predicted tip RMS over the region reaches it (``reached`` says
    whether it did)."""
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
    given = None if given is None else _checked_given(given, poses, robot.n_joints)
    if region is not None:
        region = _checked_region(region, robot.n_joints, region_file)
        region_source = region_source or f"{len(region)} configurations given"
    rng = np.random.default_rng(seed)
    shares = [candidates // len(poses) + (k < candidates % len(poses)) for k in range(len(poses))]
    q = [
        plane_candidates(robot, n, c, share, rng)
        for (n, c), share in zip(poses.values(), shares, strict=True)
    ]
    labels = np.concatenate(
        [np.full(len(block), label) for label, block in zip(poses, q, strict=True)]
    )
    everything = TouchSet(labels, np.vstack(q), "candidate touches")
    if given is not None:
        everything = TouchSet(
            np.concatenate([labels, given.labels]).astype(str),
            np.vstack([everything.q, given.q]),
            "candidate touches",
        )
    both = information(robot, planes, everything, noise)
    info = both.part(np.arange(len(labels)))
    recorded = None if given is None else both.part(np.arange(len(labels), len(everything)))
    task = task_region(robot, both, region, seed, region_source)
    chosen = np.sort(choose(info, count, criterion, region=task, given=recorded, until=until_rms))
    F0 = 0.0 if recorded is None else recorded.rows.T @ recorded.rows
    F = F0 + info.rows[chosen].T @ info.rows[chosen]
    draws = [random_choice(labels, len(chosen), rng) for _ in range(RANDOM_DRAWS)]
    random_F = [F0 + info.rows[d].T @ info.rows[d] for d in draws]
    eig, vec = np.linalg.eigh(np.linalg.inv(F)[: info.r, : info.r])
    tip_rms, tip_max = (np.sqrt(criterion_value(F, info.r, c, task)) for c in TIP_CRITERIA)
    random_tips = np.array(
        [[np.sqrt(criterion_value(G, info.r, c, task)) for c in TIP_CRITERIA] for G in random_F]
    )
    random_indices = [observability(info, d, recorded) for d in draws]
    return Plan(
        info.touches.subset(chosen),
        chosen,
        criterion,
        criterion_value(F, info.r, criterion, task),
        np.array([criterion_value(G, info.r, criterion, task) for G in random_F]),
        criterion_value(F, info.r, "A"),
        float(np.mean([criterion_value(G, info.r, "A") for G in random_F])),
        (float(eig[-1] / eig.sum()), info.basis @ vec[:, -1]),
        scale_observable(info.problem, info.basis),
        candidates,
        float(tip_rms),
        float(tip_max),
        float(np.mean(random_tips[:, 0])),
        float(np.mean(random_tips[:, 1])),
        observability(info, chosen, recorded),
        {k: float(np.mean([d[k] for d in random_indices])) for k in random_indices[0]},
        task,
        0 if given is None else len(given),
        until_rms,
        None if until_rms is None else bool(tip_rms <= until_rms),
    )
