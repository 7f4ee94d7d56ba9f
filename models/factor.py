"""The normal equations of a linearisation, or its R factor, accumulated over chunks of rows.

Every consumer of a linearisation needs only small matrices: the Gram matrix ``J'J``, the
gradient ``J'r`` and ``r'r`` (the solver's normal equations), or, where rank and conditioning
must be judged to full precision (the identifiability analysis, the covariance, a solver step
on a nearly singular system), the triangle ``top`` of ``[J | r] = Q top`` (at most n + 1 rows
whatever the number of residuals N): ``J'J = R'R`` and ``J'r = R'z`` with ``R = top[:, :n]``,
``z = top[:, n]``, and ``|J h + r|^2 = |R h + z|^2 + const``.  :class:`FactorBuilder` folds chunk
after chunk into either, so a tall Jacobian never has to exist in one piece: memory stays at
one chunk, the triangle is as accurate as a QR of the whole, and the Gram matrix costs one
matrix product per chunk (a QR is BLAS-2 bound on these narrow blocks, several times slower).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .numerics import lapack


@dataclass(frozen=True)
class Factor:
    """``gram`` = J'J, ``gradient`` = J'r, ``rss`` = r'r (summed from the residuals themselves) and,
    where computed, ``top``, the triangle of QR([J | r]); ``summed``: gram and gradient summed
    over the rows where there is a triangle too (else, with one, they are R'R and R'z)."""

    gram: np.ndarray
    gradient: np.ndarray
    rss: float
    top: np.ndarray | None = None
    summed: bool = False

    @property
    def R(self) -> np.ndarray:
        return self.top[:, :-1]

    @property
    def z(self) -> np.ndarray:
        return self.top[:, -1]

    def select(self, columns) -> Factor:
        """The triangular factor of the Jacobian restricted to ``columns`` (the same residual)."""
        keep = np.append(np.asarray(columns, dtype=int), self.top.shape[1] - 1)
        return triangular(np.linalg.qr(self.top[:, keep], mode="r"), self.rss)

    def updated(self, added=(), removed=(), rss: float | None = None) -> Factor:
        """These normal equations with the rows of the factors ``added`` folded in and those of
        ``removed`` taken out (J'J and J'r are sums over rows, so a few touches more or fewer cost
        their own rows only); ``rss``: r'r of the result, summed from its residuals where the
        caller has them (a difference of sums loses the small ones' digits)."""
        gram, gradient = self.gram.copy(), self.gradient.copy()
        total = self.rss
        for sign, factors in ((1.0, added), (-1.0, removed)):
            for other in factors:
                gram += sign * other.gram
                gradient += sign * other.gradient
                total += sign * other.rss
        return Factor(gram, gradient, total if rss is None else float(rss))


def triangular(top: np.ndarray, rss: float) -> Factor:
    R, z = top[:, :-1], top[:, -1]
    return Factor(R.T @ R, R.T @ z, rss, top)


class FactorBuilder:
    """Fold chunks of rows ``(J_chunk, r_chunk)`` into the triangle (``triangular``) or the Gram
    matrix of ``[J | r]``; with ``both``, into the two from the same chunks, each as its own fold
    gives it (where a consumer of the Gram matrix may need the triangle too: one pass, not two)."""

    def __init__(self, n_columns: int, triangular: bool, both: bool = False):
        self.triangular, self.summed, self.rss = triangular or both, not triangular, 0.0
        self.top = np.zeros((0, n_columns + 1))
        self.gram = np.zeros((n_columns + 1, n_columns + 1))

    def add(self, J: np.ndarray, r: np.ndarray) -> None:
        rows = len(self.top) if self.triangular else 0
        block = np.empty((rows + len(r), self.gram.shape[1]), order="F")
        block[:rows] = self.top
        block[rows:, :-1] = J
        block[rows:, -1] = r
        self.rss += float(r @ r)
        if self.summed:  # the chunk's rows alone, laid out as a Gram-only fold has them
            chunk = np.asfortranarray(block[rows:]) if rows else block
            self.gram += chunk.T @ chunk
        if self.triangular:
            packed = lapack.dgeqrf(block, overwrite_a=True)[0]
            self.top = np.triu(packed[: min(len(block), block.shape[1])])

    def factor(self) -> Factor:
        if not self.summed:
            return triangular(self.top, self.rss)
        if not self.triangular:
            return Factor(self.gram[:-1, :-1], self.gram[:-1, -1], self.rss)
        return Factor(self.gram[:-1, :-1], self.gram[:-1, -1], self.rss, self.top, summed=True)


def factor_of(
    J: np.ndarray, r: np.ndarray, chunk: int, triangular: bool, both: bool = False
) -> Factor:
    """The factor of a Jacobian held whole, folded ``chunk`` rows at a time (see
    :class:`FactorBuilder`)."""
    builder = FactorBuilder(J.shape[1], triangular, both)
    for lo in range(0, max(len(r), 1), chunk):
        builder.add(J[lo : lo + chunk], r[lo : lo + chunk])
    return builder.factor()
