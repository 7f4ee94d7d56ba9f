"""What a calibration predicts for new touches, with intervals: the noise estimate and its
interval, each plane's identified pose and the covariance of the fitted unknowns (what
:meth:`.record.Calibration.save` writes as the robot file's ``prediction:`` block), and per new
touch its signed distance from its plane with the predictive standard deviation.

The statistics, for a fit ``x`` of the unknowns (free robot parameters, plane tilts and
offsets) minimising ``|r|^2 + x' L x`` with Jacobian J at the fit, ``G = J'J``, ``A = G + L``:

- noise: ``s^2 = RSS / nu``, ``nu = N - tr H`` with H = J A^+ J' the hat matrix (N - n for a
  least-squares fit; for a MAP or ridge fit the effective number of fitted unknowns is tr H,
  the plane unknowns counting one each); its 95 % interval ``RSS / chi2_{0.975, nu}`` to
  ``RSS / chi2_{0.025, nu}``, exact for Gaussian residuals of a linear model, approximate here.
  A prior fit that leaves fewer than MIN_NOISE_DOF degrees of freedom keeps the noise its prior
  was weighted with, taken as known (its residual says too little about it).
- covariance of the fitted unknowns: the mean-square error of the estimator,
  ``A^+ (s_p^2 L + s^2 G) A^+``, averaged over the prior where L is a prior
  (``L = s_p^2 / prior scale^2``; ``s_p`` the noise its prior was weighted with, else s): the
  posterior ``s^2 A^+`` where ``s_p = s``, ``s^2 G^+`` without a ridge.
- where the touches repeat contacts (markers), the fit's touches are contacts, each its
  samples' mean, and s is a contact's noise: a new touch, one sample, has s times
  ``sqrt(1 / mean(1 / n_c))`` (n_c the samples of contact c), and so has its interval.
- a new touch's residual ``e = n' P(p) - c`` and variance ``g' C g + s_i^2`` (g its gradient in
  the unknowns; ``s_i`` the touch noise, s or s times the noise model's sd of that touch),
  times ``nu / (nu - 2)``: with s estimated the predictive distribution is Student's t with nu
  degrees of freedom, and that is its variance (none for nu <= 2: no interval, no verdict).
- a plane's mean held-out residual and its sd ``sqrt(gbar' C gbar + mean s_i^2 / m)`` (times
  the same factor), which counts the correlation through the shared unknowns; |mean| / sd
  above the normal 97.5 % point flags it at the 5 % level.
- re-registration: the plane's offset (and, where its normal is not known and the touches'
  tips span two dimensions in the plane, its normal) fitted to the new touches; the residuals
  then have covariance ``M S M`` (S the predictive covariance without the t factor, M the
  projection off the plane's columns H), and the misfit ``e' (M S M)^+ e`` over
  ``m - rank H`` against F(m - rank H, nu) (chi-square with m - rank H degrees of freedom for a
  level taken as known) says whether a rigid move of the plane explains them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from planecal.calibration.map_fit import MIN_NOISE_DOF
from planecal.models.checks import expect_choice, expect_keys, expect_number
from planecal.models.data import PlaneSet, TouchSet
from planecal.models.distributions import chi2_isf, chi2_sf, f_sf, normal_quantile
from planecal.models.errors import InputError
from planecal.models.files import ANGLE_UNITS
from planecal.models.formatting import format_number
from planecal.models.kinematics import Robot, joint_jacobian, tip_jacobian
from planecal.models.noise import NoiseModel
from planecal.models.numerics import numerical_rank

PER_TOUCH = ("point-to-plane", "weighted-point-to-plane")  # formulations with touch distances
NOISE_LEVEL = 0.95  # the noise interval's coverage
MEAN_TEST_LEVEL = 0.05  # two-sided level at which a plane's mean held-out residual is flagged
DIGITS = 6  # significant digits of the covariance's numbers in the file
RANK_TOLERANCE = 1e-8  # relative singular value of [J; sqrt(L)] below which a direction is null
ESTIMATOR = (  # one line of the calibrated file: what the numbers are, docs/files.md the rest
    "s^2 = RSS/(N - tr H), chi-square 95 % interval; covariance A^+ (s_p^2 L + s^2 J'J) A^+"
)


def tangent_basis(normal) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane perpendicular to the unit ``normal``: the tilts of a
    normal are measured along them (the same pair for the same normal, so a file needs only the
    normal)."""
    n = np.asarray(normal, dtype=float)
    axis = np.zeros(3)
    axis[int(np.argmin(np.abs(n)))] = 1.0
    u1 = axis - (axis @ n) * n
    u1 /= np.linalg.norm(u1)
    return u1, np.cross(n, u1)


@dataclass(frozen=True)
class PlanePose:
    """A plane as the calibration identified it: ``normal . x = offset``; ``group``: the tag of
    its unknowns (planes tied by a gauge share them); which of normal and offset were fitted."""

    normal: np.ndarray
    offset: float
    group: str
    normal_fitted: bool
    offset_fitted: bool


