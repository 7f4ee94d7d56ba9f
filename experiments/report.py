"""The calibration report: identified errors with standard deviations, what the data cannot
identify and what would fix it, plane residuals before/after, k-fold cross-validated residuals on
held-out touches, the touches with the largest residuals, the back-end's status and times, and
figures.  :class:`Calibration` holds what a calibration run produced, :func:`build` computes the
report from it, :func:`summary` prints it short, :func:`write` writes ``report.md`` and PNG
figures."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planecal.models.data import MIN_TOUCHES_PER_PLANE, PlaneSet, TouchSet
from planecal.models.errors import InputError
from planecal.models.identifiability import DEFAULT_RANK_TOLERANCE, IdentifiabilityReport, structural_jacobian
from planecal.models.kinematics import TOOL_NAMES, Robot, tip_jacobian
from planecal.models.problem import Problem, build_problem
from planecal.models.robots import ANGLE_UNITS, write_atomically
from planecal.solvers import Result, Solver
from planecal.solvers.huber import MAD_TO_SIGMA, mad_sigma

from .metrics import plane_deviations, rms

MAX_SUSPECTS = 8
OUTLIER_SIGMAS = 4.0  # robust z-score above which a touch is a candidate false trigger
SCREEN_ROUNDS = 5
ADVICE_CONFIGURATIONS = 200
MOTION_TOLERANCE = 1e-3  # relative tip motion below which a direction "does not move the tip"
CV_SEED = 0


@dataclass
class Calibration:
    """Everything a calibration run produced: inputs, the problem solved, and the result."""

    robot: Robot
    planes: PlaneSet
    touches: TouchSet
    problem: Problem
    problem_all: Problem
    identifiability: IdentifiabilityReport
    solver: Solver
    result: Result
    sources: dict[str, str]


@dataclass
class ParameterRow:
    name: str
    nominal: float
    error: float
    std: float
    unit: str
    free: bool
    identifiable: bool
    note: str


@dataclass
class Direction:
    text: str
    advice: str


@dataclass
class Fold:
    n_train: int
    n_held: int
    status: str
    time: float
    rms_before: float
    rms_after: float


@dataclass
class CrossValidation:
    folds: list[Fold]
    held_before: np.ndarray  # per touch, its residual when held out (NaN where its fold was skipped)
    held_after: np.ndarray

    @property
    def rms_before(self) -> float:
        held = self.held_before[~np.isnan(self.held_before)]
        return rms(held) if len(held) else float("nan")

    @property
    def rms_after(self) -> float:
        held = self.held_after[~np.isnan(self.held_after)]
        return rms(held) if len(held) else float("nan")


@dataclass
class Findings:
    calibration: Calibration
    parameters: list[ParameterRow]
    sigma: float
    dof: int
    directions: list[Direction]
    before: np.ndarray
    after: np.ndarray
    cv: CrossValidation | None
    screened: np.ndarray  # residuals against a refit without the candidate false triggers
    flagged: np.ndarray  # candidate false triggers (bool per touch)
    robust_sigma: float
    refitted: bool  # whether the candidates were judged against refits without them (else in-sample)

    @property
    def judged(self) -> str:
        return "against a refit without them" if self.refitted else "in-sample, with no refit"

    @property
    def suspects(self) -> np.ndarray:
        """The flagged touches (largest first), then the largest other residuals, MAX_SUSPECTS at least."""
        flagged = np.flatnonzero(self.flagged)
        flagged = flagged[np.argsort(-np.abs(self.screened[flagged]))]
        others = [i for i in np.argsort(-np.abs(self.after)) if not self.flagged[i]]
        return np.concatenate([flagged, others[:max(0, MAX_SUSPECTS - len(flagged))]]).astype(int)

    @property
    def lines(self) -> np.ndarray:
        touches = self.calibration.touches
        return touches.lines if touches.lines is not None else np.arange(len(touches)) + 2

    @property
    def unit(self) -> str:
        return self.calibration.robot.length_unit


# -- computing ------------------------------------------------------------------------------------

def fitted_planes(robot: Robot, planes, touches: TouchSet) -> dict:
    """``{label: (normal, offset)}`` fitted to the touches' tips with ``robot`` (least squares; the
    planes file's known normals, offsets and gauges held)."""
    problem = build_problem(robot, planes, touches, "point-to-plane", free=[])
    return problem.planes_at(problem.x0)


