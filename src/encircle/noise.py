r"""Measurement noise (32)-(33): :math:`\tilde r^i_{obj} = r_{obj} + w_i`.

Each leader's noise :math:`w_i` is zero-mean Gaussian with covariance W,
drawn once per sensor period and held in between, independent across leaders
and trials. Randomness comes only from an explicit :class:`numpy.random.Generator`.
"""

from __future__ import annotations

import numpy as np

from .errors import ScenarioError

__all__ = ["covariance_matrix", "draw_noise", "noise_factor"]


def covariance_matrix(value: float | list[list[float]] | np.ndarray, path: str) -> np.ndarray:
    """Validate W: a variance ``c >= 0`` meaning ``c I``, or a symmetric PSD 2x2 matrix."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        if not np.isfinite(arr) or arr < 0:
            raise ScenarioError(path, f"got {value!r}, expected a variance >= 0 (m^2)")
        return float(arr) * np.eye(2)
    if arr.shape != (2, 2) or not np.all(np.isfinite(arr)):
        raise ScenarioError(
            path, f"got {value!r}, expected a number or a 2x2 matrix of finite numbers"
        )
    if not np.allclose(arr, arr.T, rtol=0, atol=1e-12 * max(1.0, np.abs(arr).max())):
        raise ScenarioError(path, f"got {value!r}, expected a symmetric matrix")
    low = float(np.linalg.eigvalsh(arr).min())
    if low < -1e-12 * max(1.0, np.abs(arr).max()):
        raise ScenarioError(
            path,
            f"got {value!r} with eigenvalue {low:.3g}, expected a positive semi-definite matrix",
        )
    return arr


def noise_factor(cov: np.ndarray) -> np.ndarray:
    """A factor S with :math:`S S^T = W`, valid for singular W (from ``eigh``)."""
    vals, vecs = np.linalg.eigh(cov)
    return vecs * np.sqrt(np.clip(vals, 0.0, None))


def draw_noise(
    rng: np.random.Generator,
    samples: int,
    leaders: int,
    cov: np.ndarray,
    factor: np.ndarray | None = None,
) -> np.ndarray:
    """Noise for one trial, shape (samples, leaders, 2), m; ``factor``:
    :func:`noise_factor` of ``cov`` when the caller has it (a run's trials share it)."""
    z = rng.standard_normal((samples, leaders, 2))
    return z @ (noise_factor(cov) if factor is None else factor).T