@dataclass(frozen=True)
class NoiseEstimate:
    """The touch noise s (the robot's length unit; for a weighted fit the factor on the noise
    model's sd) with its 95 % interval and degrees of freedom; ``model``: the noise model a
    weighted fit weighs by (None: every touch has sd s); ``rms``: the RMS touch noise in length
    over the calibration touches."""

    sigma: float
    low: float
    high: float
    dof: float
    model: NoiseModel | None = None
    rms: float | None = None
    rms_interval: tuple[float, float] | None = None
    source: str = "the fit's residual"

    @property
    def inflation(self) -> float:
        """nu / (nu - 2): the variance of Student's t with nu degrees of freedom (1 for a level
        taken as known, inf for nu <= 2)."""
        if not np.isfinite(self.dof):
            return 1.0
        return self.dof / (self.dof - 2.0) if self.dof > 2 else np.inf

    def touch_sd(self, robot: Robot, q, normals) -> np.ndarray:
        """Each touch's noise sd (length unit), for readings ``q`` on planes of unit ``normals``."""
        if self.model is None:
            return np.full(len(q), self.sigma)
        _, Jq = joint_jacobian(robot, q)
        return self.sigma * np.sqrt(self.model.variance(Jq, np.asarray(normals, dtype=float)))


def noise_interval(rss: float, dof: float) -> tuple[float, float, float]:
    """s = sqrt(RSS / dof) and its NOISE_LEVEL interval from chi-square with ``dof`` degrees of
    freedom."""
    tail = (1.0 - NOISE_LEVEL) / 2.0
    if dof <= 0:
        return np.nan, np.nan, np.nan
    with np.errstate(divide="ignore", over="ignore"):  # an upper bound of inf near dof 0
        return (
            float(np.sqrt(rss / dof)),
            float(np.sqrt(rss / chi2_isf(dof, tail))),  # chi2_isf: the upper-tail quantile
            float(np.sqrt(rss / chi2_isf(dof, 1.0 - tail))),
        )


@dataclass(frozen=True)
class PredictiveModel:
    """What predicts new touches: the calibrated robot, the fitted robot parameters' names, each
    identified plane's pose, the coordinates of :attr:`covariance` (``unknowns``: free parameter
    names, then ``tilt1_G``, ``tilt2_G`` (rad, along :func:`tangent_basis` of the normal) and
    ``offset_G`` per plane group G), the covariance in the robot's length unit and rad, and the
    noise estimate."""

    robot: Robot
    formulation: str
    planes: dict[str, PlanePose]
    unknowns: list[str]
    covariance: np.ndarray
    noise: NoiseEstimate
    effective_unknowns: float

    @property
    def free_names(self) -> list[str]:
        return [name for name in self.unknowns if name in self.robot.parameter_names]


def from_calibration(calibration) -> PredictiveModel | None:
    """The predictive model of a calibration (see the module text); None where its residuals are
    not touch distances (aligned-difference, normal-consistency)."""

    problem, x = calibration.problem, np.asarray(calibration.result.x, dtype=float)
    if problem.formulation not in PER_TOUCH:
        return None
    n = problem.n_unknowns
    factor = problem.factor(x, triangular=True)
    gram, ridge = factor.gram, np.asarray(problem.ridge, dtype=float)
    stacked = np.linalg.qr(np.vstack([factor.R, np.diag(np.sqrt(ridge))]), mode="r")
    _, s, Vt = np.linalg.svd(stacked) if n else (None, np.zeros(0), np.zeros((0, 0)))
    rank = numerical_rank(s, RANK_TOLERANCE)
    V = Vt[:rank].T
    inverse = (V / s[:rank] ** 2) @ V.T  # (J'J + L)^+
    effective = float(np.sum(inverse * gram))  # tr H = tr (J'J + L)^+ J'J
    dof = problem.n_residuals - effective
    sigma, low, high = noise_interval(factor.rss, dof)
    source = f"the fit's residual, {format_number(dof, 4)} degrees of freedom"
    prior_sigma = calibration.map_sigma
    if prior_sigma is not None and dof < MIN_NOISE_DOF:
        # a prior fit that leaves too few residual degrees of freedom: its own noise level
        sigma, low, high, dof = prior_sigma, np.nan, np.nan, np.inf
        source = (
            f"the level the prior was weighted with ({calibration.noise.source}): the fit's "
            f"residual leaves {format_number(problem.n_residuals - effective, 3)} of the "
            f"{MIN_NOISE_DOF} degrees of freedom needed to estimate it"
        )
        scale = held_out_scale(calibration)
        if scale is not None:  # noise and prior scales together, as the held-out touches say
            sigma, low, high = noise_interval(prior_sigma**2 * scale.factor * scale.dof, scale.dof)
            dof, prior_sigma = scale.dof, sigma
            source += f", {scale.describe()}"
    prior_sigma = sigma if prior_sigma is None else prior_sigma
    cov_x = inverse @ (prior_sigma**2 * np.diag(ridge) + sigma**2 * gram) @ inverse
    samples = calibration.samples
    if samples is not None:
        # the fit's touches are contacts, each its samples' mean: a new touch is one sample
        per_touch = float(np.sqrt(1.0 / np.mean(1.0 / np.asarray(samples.counts, dtype=float))))
        sigma, low, high = sigma * per_touch, low * per_touch, high * per_touch
        source += (
            f"; that is a contact's (the mean of its samples, {len(samples.counts)} contacts of "
            f"{int(np.sum(samples.counts))} touches), one touch's is it times "
            f"sqrt(1 / mean(1 / samples per contact)) = {format_number(per_touch, 4)}"
        )
    D = _to_file_coordinates(problem, x)
    normals, offsets = problem.plane_state(x[problem.n_params :])
    planes = {}
    for g, grp in enumerate(problem.groups):
        for label in grp.labels:
            planes[label] = PlanePose(
                np.array(normals[g], dtype=float),
                float(offsets[g]) + float(grp.shifts[label]),
                "+".join(grp.labels),
                g in problem.normal_slot,
                g in problem.offset_slot,
            )
    robot = calibration.robot
    model = problem.noise if problem.is_weighted else None
    estimate = NoiseEstimate(sigma, low, high, dof, model, source=source)
    if model is not None:
        per_plane = {label: pose.normal for label, pose in planes.items()}
        touch_normals = np.array([per_plane[label] for label in calibration.touches.labels])
        unit = estimate.touch_sd(robot, calibration.touches.readings, touch_normals) / sigma
        rms = float(np.sqrt(np.mean(unit**2)))
        estimate = NoiseEstimate(
            sigma, low, high, dof, model, sigma * rms, (low * rms, high * rms), source
        )
    return PredictiveModel(
        robot,
        problem.formulation,
        planes,
        list(problem.unknown_names),
        D @ cov_x @ D.T,
        estimate,
        effective,
    )