def plane_residuals(robot: Robot, planes, touches: TouchSet) -> np.ndarray:
    """Signed distance of each touch's tip from its plane fitted to these touches."""
    return plane_deviations(robot, touches, fitted_planes(robot, planes, touches))


def covariance(problem: Problem, x) -> tuple[np.ndarray, float, int]:
    """Covariance of the scaled unknowns, sigma^2 (J'J + L)^+ J'J (J'J + L)^+ (= sigma^2 (J'J)^-1
    without a ridge), with sigma^2 = |r|^2 / (N - n); unidentified combinations get infinite variance."""
    r, J = problem.residual_jacobian(x)
    dof = len(r) - problem.n_unknowns
    sigma2 = float(r @ r) / dof
    # the SVD of the small R factor (n x n): same singular values and right vectors, never an N x N U
    R = np.linalg.qr(np.vstack([J, np.diag(np.sqrt(problem.ridge))]), mode="r")
    _, s, Vt = np.linalg.svd(R)
    keep = s > DEFAULT_RANK_TOLERANCE * s[0]
    V, Vnull = Vt[keep].T, Vt[keep.sum():].T
    inverse = (V / s[keep] ** 2) @ V.T
    cov = sigma2 * inverse @ (J.T @ J) @ inverse
    cov[np.linalg.norm(Vnull, axis=1) > 1e-6] = np.inf
    return cov, float(np.sqrt(sigma2)), dof


def parameter_rows(calibration: Calibration, cov: np.ndarray) -> list[ParameterRow]:
    problem, robot = calibration.problem, calibration.robot
    angle_factor = 1.0 / ANGLE_UNITS[robot.angle_unit]
    errors = problem.parameters_at(calibration.result.x) - problem.p0
    std = np.full(len(errors), np.nan)
    std[problem.free_index] = np.sqrt(np.diag(cov)[:problem.n_params]) * problem.param_scale
    rows = []
    for j, name in enumerate(problem.parameter_names):
        factor = 1.0 if robot.is_length[j] else angle_factor
        unit = robot.length_unit if robot.is_length[j] else robot.angle_unit
        unidentifiable = name in calibration.identifiability.fixed
        if name in problem.free_names:
            note = "free but not identifiable: its value is arbitrary" if unidentifiable else "identified"
        elif unidentifiable:
            note = "held at nominal: not identifiable from these touches"
        else:
            note = "held at nominal (--free)"
        rows.append(ParameterRow(name, problem.p0[j] * factor, errors[j] * factor, std[j] * factor, unit,
                                 name in problem.free_names, not unidentifiable, note))
    return rows


