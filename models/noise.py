"""The measurement noise model of a touch, and the per-touch variance of its signed plane distance.

Per touch i on a plane with unit normal n: encoder noise N(0, s_q^2) on each joint reading gives
variance s_q^2 |J_q(q_i)' n|^2; the probe's retract steps put the recorded point uniformly within
one step of the trigger point, variance retract_step^2 / 12 (the half-step mean shift is absorbed
by the plane offset); probe repeatability adds s_rep^2.  J_q is the theta columns of the
identification Jacobian, so the variance costs no extra kinematics.  Where the model is not known,
:func:`estimate_noise` fits the encoder and constant components to an unweighted fit's residuals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .checks import expect_number
from .errors import InputError
from .kinematics import Robot

MIN_DOF_PER_COMPONENT = 10  # residual degrees of freedom per variance component estimated
REWEIGHTINGS = 3  # generalised least-squares passes of the variance components' fit
# residuals left out of the components' fit (false triggers): first those beyond COARSE_SIGMAS
# robust sigmas of all residuals (wide: legitimate ones differ in variance), then in each pass
# those beyond OUTLIER_SIGMAS standard deviations of their own fitted variance
COARSE_SIGMAS = 8.0
OUTLIER_SIGMAS = 4.0
# touches the components are fitted to: above this a seeded sample, the leverages (about n / N
# each) left out; two components estimated from 20 000 touches have relative sd about 1 %
EXACT_DESIGN_TOUCHES = 20_000
# the least fitted variance a squared residual is weighed with, of their mean: a touch's variance
# includes the probe's, and a near-zero fitted one would let one touch decide the fit
VARIANCE_FLOOR = 0.01


@dataclass(frozen=True)
class NoiseModel:
    """Encoder standard deviation (the robot's angle unit as the solver sees it: rad), probe retract
    step and repeatability (length unit); ``source`` says whether it was given or estimated."""

    encoder: float = 0.0
    retract_step: float = 0.0
    repeatability: float = 0.0
    source: str = "given"

    def __post_init__(self):
        for name in ("encoder", "retract_step", "repeatability"):
            expect_number(getattr(self, name), field=name, minimum=0.0)
        if self.constant_variance <= 0.0 and self.encoder <= 0.0:
            raise InputError(
                "a noise model needs a positive `encoder`, `retract_step` or `repeatability` "
                "(every touch would weigh infinitely)"
            )

    @property
    def constant_variance(self) -> float:
        """The part of every touch's variance that does not depend on the configuration."""
        return self.retract_step**2 / 12.0 + self.repeatability**2

    def variance(self, joint_jacobian: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """Variance of each touch's signed plane distance, from the joint Jacobians (m, 3, n) and
        the
        unit normals (m, 3) of the touches' planes."""
        return self.encoder**2 * encoder_gain(joint_jacobian, normals) + self.constant_variance

    def describe(self) -> str:
        parts = [
            f"encoder {self.encoder:.3g} rad",
            f"retract step {self.retract_step:.3g}",
            f"repeatability {self.repeatability:.3g}",
        ]
        return f"{self.source}: " + ", ".join(parts)


def encoder_gain(joint_jacobian: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """|J_q' n|^2 per touch: the plane-distance variance of unit encoder noise."""
    projected = np.einsum("mc,mcj->mj", np.asarray(normals, dtype=float), joint_jacobian)
    return np.sum(projected**2, axis=1)


def theta_columns(robot: Robot) -> list[int]:
    """Indices of the theta parameters: their Jacobian columns are the joint Jacobian."""
    return [row["theta"] for row in robot.layout()]


def variance_design(gain: np.ndarray, jacobian: np.ndarray) -> np.ndarray:
    """(N, 2): the expected squared residuals of a least-squares fit with residual Jacobian
    ``jacobian`` (N, n) are E r_i^2 = a c_i + b d_i where each touch's error has variance
    a g_i + b: r = M e with M = I - H, H = U U' the fit's hat matrix, so E r^2 = (M o M)(a g + b)
    with c = (M o M) g = g (1 - 2 h) + diag(U G U'), G = U' diag(g) U, and d = (M o M) 1 = 1 - h,
    h the leverages (the MINQUE of C. R. Rao, "Estimation of heteroscedastic variances in linear
    models", JASA 65, 1970): exact for a linear model, where the leverage-blind (dof/N)(a g + b)
    shrinks the high-leverage, high-gain touches' share."""
    U, singular, _ = np.linalg.svd(np.asarray(jacobian, dtype=float), full_matrices=False)
    U = U[:, singular > singular.max() * max(jacobian.shape) * np.finfo(float).eps]
    h = np.einsum("ij,ij->i", U, U)
    G = (U.T * gain) @ U
    c = gain * (1.0 - 2.0 * h) + np.einsum("ij,jk,ik->i", U, G, U)
    return np.column_stack([c, 1.0 - h])


def estimate_noise(
    gain: np.ndarray, residuals: np.ndarray, dof: int, design: np.ndarray | None = None
) -> NoiseModel:
    """The two variance components (encoder, constant) from the residuals of an unweighted fit
    with ``dof`` residual degrees of freedom (:func:`fit_components`); the constant part is
    reported as repeatability."""
    return tested_noise(gain, residuals, dof, design)[0]


def tested_noise(
    gain: np.ndarray, residuals: np.ndarray, dof: int, design: np.ndarray | None = None
) -> tuple[NoiseModel, float]:
    """:func:`estimate_noise` and the test statistic of its encoder part, from one fit."""
    a, b, t = fit_components(gain, residuals, dof, design)
    if b <= 0:  # keep every weight finite: a floor of 1e-6 of the mean variance
        b = 1e-6 * float(np.mean(a * gain))
    model = NoiseModel(
        encoder=float(np.sqrt(a)), repeatability=float(np.sqrt(b)), source="estimated"
    )
    return model, t


def fit_components(
    gain: np.ndarray, residuals: np.ndarray, dof: int, design: np.ndarray | None = None
) -> tuple[float, float, float]:
    """(a, b, t): E r_i^2 = a c_i + b d_i with ``design`` (c, d) (:func:`variance_design`;
    where not given the leverage-blind (dof/N)(g_i, 1), g_i the encoder gain), fitted by
    non-negative least squares, then re-weighted: a squared Gaussian residual has variance
    2 v_i^2 (v_i its fitted variance, floored at VARIANCE_FLOOR of the mean squared residual), so
    rows divided by v_i give the generalised least-squares estimate, more efficient where the
    variances differ (REWEIGHTINGS passes), outliers left out (see COARSE_SIGMAS).  ``t`` is the
    unconstrained last pass's a over its standard error from the heteroskedasticity-consistent
    sandwich (H. White, *Econometrica* 48, 1980), so the residuals' own distribution, not a
    Gaussian's, sets it: the one-sided test of an encoder component."""
    N = len(residuals)
    if dof < 2 * MIN_DOF_PER_COMPONENT:
        raise InputError(
            f"{dof} residual degrees of freedom are too few to estimate the two noise components "
            f"(at least {2 * MIN_DOF_PER_COMPONENT}): give the noise model (`noise_model`)",
            field="noise_model",
        )
    A = np.column_stack([gain, np.ones(N)]) * (dof / N) if design is None else design
    scale = np.abs(A).max(axis=0)
    scale[scale == 0] = 1.0
    r = np.asarray(residuals, dtype=float)
    squares = r**2
    spread = 1.4826 * float(np.median(np.abs(r - np.median(r))))
    keep = np.abs(r - np.median(r)) <= COARSE_SIGMAS * spread if spread > 0 else np.ones(N, bool)
    rows = keep.astype(float)
    for _ in range(REWEIGHTINGS + 1):
        a, b = nonnegative_pair(A / scale * rows[:, None], squares * rows)
        fitted = np.maximum(
            A / scale @ np.array([a, b]), VARIANCE_FLOOR * float(np.mean(squares[keep]))
        )
        keep = squares <= OUTLIER_SIGMAS**2 * fitted
        rows = keep / fitted
    X, y = A / scale * rows[:, None], squares * rows
    beta = np.linalg.lstsq(X, y, rcond=None)[0]
    bread = np.linalg.pinv(X.T @ X)
    meat = (X.T * (y - X @ beta) ** 2) @ X
    se = float(np.sqrt(max((bread @ meat @ bread)[0, 0], 0.0)))
    t = float(beta[0] / se) if se > 0 else (np.inf if beta[0] > 0 else 0.0)
    return a / scale[0], b / scale[1], t


def nonnegative_pair(A: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """min |A x - y| over x >= 0 for two columns: the unconstrained solution where it is
    non-negative, else the better of the two one-column fits clipped at 0 (the KKT points of a
    two-variable problem; scipy's nnls would cost its import on the calibration's path)."""
    full = np.linalg.lstsq(A, y, rcond=None)[0]
    if np.all(full >= 0):
        return float(full[0]), float(full[1])
    candidates = []
    for k in (0, 1):
        column = A[:, k]
        norm = float(column @ column)
        x = np.zeros(2)
        x[k] = max(float(column @ y) / norm, 0.0) if norm > 0 else 0.0
        candidates.append((float(np.sum((A @ x - y) ** 2)), x))
    x = min(candidates, key=lambda item: item[0])[1]
    return float(x[0]), float(x[1])