def held_out_scale(calibration):
    """The model choice's held-out factor on the solved MAP fit's variance
    (:class:`.model_choice.HeldOutScale`), where the fit is the chosen candidate and its noise
    level was neither declared nor measured apart from the fit; else None."""
    selection, level = calibration.selection, calibration.noise
    if selection is None or selection.scale is None or level is None or level.given:
        return None
    return selection.scale


def _to_file_coordinates(problem, x) -> np.ndarray:
    """d(file coordinates) / dx at x: the free parameters in the robot's units (length unit,
    rad), each plane group's tilts (rad) along the tangents of its normal and its offset."""
    n, k = problem.n_unknowns, problem.n_params
    D = np.zeros((n, n))
    D[np.arange(k), np.arange(k)] = problem.param_scale
    normals, _ = problem.plane_state(x[k:])
    step = 1e-6 * problem.reach
    for g, slot in problem.normal_slot.items():
        u = tangent_basis(normals[g])
        for j in range(2):
            moved = [x[k:].copy(), x[k:].copy()]
            moved[0][slot + j] += step
            moved[1][slot + j] -= step
            change = (
                np.array(problem.plane_state(moved[0])[0][g], dtype=float)
                - np.array(problem.plane_state(moved[1])[0][g], dtype=float)
            ) / (2 * step)
            for i in range(2):
                D[k + slot + i, k + slot + j] = u[i] @ change
    for slot in problem.offset_slot.values():
        D[k + slot, k + slot] = 1.0
    return D


# -- the file's block -------------------------------------------------------------------------


def _rounded(values) -> list[float]:
    return [float(f"{float(v):.{DIGITS}g}") for v in np.ravel(values)]


def _angle(name: str, robot: Robot) -> bool:
    """Whether the coordinate ``name`` is an angle (written in the robot file's angle unit)."""
    if name in robot.parameter_names:
        return bool(robot.is_angle[robot.parameter_names.index(name)])
    return name.startswith("tilt")


def to_dict(model: PredictiveModel) -> dict:
    """The ``prediction:`` block of a calibrated robot file: lengths in the robot's length unit,
    angles (parameters and tilts) in its angle unit; the covariance as each coordinate's sd and
    the rows of the lower Cholesky factor of their correlation."""
    robot, unit = model.robot, model.robot.length_unit
    from_rad = 1.0 / ANGLE_UNITS[robot.angle_unit]
    scale = np.array([from_rad if _angle(name, robot) else 1.0 for name in model.unknowns])
    cov = model.covariance * np.outer(scale, scale)
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    noise = model.noise
    block = {
        "estimator": ESTIMATOR,
        "formulation": model.formulation,
    }
    if noise.model is None:
        block[f"noise_{unit}"] = float(noise.sigma)
        block[f"noise_interval_{unit}"] = _pair(noise.low, noise.high)
    else:
        block[f"noise_{unit}"] = float(noise.rms)
        block[f"noise_interval_{unit}"] = _pair(*noise.rms_interval)
        block["noise_scale"] = float(noise.sigma)
        block["noise_scale_interval"] = _pair(noise.low, noise.high)
        block["noise_model"] = {
            "encoder_rad": float(noise.model.encoder),
            "retract_step": float(noise.model.retract_step),
            "repeatability": float(noise.model.repeatability),
        }
    block["noise_source"] = noise.source
    block["noise_dof"] = float(noise.dof) if np.isfinite(noise.dof) else None  # None: known
    block["effective_unknowns"] = float(model.effective_unknowns)
    block["planes"] = {
        label: {
            "normal": [float(c) for c in pose.normal],
            "offset": float(pose.offset),
            "unknowns": pose.group,
            "fitted": [
                part
                for part, on in (("normal", pose.normal_fitted), ("offset", pose.offset_fitted))
                if on
            ],
        }
        for label, pose in model.planes.items()
    }
    block["unknowns"] = list(model.unknowns)
    block["sd"] = _rounded(sd)
    block["correlation_cholesky"] = [
        _rounded(row[: i + 1]) for i, row in enumerate(_correlation_factor(cov, sd))
    ]
    return block