def cross_validate(calibration: Calibration, folds: int) -> CrossValidation:
    """Refit on k-1 folds (stratified by plane, seeded) and measure the held-out fold's touches
    against the planes fitted to the training touches with the trained robot.  A plane with too
    few touches to spare one fold's share is never held out."""
    touches = calibration.touches
    fold_of = np.empty(len(touches), dtype=int)
    rng = np.random.default_rng(CV_SEED)
    for label in dict.fromkeys(touches.labels):
        idx = touches.indices_of(label)
        if len(idx) - -(-len(idx) // folds) < MIN_TOUCHES_PER_PLANE:
            fold_of[idx] = -1  # too few to hold any out: always in training
        else:
            fold_of[idx[rng.permutation(len(idx))]] = np.arange(len(idx)) % folds
    held_before, held_after = np.full(len(touches), np.nan), np.full(len(touches), np.nan)
    results = []
    for k in range(folds):
        train, held = touches.subset(np.flatnonzero(fold_of != k)), touches.subset(np.flatnonzero(fold_of == k))
        fold = _fit_fold(calibration, train, held)
        results.append(fold[0])
        if fold[1] is not None:
            held_before[fold_of == k], held_after[fold_of == k] = fold[1], fold[2]
    return CrossValidation(results, held_before, held_after)


def _refit(calibration: Calibration, train: TouchSet):
    """The calibration redone on a subset of the touches: (Result, None), or (None, why not)."""
    problem, planes = calibration.problem, calibration.planes
    counts = [int((train.labels == label).sum()) for label in dict.fromkeys(calibration.touches.labels)]
    if min(counts) < MIN_TOUCHES_PER_PLANE:
        return None, f"skipped: a plane keeps fewer than {MIN_TOUCHES_PER_PLANE} touches"
    try:
        subset_problem = build_problem(calibration.robot, planes, train, problem.formulation, free=problem.free_names,
                                       ridge=dict(zip(problem.free_names, problem.ridge[:problem.n_params])))
    except InputError as exc:
        return None, f"skipped: {exc}"
    if subset_problem.n_residuals <= subset_problem.n_unknowns:
        return None, "skipped: too few touches for the free parameters"
    result = calibration.solver.solve(subset_problem)
    return (result, None) if result.ok else (None, result.status.value)


def _fit_fold(calibration: Calibration, train: TouchSet, held: TouchSet):
    robot, planes = calibration.robot, calibration.planes
    result, why_not = _refit(calibration, train)
    if result is None:
        return Fold(len(train), len(held), why_not, 0.0, np.nan, np.nan), None, None
    before = plane_deviations(robot, held, fitted_planes(robot, planes, train))
    after = plane_deviations(result.robot, held, fitted_planes(result.robot, planes, train))
    time = result.setup_time + result.solve_time
    return Fold(len(train), len(held), result.status.value, time, rms(before), rms(after)), before, after


def screen(calibration: Calibration, after: np.ndarray, refit: bool = True):
    """Candidate false triggers: touches more than OUTLIER_SIGMAS robust sigmas off their plane,
    re-judged against a refit without them until the set settles (a least-squares fit spreads a
    false trigger over its neighbours and can hide a second one; up to SCREEN_ROUNDS refits).
    With ``refit`` False they are judged once, in-sample, with no refit.  Returns (residuals
    against the last refit, flagged mask, robust sigma of the kept touches)."""
    touches, planes = calibration.touches, calibration.planes
    residuals, flagged = after, np.zeros(len(after), bool)
    for _ in range(SCREEN_ROUNDS):
        sigma = mad_sigma(residuals[~flagged])
        new = np.abs(residuals) > OUTLIER_SIGMAS * sigma if sigma > 0 else flagged
        if not refit:
            return residuals, new, mad_sigma(residuals[~new])
        if np.array_equal(new, flagged):
            break
        kept = touches.subset(np.flatnonzero(~new))
        result, _ = _refit(calibration, kept)
        if result is None:
            break
        flagged = new
        residuals = plane_deviations(result.robot, touches, fitted_planes(result.robot, planes, kept))
    return residuals, flagged, mad_sigma(residuals[~flagged])


def _parse_terms(text: str) -> list[tuple[float, str]] | None:
    """``[(1.0, "d3"), (-1.0, "d2")]`` from ``"d3 - d2"`` (the format identifiability writes, its
    coefficients rounded to 3 digits), or None for text of another form."""
    terms, sign = [], 1.0
    for k, part in enumerate(re.split(r" ([+-]) ", text)):
        if k % 2:
            sign = 1.0 if part == "+" else -1.0
            continue
        words = part.split(" ")
        if len(words) > 2:
            return None
        try:
            terms.append((sign * (float(words[0]) if len(words) == 2 else 1.0), words[-1]))
        except ValueError:
            return None
    return terms


def direction_coefficients(text: str, problem_all: Problem, structural: np.ndarray) -> dict[str, float] | None:
    """The exact coefficients (physical units) of the unidentifiable direction ``text``: the null
    vector of ``structural`` (:func:`models.identifiability.structural_jacobian` of ``problem_all``)
    on the unknowns the text names that is nearest to its rounded coefficients; None where the
    text is not such a combination of unknowns."""
    terms = _parse_terms(text)
    names = problem_all.unknown_names
    if terms is None or any(name not in names for _, name in terms):
        return None
    idx = np.array([names.index(name) for _, name in terms])
    scale = problem_all.scale[idx]
    rounded = np.array([c for c, _ in terms]) / scale  # in the problem's scaled unknowns
    _, s, Vt = np.linalg.svd(structural[:, idx])
    norm = np.linalg.norm(structural, 2)
    null = Vt[int((s > DEFAULT_RANK_TOLERANCE * norm).sum()):].T
    exact = null @ (null.T @ rounded)
    if np.linalg.norm(exact) < 0.5 * np.linalg.norm(rounded):  # not near a null direction on these unknowns
        return None
    physical = exact * scale
    return {name: float(c) for (_, name), c in zip(terms, physical / np.abs(physical).max())}


def _configurations(robot: Robot, count: int) -> np.ndarray:
    lo, hi = robot.joint_limits.T if robot.joint_limits is not None else (-np.pi, np.pi)
    return np.random.default_rng(CV_SEED).uniform(lo, hi, (count, robot.n_joints))


def advise(text: str, calibration: Calibration, structural: np.ndarray) -> str:
    """What the direction ``text`` means for the tip and what would make it identifiable, decided
    from how it moves the tip over the workspace (``structural``: see :func:`direction_coefficients`)."""
    problem_all, robot, planes = calibration.problem_all, calibration.robot, calibration.planes
    with_normal = [label for label, spec in planes.planes.items() if spec.normal is not None]
    ignores_planes = problem_all.formulation == "normal-consistency"
    use_planes = (" The normal-consistency formulation uses none of the planes file's normals, offsets or "
                  "gauges: use point-to-plane (or aligned-difference) to let them fix this." if ignores_planes else "")
    if text.startswith("length scale"):
        named = " ".join(calibration.identifiability.unidentifiable)
        reference = [n for n in calibration.identifiability.fixed if not re.search(rf"\b{n}\b", named)]
        example = with_normal[0] if with_normal else "P"
        return (f"scaling every length keeps each plane a plane and the unknown plane offsets absorb it, so the "
                f"touches cannot tell the robot's size. Fix: a gauge, a second plane parallel to {example} at a "
                f"measured distance (`gauges: [{{planes: [{example}, {example}2], distance: ...}}]` in the planes "
                "file), or a known plane offset." + use_planes
                + (f" Held at nominal as the scale reference: {', '.join(reference)}." if reference else ""))
    if text.startswith("base rotation"):
        return ("no plane orientation is used, so turning the whole robot about the base z axis changes no "
                "residual. Fix: give the plane normals in the planes file and use point-to-plane."
                + (" Held at nominal: theta1." if "theta1" in calibration.identifiability.fixed else ""))
    coefficients = direction_coefficients(text, problem_all, structural)
    if coefficients is None:
        return "no automatic advice for this direction."
    params = [n for n in coefficients if n in robot.parameter_names]
    held = [n for n in params if n not in calibration.problem.free_names]
    held_text = f" Held at nominal: {', '.join(held)}." if held else ""
    if not params:
        return ("involves only plane parameters: spread more touches over those planes." + held_text)
    dp = np.zeros(len(robot.parameter_names))
    for name in params:
        dp[robot.parameter_names.index(name)] = coefficients[name]
    _, J = tip_jacobian(robot, _configurations(robot, ADVICE_CONFIGURATIONS))
    motion = J @ dp
    lever = float(np.sum(np.abs(dp) * np.where(robot.is_length, 1.0, robot.reach)))
    shift = motion.mean(axis=0)
    names = " and ".join(sorted(params))
    one = len(params) == 1
    if rms(motion) < MOTION_TOLERANCE * lever:
        last_angles = {f"{f}{robot.n_joints}" for f in ("alpha", "theta", "beta")}
        last_link = last_angles | {f"{f}{robot.n_joints}" for f in ("a", "d")} | set(TOOL_NAMES)
        if set(params) <= last_angles:
            return (f"{names} only {'turns' if one else 'turn'} the last frame about an axis through the tip, so "
                    "no tip position depends on it. Fix: mount the probe off that axis (a `tool:` offset in the "
                    "robot file perpendicular to it); predicted tip positions do not need it." + held_text)
        why = ("the last link and the tool offset place the same tip point in two ways" if set(params) <= last_link
               else "a redundancy of the DH parameterisation, typically parallel joint axes")
        return (f"{names} move the tip identically in every configuration ({why}): no measurement separates them "
                "and tip positions depend only on their combination; no fix is needed." + held_text)
    if rms(motion - shift) < MOTION_TOLERANCE * lever:
        axis = shift / np.linalg.norm(shift)
        along = [label for label in with_normal if abs(planes.planes[label].normal @ axis) > 0.5
                 and planes.planes[label].offset is None]
        return (f"{names} {'translates' if one else 'translate'} every tip by the same vector (direction "
                f"{np.round(axis, 3).tolist()}), which the unknown plane offsets absorb. Fix: measure the offset of "
                f"{'plane ' + ' or '.join(along) if along else 'a plane with a normal along it'} in the base frame "
                "(`offset:` in the planes file); it only shifts predictions by a constant." + use_planes + held_text)
    return (f"{names} {'changes' if one else 'change'} tip positions elsewhere in the workspace but not at these "
            "touches: the planes and configurations do not excite them. Fix: add a plane with a different "
            "(tilted) normal or more planes, and spread the touches over the workspace." + held_text)


def build(calibration: Calibration, folds: int = 0, refit: bool = True) -> Findings:
    """Compute the report's content; ``folds`` >= 2 adds k-fold cross-validation (k refits),
    ``refit`` re-judges the candidate false triggers against refits without them (see
    :func:`screen`; False: in-sample only, no refit)."""
    problem, result, robot = calibration.problem, calibration.result, calibration.robot
    cov, sigma, dof = covariance(problem, result.x)
    before = plane_residuals(robot, calibration.planes, calibration.touches)
    after = plane_residuals(result.robot, calibration.planes, calibration.touches)
    screened, flagged, sigma_kept = screen(calibration, after, refit)
    texts = calibration.identifiability.unidentifiable
    structural = structural_jacobian(calibration.problem_all)[0] if texts else None
    directions = [Direction(text, advise(text, calibration, structural)) for text in texts]
    return Findings(calibration, parameter_rows(calibration, cov), sigma, dof, directions, before, after,
                    cross_validate(calibration, folds) if folds else None, screened, flagged, sigma_kept, refit)


# -- writing --------------------------------------------------------------------------------------

def _g(value: float) -> str:
    return "inf" if np.isinf(value) else "-" if np.isnan(value) else f"{value:.4g}"


def summary(findings: Findings, output=None, report_dir=None) -> str:
    c, u = findings.calibration, findings.unit
    r = c.result
    ident = c.identifiability
    lines = [f"calibrated {c.robot.name} from {len(c.touches)} touches on {len(set(c.touches.labels))} planes "
             f"with {r.solver} ({c.problem.formulation}): {r.status.value} in {r.iterations} iterations, "
             f"setup {r.setup_time:.3g} s, solve {r.solve_time:.3g} s",
             f"plane residual RMS {rms(findings.before):.4g} -> {rms(findings.after):.4g} {u} "
             f"(max {np.abs(findings.before).max():.4g} -> {np.abs(findings.after).max():.4g} {u})"]
    if findings.cv is not None:
        ok = ~np.isnan(findings.cv.held_after)
        lines.append(f"cross-validated ({len(findings.cv.folds)} folds) held-out RMS "
                     f"{_g(findings.cv.rms_before)} -> {_g(findings.cv.rms_after)} {u} "
                     f"({int(ok.sum())} of {len(ok)} touches held out)")
    lines.append(f"identified {c.problem.n_params} parameters; length scale "
                 f"{'observable' if ident.scale_observable else 'NOT observable'}")
    if ident.unidentifiable:
        lines.append(f"unidentifiable: {'; '.join(ident.unidentifiable)}")
    held = [row.name for row in findings.parameters if not row.free]
    if held:
        lines.append(f"held at nominal: {', '.join(held)}")
    outliers = findings.suspects[:int(findings.flagged.sum())]
    if len(outliers) and not findings.refitted:
        lines.append(f"{len(outliers)} touch(es) lie more than {OUTLIER_SIGMAS:g} robust sigmas off their plane in "
                     "this fit: --report screens them for false triggers (refitting without them) and lists them")
    elif len(outliers):
        lines.append("candidate false triggers (CSV line: residual against a refit without them): " + ", ".join(
            f"{findings.lines[i]}: {_g(findings.screened[i])} {u}" for i in outliers))
    if output:
        lines.append(f"wrote the calibrated robot to {output}")
    if report_dir:
        lines.append(f"wrote the report to {Path(report_dir) / 'report.md'}")
    return "\n".join(lines)


def _markdown(findings: Findings, figures: list[str]) -> str:
    c, u = findings.calibration, findings.unit
    r, ident, problem = c.result, c.identifiability, c.problem
    out = [f"# Calibration report: {c.robot.name}", "",
           f"- robot: `{c.sources['robot']}` ({c.robot.convention}, {c.robot.n_joints} joints, "
           f"{len(problem.parameter_names)} parameters)",
           f"- touches: `{c.sources['touches']}`, {len(c.touches)} on planes "
           + ", ".join(f"{label} ({int((c.touches.labels == label).sum())})"
                       for label in dict.fromkeys(c.touches.labels)),
           f"- planes: `{c.sources['planes']}`" + (", gauges: " + ", ".join(
               f"{g.first}-{g.second} {g.distance:g} {u}" for g in c.planes.gauges) if c.planes.gauges else ""),
           f"- formulation: {problem.formulation}; ridge: {_g(problem.ridge[:problem.n_params].max())}", "",
           "## Back-end", "",
           "| back-end | status | iterations | setup (s) | solve (s) | cost | message |",
           "|---|---|---|---|---|---|---|",
           f"| {r.solver} | {r.status.value} | {r.iterations} | {r.setup_time:.4g} | {r.solve_time:.4g} | "
           f"{r.cost:.4g} | {' '.join(r.message.split())} |", "",
           "## Plane residuals", "",
           f"Signed distance ({u}) of each touch's tip from its plane, the planes fitted to the touches with the "
           "nominal model (before) and with the calibrated one (after), holding the planes file's known normals, "
           "offsets and gauges" + (" (which normal-consistency does not use: a rotation or scale it cannot see "
                                   "shows here)" if problem.formulation == "normal-consistency" else "") + ".", "",
           "| plane | touches | RMS before | max before | RMS after | max after |", "|---|---|---|---|---|---|"]
    for label in [*dict.fromkeys(c.touches.labels), None]:
        rows = np.ones(len(c.touches), bool) if label is None else c.touches.labels == label
        b, a = findings.before[rows], findings.after[rows]
        out.append(f"| {label or '**all**'} | {int(rows.sum())} | {rms(b):.4g} | {np.abs(b).max():.4g} | "
                   f"{rms(a):.4g} | {np.abs(a).max():.4g} |")
    out += ["", "## Cross-validated residuals on held-out touches", ""]
    if findings.cv is None:
        out.append("Not computed (`--folds 0`).")
    else:
        cv = findings.cv
        out += [f"{len(cv.folds)}-fold, stratified by plane: each fold's touches are held out, the robot is refitted "
                "on the rest, and the held-out touches are measured against the planes fitted to the training "
                "touches. An in-sample fit can look good while poorly determined directions fit the noise; held-out "
                "touches show it (the exact null directions under Identifiability move no touch on these planes and "
                f"show in neither). Held-out RMS: before {_g(cv.rms_before)} {u}, "
                f"after {_g(cv.rms_after)} {u} (in-sample after: {rms(findings.after):.4g} {u}).", "",
                f"| fold | training | held out | status | time (s) | RMS before ({u}) | RMS after ({u}) |",
                "|---|---|---|---|---|---|---|"]
        out += [f"| {k + 1} | {f.n_train} | {f.n_held} | {f.status} | {f.time:.3g} | {_g(f.rms_before)} | "
                f"{_g(f.rms_after)} |" for k, f in enumerate(cv.folds)]
    out += ["", "## Identified parameter errors", "",
            f"Standard deviations from sigma^2 (J'J)^-1 at the solution (with the ridge: the sandwich "
            f"(J'J+L)^-1 J'J (J'J+L)^-1), residual sigma = {findings.sigma:.4g} ({findings.dof} degrees of freedom). "
            "They assume independent residuals" + (" (consecutive differences are correlated, so read them as "
                                                   "indicative)" if problem.formulation != "point-to-plane" else "")
            + ".", "",
            "| parameter | nominal | identified error | std | unit | |", "|---|---|---|---|---|---|"]
    out += [f"| {p.name} | {p.nominal:.6g} | {p.error:.6g} | {_g(p.std)} | {p.unit} | {p.note} |"
            for p in findings.parameters]
    out += ["", "## Identifiability", "",
            f"Analysis of the problem with every parameter free: numerical rank {ident.rank} of {ident.n_unknowns} "
            f"unknowns, condition number {ident.condition_number:.4g}; length scale "
            f"{'observable' if ident.scale_observable else '**not observable**'}.", ""]
    if findings.directions:
        out += ["What the touches cannot identify, and what would fix it:", ""]
        out += [f"- **{d.text}**: {d.advice}" for d in findings.directions]
    else:
        out.append("Every parameter is identifiable from these touches.")
    out += ["", "## Touches with the largest residuals", "",
            f"Candidate false triggers: touches more than {OUTLIER_SIGMAS:g} robust sigmas ({MAD_TO_SIGMA} MAD) off "
            f"their plane, judged {findings.judged} (a least-squares fit spreads a false trigger over the other "
            f"touches and can hide a second one); robust sigma of the rest: {findings.robust_sigma:.4g} {u}. "
            + (f"{int(findings.flagged.sum())} flagged: check them, remove them from the touches file and recalibrate, "
               "or use `--solver huber`." if findings.flagged.any() else "None flagged."), "",
            f"| CSV line | plane | before ({u}) | after ({u}) | held out ({u}) | without candidates ({u}) "
            "| robust z | |",
            "|---|---|---|---|---|---|---|---|"]
    for i in findings.suspects:
        held = findings.cv.held_after[i] if findings.cv is not None else np.nan
        z = abs(findings.screened[i]) / findings.robust_sigma if findings.robust_sigma > 0 else np.inf
        out.append(f"| {findings.lines[i]} | {c.touches.labels[i]} | {findings.before[i]:.4g} | "
                   f"{findings.after[i]:.4g} | {_g(held)} | {findings.screened[i]:.4g} | {z:.3g} | "
                   f"{'candidate false trigger' if findings.flagged[i] else ''} |")
    out += ["", "## Figures", ""] + [f"![{name}]({name})" for name in figures]
    return "\n".join(out) + "\n"


def write(findings: Findings, directory) -> Path:
    """Write ``report.md`` and its figures into ``directory``; returns the report's path."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    figures = [_residual_figure(findings, d / "residuals.png"), _error_figure(findings, d / "errors.png")]
    path = d / "report.md"
    write_atomically(path, _markdown(findings, figures))
    return path


# -- figures --------------------------------------------------------------------------------------

def _residual_figure(findings: Findings, path: Path) -> str:
    """Residual per touch (x: CSV line) before, after and held out, coloured by plane."""
    from matplotlib.figure import Figure

    c, u = findings.calibration, findings.unit
    panels = [("before: nominal model", findings.before), ("after: calibrated model (in-sample)", findings.after)]
    if findings.cv is not None and not np.isnan(findings.cv.rms_after):
        panels.append((f"after, held out ({len(findings.cv.folds)}-fold cross-validation)", findings.cv.held_after))
    fig = Figure(figsize=(10, 2.6 * len(panels) + 0.6), layout="constrained")
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    lines = findings.lines
    for ax, (title, values) in zip(axes, panels):
        for label in dict.fromkeys(c.touches.labels):
            rows = c.touches.labels == label
            ax.plot(lines[rows], values[rows], "o", ms=4, label=f"plane {label}")
        ax.axhline(0.0, color="0.5", lw=0.8)
        ax.set_title(f"{title}: RMS {rms(values[~np.isnan(values)]):.3g} {u}", fontsize=10, loc="left")
        ax.set_ylabel(f"residual ({u})")
        ax.grid(alpha=0.3)
    outliers = np.flatnonzero(findings.flagged)
    if len(outliers):
        axes[1].margins(y=0.15)  # room for the labels
    for k, i in enumerate(outliers):
        axes[1].plot(lines[i], findings.after[i], "o", ms=10, mfc="none", mec="red")
        axes[1].annotate(f"line {lines[i]}", (lines[i], findings.after[i]), textcoords="offset points",
                         xytext=(6, 6 if k % 2 else -12), fontsize=8, color="red")
    axes[0].legend(loc="upper right", fontsize=8, ncols=min(4, len(set(c.touches.labels))))
    axes[-1].set_xlabel("CSV line of the touch"
                        + ("  (red circles: candidate false triggers)" if len(outliers) else ""))
    fig.suptitle(f"{c.robot.name}: signed distance of each touch from its fitted plane", fontsize=11)
    fig.savefig(path, dpi=110)
    return path.name


def _error_figure(findings: Findings, path: Path) -> str:
    """Identified error per parameter with +-2 sigma bars; lengths and angles in their own panel."""
    from matplotlib.figure import Figure

    c = findings.calibration
    groups = [[p for p in findings.parameters if p.unit == unit] for unit in (c.robot.length_unit, c.robot.angle_unit)]
    groups = [g for g in groups if g]
    fig = Figure(figsize=(max(6.0, 0.42 * len(findings.parameters) + 2), 3.2 * len(groups)), layout="constrained")
    axes = fig.subplots(len(groups), 1, squeeze=False)[:, 0]
    for ax, group in zip(axes, groups):
        x = np.arange(len(group))
        free = np.array([p.free for p in group])
        good = free & np.array([p.identifiable for p in group])
        err = np.array([p.error for p in group])
        bars = np.array([2 * p.std if np.isfinite(p.std) else 0.0 for p in group])
        ax.errorbar(x[good], err[good], yerr=bars[good], fmt="o", ms=5, capsize=4, color="C0",
                    label="identified error (bars: ±2σ)")
        if (free & ~good).any():
            ax.errorbar(x[free & ~good], err[free & ~good], yerr=bars[free & ~good], fmt="^", ms=7, capsize=4,
                        color="C1", label="free but not identifiable (value arbitrary)")
        if (~free).any():
            ax.plot(x[~free], err[~free], "x", ms=7, color="0.5", label="held at nominal")
        ax.axhline(0.0, color="0.5", lw=0.8)
        ax.set_xticks(x, [p.name for p in group], rotation=60, fontsize=8)
        for tick, is_good in zip(ax.get_xticklabels(), good):
            tick.set_color("black" if is_good else "0.55")
        ax.set_ylabel(f"error ({group[0].unit})")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    fig.suptitle(f"{c.robot.name}: identified parameter errors ({c.result.solver}, {c.problem.formulation})",
                 fontsize=11)
    fig.savefig(path, dpi=110)
    return path.name
