"""Base-parameter reduction of a linear parameterization ``y = Y θ`` (spec section 3).

For a given robot many columns of a regressor are zero or linear combinations of
others. Stacking the regressor over random samples and running QR with column
pivoting separates independent columns B from dependent ones D with
``Y_D = Y_B K``; then ``Y θ = Y_B (θ_B + K θ_D)`` and the controller adapts the
base parameters ``θ_base = θ_B + K θ_D``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg


@dataclass(frozen=True)
class BaseReduction:
    """Columns kept (``independent``), dropped (``dependent``) and ``K`` with Y_D = Y_B K."""

    n_full: int
    independent: np.ndarray  # int indices into the full column set, sorted
    dependent: np.ndarray
    K: np.ndarray  # (len(independent), len(dependent))

    @property
    def n_base(self) -> int:
        return len(self.independent)

    @classmethod
    def from_samples(cls, Y_stacked: np.ndarray, rtol: float = 1e-9) -> "BaseReduction":
        """Find the base columns of a regressor stacked over many random samples.

        ``Y_stacked`` is (rows, n_full). A column is independent when its pivoted-QR
        diagonal exceeds ``rtol`` times the largest one.
        """
        Y = np.asarray(Y_stacked, dtype=float)
        n = Y.shape[1]
        scale = np.linalg.norm(Y, axis=0)
        nonzero = scale > rtol * max(scale.max(), 1e-300)
        cols = np.flatnonzero(nonzero)
        Yn = Y[:, cols] / scale[cols]
        _, R, piv = scipy.linalg.qr(Yn, mode="economic", pivoting=True)
        d = np.abs(np.diag(R))
        rank = int(np.sum(d > rtol * d[0])) if d.size else 0
        indep = np.sort(cols[piv[:rank]])
        dep = np.setdiff1d(np.arange(n), indep)
        # Y_D = Y_B K by least squares on the samples (exact up to round-off).
        if dep.size:
            K, *_ = np.linalg.lstsq(Y[:, indep], Y[:, dep], rcond=None)
        else:
            K = np.zeros((indep.size, 0))
        K[np.abs(K) < 1e-12] = 0.0
        return cls(n, indep, dep, K)

    def reduce_regressor(self, Y: np.ndarray) -> np.ndarray:
        """Y_B: the independent columns of a full regressor (last axis)."""
        return Y[..., self.independent]

    def reduce_parameters(self, theta_full: np.ndarray) -> np.ndarray:
        """θ_base = θ_B + K θ_D, so that Y θ_full = Y_B θ_base."""
        theta_full = np.asarray(theta_full, dtype=float)
        return theta_full[self.independent] + self.K @ theta_full[self.dependent]