def _pair(low, high) -> list[float] | None:
    """An interval as the file writes it: None where there is none (a level taken as known)."""
    return [float(low), float(high)] if np.isfinite([low, high]).all() else None


def _correlation_factor(cov: np.ndarray, sd: np.ndarray) -> np.ndarray:
    """The lower Cholesky factor of the correlation matrix of ``cov`` (a coordinate of sd 0 gets
    a unit row of its own; a singular correlation its nearest positive definite one)."""
    n = len(sd)
    safe = np.where(sd > 0, sd, 1.0)
    corr = cov / np.outer(safe, safe)
    corr[sd == 0, :] = 0.0
    corr[:, sd == 0] = 0.0
    corr[np.diag_indices(n)] = 1.0
    try:
        return np.linalg.cholesky(corr)
    except np.linalg.LinAlgError:
        w, V = np.linalg.eigh(corr)
        fixed = (V * np.clip(w, 1e-12, None)) @ V.T
        d = np.sqrt(np.diag(fixed))
        return np.linalg.cholesky(fixed / np.outer(d, d))


def from_dict(node, robot: Robot, *, file: str) -> PredictiveModel:
    """The predictive model of a calibrated robot file's ``prediction:`` block (as
    :func:`to_dict` writes it), checked; the message names the field."""
    from planecal.models.yamlio import LINE_KEY

    if not isinstance(node, dict):
        raise InputError(
            "has no prediction block: planecal calibrate writes one into the calibrated robot "
            "file (point-to-plane or weighted-point-to-plane fits)",
            file=file,
            field="prediction",
        )
    unit = robot.length_unit
    to_rad = ANGLE_UNITS[robot.angle_unit]

    def get(key):
        if key not in node:
            raise InputError("missing", file=file, field=f"prediction.{key}")
        return node[key]

    def numbers(key, value, count=None):
        if not isinstance(value, list) or (count is not None and len(value) != count):
            raise InputError(f"expected a list of {count or 'some'} numbers", file=file, field=key)
        return np.array([expect_number(v, field=key, file=file) for v in value], dtype=float)

    unknowns = get("unknowns")
    if not isinstance(unknowns, list) or not all(isinstance(u, str) for u in unknowns):
        raise InputError("expected a list of names", file=file, field="prediction.unknowns")
    planes = {}
    planes_node = get("planes")
    if not isinstance(planes_node, dict):
        raise InputError(
            "expected a mapping of plane labels to {normal, offset, unknowns, fitted}",
            file=file,
            field="prediction.planes",
        )
    for label, spec in planes_node.items():
        if label == LINE_KEY:
            continue
        where = f"prediction.planes.{label}"
        if not isinstance(spec, dict):
            raise InputError("expected {normal, offset, unknowns, fitted}", file=file, field=where)
        normal = numbers(where + ".normal", spec.get("normal"), 3)
        if not np.isclose(np.linalg.norm(normal), 1.0, atol=1e-9):
            raise InputError("must be a unit vector", file=file, field=where + ".normal")
        fitted = spec.get("fitted") or []
        if not isinstance(fitted, list) or not set(fitted) <= {"normal", "offset"}:
            raise InputError(
                "expected a list of normal and/or offset", file=file, field=where + ".fitted"
            )
        planes[str(label)] = PlanePose(
            normal,
            float(expect_number(spec.get("offset"), field=where + ".offset", file=file)),
            str(spec.get("unknowns", label)),
            "normal" in fitted,
            "offset" in fitted,
        )
    for name in unknowns:
        if name not in robot.parameter_names and not name.startswith(
            ("tilt1_", "tilt2_", "offset_")
        ):
            raise InputError(
                f"{name!r} is neither a parameter of the robot nor a plane unknown",
                file=file,
                field="prediction.unknowns",
            )
    for label, pose in planes.items():
        needed = [f"tilt{j}_{pose.group}" for j in (1, 2) if pose.normal_fitted]
        needed += [f"offset_{pose.group}"] if pose.offset_fitted else []
        missing = [name for name in needed if name not in unknowns]
        if missing:
            raise InputError(
                f"plane {label}'s fitted pose needs the unknown(s) {', '.join(missing)}",
                file=file,
                field="prediction.unknowns",
            )
    n = len(unknowns)
    sd = numbers("prediction.sd", get("sd"), n)
    rows = get("correlation_cholesky")
    if not isinstance(rows, list) or len(rows) != n:
        raise InputError(f"expected {n} rows", file=file, field="prediction.correlation_cholesky")
    L = np.zeros((n, n))
    for i, row in enumerate(rows):
        L[i, : i + 1] = numbers(f"prediction.correlation_cholesky[{i}]", row, i + 1)
    if (sd < 0).any():
        raise InputError("must not be negative", file=file, field="prediction.sd")
    scale = np.array([to_rad if _angle(name, robot) else 1.0 for name in unknowns])
    sd = sd * scale
    covariance = (L @ L.T) * np.outer(sd, sd)
    dof = get("noise_dof")  # None: a level taken as known (a prior fit's own)
    dof = (
        np.inf
        if dof is None
        else float(expect_number(dof, field="prediction.noise_dof", file=file, minimum=0.0))
    )

    def interval(key):
        value = get(key)
        if value is None and dof == np.inf:
            return np.nan, np.nan
        return numbers(f"prediction.{key}", value, 2)

    formulation = expect_choice(
        node.get("formulation", PER_TOUCH[0]), PER_TOUCH, field="prediction.formulation", file=file
    )
    effective = float(
        expect_number(
            get("effective_unknowns"), field="prediction.effective_unknowns", file=file, minimum=0.0
        )
    )
    if "noise_model" in node:
        m = node["noise_model"]
        terms = ("encoder_rad", "retract_step", "repeatability")
        if not isinstance(m, dict):
            raise InputError(
                f"expected a mapping of {', '.join(terms)}",
                file=file,
                field="prediction.noise_model",
            )
        expect_keys(m, terms, prefix="prediction.noise_model.", file=file, ignore=(LINE_KEY,))
        values = [
            float(
                expect_number(
                    m.get(term, 0.0), field=f"prediction.noise_model.{term}", file=file, minimum=0.0
                )
            )
            for term in terms
        ]
        if values[0] <= 0.0 and values[1] <= 0.0 and values[2] <= 0.0:
            raise InputError(
                f"needs one of {', '.join(terms)} positive (else every touch would weigh "
                "infinitely)",
                file=file,
                field="prediction.noise_model",
            )
        model = NoiseModel(*values, source="the calibrated file")
        sigma = float(
            expect_number(
                get("noise_scale"), field="prediction.noise_scale", file=file, minimum=0.0
            )
        )
        low, high = interval("noise_scale_interval")
    else:
        if formulation != PER_TOUCH[0]:  # a weighted fit's residuals are in its model's sigmas
            raise InputError(
                f"a {formulation} fit needs its noise_model, which the block lacks",
                file=file,
                field="prediction.noise_model",
            )
        model = None
        sigma = float(
            expect_number(
                get(f"noise_{unit}"), field=f"prediction.noise_{unit}", file=file, minimum=0.0
            )
        )
        low, high = interval(f"noise_interval_{unit}")
    return PredictiveModel(
        robot,
        formulation,
        planes,
        list(unknowns),
        covariance,
        NoiseEstimate(
            sigma, float(low), float(high), dof, model, source=str(node.get("noise_source", ""))
        ),
        effective,
    )


# -- predicting new touches -------------------------------------------------------------------


@dataclass(frozen=True)
class PlaneCheck:
    """One plane's held-out touches: their count, mean residual and its sd (correlation through
    the shared unknowns counted), z = mean / sd and whether it is flagged at MEAN_TEST_LEVEL;
    where re-registration could be judged, the misfit of the re-registered residuals (their
    quadratic form in the uninflated predictive covariance), its degrees of freedom and p-value,
    else ``unjudged``: why not; what the plane's pose came from."""

    label: str
    count: int
    mean: float
    mean_sd: float
    flagged: bool
    pose: str
    refitted: str  # what re-registration fits: "offset" or "offset and normal"
    misfit: float | None = None
    misfit_dof: int = 0
    misfit_p: float | None = None
    unjudged: str = ""
    noise_dof: float = np.inf  # nu, the noise level's degrees of freedom (inf: taken as known)

    @property
    def z(self) -> float:
        return self.mean / self.mean_sd if self.mean_sd > 0 else np.inf


@dataclass(frozen=True)
class TouchPrediction:
    """Per touch its tip (m, 3), ``residual`` (signed distance from its plane: as identified,
    as the planes file gives it, or re-registered) and its predictive ``sd``; per plane a
    :class:`PlaneCheck`; ``reregistered``: the planes re-registered on these touches first."""

    robot: Robot
    labels: np.ndarray
    tips: np.ndarray
    residual: np.ndarray
    sd: np.ndarray
    planes: list[PlaneCheck]
    reregistered: bool
    notes: list[str] = field(default_factory=list)
    gradient: np.ndarray | None = None  # (m, k): each residual's gradient in the unknowns
    unknowns_covariance: np.ndarray | None = None  # (k, k): their covariance
    noise_sd: np.ndarray | None = None  # (m,): each touch's noise sd
    inflation: float = 1.0  # nu / (nu - 2), Student's t's variance
    noise_dof: float = np.inf  # nu, the degrees of freedom of the noise level (inf: known)

    def __repr__(self) -> str:
        """The counts and RMS figures, not the arrays."""
        flagged = [check.label for check in self.planes if check.flagged]
        return (
            f"TouchPrediction({len(self.residual)} touches on {len(self.planes)} plane(s)"
            + (", re-registered" if self.reregistered else "")
            + f": residual RMS {format_number(self.realised_rms)}, predicted "
            f"{format_number(self.predicted_rms)} {self.robot.length_unit}; mean residual "
            f"beyond its sd on {', '.join(flagged) or 'no plane'})"
        )

    def covariance(self) -> np.ndarray:
        """The predictive covariance (m, m) of the residuals as identified (before any
        re-registration): the unknowns' covariance propagated through the gradients, which
        correlates touches through the shared unknowns, plus the touch noise; times the
        inflation."""
        G = self.gradient
        shared = G @ self.unknowns_covariance @ G.T
        return (shared + np.diag(self.noise_sd**2)) * self.inflation

    @property
    def predicted_rms(self) -> float:
        return float(np.sqrt(np.mean(self.sd**2)))

    @property
    def realised_rms(self) -> float:
        return float(np.sqrt(np.mean(self.residual**2)))

    def summary(self) -> str:
        """What ``planecal predict --planes`` prints: the RMS residual against the predicted one,
        and per plane its mean residual, whether it differs from zero and what that suggests."""
        unit = self.robot.length_unit
        head = (
            f"{len(self.residual)} touches on {len(self.planes)} plane(s)"
            + (", planes re-registered on these touches first" if self.reregistered else "")
            + f": residual RMS {format_number(self.realised_rms)} {unit}, "
        )
        from planecal.models.formatting import wrapped

        if not np.isfinite(self.inflation):  # nu <= 2: no sd, no verdict
            why = _NO_INTERVAL.format(nu=format_number(self.noise_dof, 3))
            lines = [head + f"predicted: none ({why})"] + [
                f"  plane {check.label} ({check.count} touches, pose {check.pose}): mean residual "
                + ("before re-registering " if self.reregistered else "")
                + f"{format_number(check.mean)} {unit}: cannot judge (no interval)"
                for check in self.planes
            ]
            return "\n".join(wrapped(lines + self.notes))
        head += f"predicted {format_number(self.predicted_rms)} {unit}"
        lines = [head] + [_plane_line(check, unit, self.reregistered) for check in self.planes]
        return "\n".join(wrapped(lines + self.notes))


def _plane_line(check: PlaneCheck, unit: str, reregistered: bool) -> str:
    f = format_number
    text = (
        f"  plane {check.label} ({check.count} touches, pose {check.pose}): mean residual "
        + ("before re-registering " if reregistered else "")
        + f"{f(check.mean)} {unit}, sd {f(check.mean_sd)} {unit} ({f(check.z, 3)} sd)"
    )
    if reregistered:
        text += f"; re-registered ({check.refitted} fitted on these touches)"
        if check.misfit_p is None:
            return text + f": cannot judge the fit ({check.unjudged})"
        verdict = (
            "within their sd"
            if check.misfit_p >= MEAN_TEST_LEVEL
            else "beyond their sd: an error the model lacks, beyond any move of the plane"
        )
        return text + f", {_misfit_text(check)}: {verdict}"
    if not check.flagged:
        return text + ": within its sd"
    text += f": differs from 0 at the {MEAN_TEST_LEVEL:.0%} level"
    if check.misfit_p is None:
        return text + (
            f"; cannot tell a moved plane from an error the model lacks ({check.unjudged}): "
            "re-touch three points to re-register it (`reregister=True`); a shift that stays after "
            "re-registering is an error the model lacks"
        )
    if check.misfit_p >= MEAN_TEST_LEVEL:
        return text + (
            f"; re-registering its {check.refitted} explains it ({_misfit_text(check)}): the "
            "plane moved between sessions (re-touch three points to re-register it, "
            "`reregister=True`), or an error the model lacks shifts all its touches alike"
        )
    return text + (
        f"; re-registering its {check.refitted} does not explain it ({_misfit_text(check)}): an "
        "error the model lacks (e.g. joint compliance), beyond any move of the plane"
    )


def _misfit_text(check: PlaneCheck) -> str:
    """The re-registration's misfit test as the summary states it: chi-square for a noise level
    taken as known, else F against the noise's degrees of freedom."""
    f, dof = format_number, check.misfit_dof
    test = (
        f"chi-square {f(check.misfit, 3)} on {dof} dof"
        if not np.isfinite(check.noise_dof)
        else f"misfit {f(check.misfit, 3)} on {dof} dof, F({dof}, {f(check.noise_dof, 4)})"
    )
    return f"{test}, p = {f(check.misfit_p, 2)}"


def predict_touches(
    model: PredictiveModel,
    touches: TouchSet,
    planes: PlaneSet | None = None,
    reregister: bool = False,
) -> TouchPrediction:
    """Residuals of ``touches`` from their planes and their predictive sd (see the module text);
    a pose the planes file gives (normal, offset) replaces the identified one and is taken as
    exact.  ``reregister``: each plane's offset, and its normal where its normal is not known
    and its touches span the plane (3 or more, not all on one line), fitted to these touches
    before scoring."""
    robot, labels = model.robot, np.asarray(touches.labels)
    given = {} if planes is None else planes.planes
    poses, sources, notes = {}, {}, []
    for label in touches.plane_labels:
        spec = given.get(label)
        known = model.planes.get(label)
        normal = None if spec is None else spec.normal
        offset = None if spec is None else spec.offset
        if known is None and (normal is None or offset is None):
            first = touches.rows_of[label][0]
            line = None if touches.lines is None else int(touches.lines[first])
            raise InputError(
                f"plane {label!r} was not identified by the calibration"
                + ("" if spec is None else " and the planes file does not give its pose")
                + f" (identified: {', '.join(model.planes) or 'none'})"
                + ("" if line is None else "; its first touch is on this line"),
                file=touches.source,
                line=line,
                field="plane",
            )
        n = np.asarray(known.normal if normal is None else normal, dtype=float)
        c = float(known.offset if offset is None else offset)
        poses[label] = (n, c, known if normal is None else None, known if offset is None else None)
        replaced = [
            part
            for part, value in (("normal", normal), ("offset", offset))
            if value is not None and known is not None and getattr(known, f"{part}_fitted")
        ]
        state = [
            "given"
            if value is not None
            else "identified"
            if known is not None and getattr(known, f"{part}_fitted")
            else "known"
            for part, value in (("normal", normal), ("offset", offset))
        ]
        sources[label] = (
            state[0] if state[0] == state[1] else f"normal {state[0]}, offset {state[1]}"
        )
        if replaced:
            notes.append(
                f"plane {label}: the planes file's {' and '.join(replaced)} replace(s) the "
                "identified one(s); what the calibration could not identify and absorbed in "
                "them shifts these residuals by an amount no sd here covers"
            )
    index = {name: i for i, name in enumerate(model.unknowns)}
    free = [robot.parameter_names.index(name) for name in model.free_names]
    order = np.argsort(free)
    columns = np.array(free, dtype=int)[order]
    tips, J = tip_jacobian(robot, touches.readings, columns=columns if len(columns) else None)
    if not len(columns):
        J = J[:, :, :0]
    normals = np.array([poses[label][0] for label in labels]).reshape(-1, 3)
    offsets = np.array([poses[label][1] for label in labels])
    residual = np.einsum("mc,mc->m", normals, tips) - offsets
    G = np.zeros((len(labels), len(model.unknowns)))
    free_cols = [index[name] for name in np.array(model.free_names)[order]] if len(free) else []
    G[:, free_cols] = np.einsum("mc,mcj->mj", normals, J)
    for label in touches.plane_labels:
        rows = touches.indices_of(label)
        n, _, normal_from, offset_from = poses[label]
        if normal_from is not None and normal_from.normal_fitted:
            for j, u in enumerate(tangent_basis(n)):
                G[rows, index[f"tilt{j + 1}_{normal_from.group}"]] = tips[rows] @ u
        if offset_from is not None and offset_from.offset_fitted:
            G[rows, index[f"offset_{offset_from.group}"]] = -1.0
    noise_sd = model.noise.touch_sd(robot, touches.readings, normals)
    inflation = model.noise.inflation
    sd = np.sqrt((np.einsum("mi,ij,mj->m", G, model.covariance, G) + noise_sd**2) * inflation)
    checks = []
    critical = normal_quantile(1.0 - MEAN_TEST_LEVEL / 2.0)
    w, V = np.linalg.eigh(model.covariance) if len(model.unknowns) else (np.zeros(0), G[:0, :0])
    factor = V * np.sqrt(np.clip(w, 0.0, None))  # C = factor factor
    out_residual, out_sd = residual.copy(), sd.copy()
    for label in touches.plane_labels:
        rows = touches.indices_of(label)
        m = len(rows)
        g_mean = G[rows].mean(axis=0)
        mean = float(residual[rows].mean())
        mean_sd = float(
            np.sqrt(
                (g_mean @ model.covariance @ g_mean + np.mean(noise_sd[rows] ** 2) / m) * inflation
            )
        )
        n = poses[label][0]
        normal_from = poses[label][2]
        tilt = m >= 3 and normal_from is not None and normal_from.normal_fitted
        H = np.column_stack([-np.ones(m)] + [tips[rows] @ u for u in tangent_basis(n)])
        if tilt and _rank(H) < 3:  # the tips repeat one point or lie on a line: no normal
            tilt = False
            notes.append(
                f"plane {label}: its {m} touches "
                + ("repeat one point" if _rank(H) < 2 else "lie on one line")
                + ", which fixes no normal: re-registering fits its offset only"
            )
        H = H if tilt else H[:, :1]
        B, variance = G[rows] @ factor, noise_sd[rows] ** 2
        kept_sd, misfit, dof = _reregistration(B, variance, inflation, H, residual[rows])
        p, unjudged = _misfit_p(misfit, dof, model.noise.dof, m, tilt)
        if unjudged:
            misfit = None
        rereg = _reregistered(tips[rows], n, residual[rows], tilt)
        if reregister:
            out_residual[rows] = rereg
            out_sd[rows] = kept_sd
        checks.append(
            PlaneCheck(
                label,
                m,
                mean,
                mean_sd,
                bool(np.isfinite(mean_sd) and abs(mean) > critical * mean_sd),
                sources[label],
                "offset and normal" if tilt else "offset",
                misfit,
                max(dof, 0),
                p,
                unjudged,
                float(model.noise.dof),
            )
        )
    return TouchPrediction(
        robot,
        labels,
        tips,
        out_residual,
        out_sd,
        checks,
        bool(reregister),
        notes,
        G,
        model.covariance,
        noise_sd,
        inflation,
        float(model.noise.dof),
    )


def _rank(H: np.ndarray) -> int:
    """The numerical rank of a plane's columns H (relative to its largest singular value)."""
    return numerical_rank(np.linalg.svd(H, compute_uv=False), RANK_TOLERANCE)


def _reregistration(B, variance, inflation: float, H, residual):
    """For one plane's m touches with predictive covariance inflation * S, S = diag(variance) +
    B B', and the plane's columns H (m, k): the sd of each residual after re-registering the
    plane (the diagonal of inflation * M S M, M the projection off H), and the misfit e' P e,
    P = S^-1 - S^-1 Q (Q' S^-1 Q)^-1 Q' S^-1 (= M (M S M)^+ M), Q an orthonormal basis of H's
    independent columns, with its degrees of freedom m - rank H; None where none are left.  With
    S known and Gaussian residuals whose mean a move of the plane explains, the misfit is
    chi-square; with S's level estimated on nu degrees of freedom, misfit / (m - rank H) is F.
    Woodbury's identity keeps it O(m k^2): no m x m matrix."""
    m = H.shape[0]
    U, values, _ = np.linalg.svd(H, full_matrices=False)
    rank = numerical_rank(values, RANK_TOLERANCE)
    Q = U[:, :rank]
    MB = B - Q @ (Q.T @ B)
    spread = np.sum(Q**2, axis=1)
    noise_part = variance - 2.0 * variance * spread + np.sum((Q @ (Q.T * variance @ Q)) * Q, axis=1)
    kept_sd = np.sqrt(np.clip((np.sum(MB**2, axis=1) + noise_part) * inflation, 0.0, None))
    dof = m - rank
    if dof < 1 or not np.all(variance > 0):
        return kept_sd, None, max(dof, 0)
    scaled = B / variance[:, None]
    inner = np.eye(B.shape[1]) + B.T @ scaled

    def solve(X):  # S^-1 X
        X = X / variance[:, None]
        return X - scaled @ np.linalg.solve(inner, B.T @ X)

    Y = solve(np.column_stack([residual, Q]))
    Se, SQ = Y[:, 0], Y[:, 1:]
    Qse = Q.T @ Se
    misfit = float(residual @ Se - Qse @ np.linalg.solve(Q.T @ SQ, Qse))
    return kept_sd, max(misfit, 0.0), dof  # a quadratic form: >= 0 up to rounding


def _misfit_p(misfit, dof: int, nu: float, m: int, tilt: bool) -> tuple[float | None, str]:
    """The p-value of a re-registration's misfit on ``dof`` degrees of freedom, the noise level
    estimated on ``nu`` (F; chi-square where nu is infinite: a level taken as known), or None and
    why it cannot be judged."""
    fitted = "offset and normal" if tilt else "offset"
    if misfit is None:
        if dof < 1:
            return None, (
                f"re-registering its {fitted} on {m} touch(es) leaves no degrees of freedom"
            )
        return None, "a touch's predicted noise sd is 0, so no misfit is defined"
    if np.isfinite(nu) and nu <= 2:
        return None, _NO_INTERVAL.format(nu=format_number(nu, 3))
    with np.errstate(all="ignore"):
        p = float(chi2_sf(dof, misfit) if not np.isfinite(nu) else f_sf(dof, nu, misfit / dof))
    if not np.isfinite(p):
        return None, f"its misfit {format_number(misfit, 3)} gives no finite p-value"
    return p, ""


_NO_INTERVAL = (
    "no interval exists: the noise is estimated on {nu} degrees of freedom, and Student's t has no "
    "variance on 2 or fewer"
)


def _reregistered(tips: np.ndarray, normal: np.ndarray, residual: np.ndarray, tilt: bool):
    """The touches' distances from their plane re-registered on them: the offset moved by the
    mean residual, or (``tilt``) the best-fit plane through their tips (total least squares),
    its normal on the side of ``normal``."""
    if not tilt:
        return residual - residual.mean()
    centre = tips.mean(axis=0)
    _, _, Vt = np.linalg.svd(tips - centre)
    fitted = Vt[-1] if Vt[-1] @ normal >= 0 else -Vt[-1]
    return (tips - centre) @ fitted
