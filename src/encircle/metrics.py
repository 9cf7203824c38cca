r"""Control objectives C1-C3 as error signals and summary metrics (NOTES section 7).

* C1 :math:`e^{rad}_i = \|r_{vv,i} - r_{vobj}\| - \xi`;
* C2 :math:`e^{sp}_i = \operatorname{wrap}(\phi_{i+1} - \phi_i - (a_{i+1} - a_i))`,
  :math:`\phi_i = \angle(r_{vv,i} - r_{vobj})`, vehicle N+1 being vehicle 1;
* C3 :math:`e^{hd}_i = \operatorname{wrap}(\theta_i - \theta_{obj})`.

The virtual target here is the *true* one (from the true target), whatever
the leaders estimate. For the speed-adaptive formation (25) the spacing error
is measured against the nominal angles :math:`a_i`, so it does not vanish
while the target moves: that is the formation's purpose.
"""

from __future__ import annotations

import numpy as np

from .formation import wrap_angle

__all__ = ["METRIC_NAMES", "objective_errors", "summary_metrics"]

METRIC_NAMES = (
    "final_max_abs_err_radius",
    "final_max_abs_err_spacing",
    "final_max_abs_err_heading",
    "settling_time_radius",
)


def objective_errors(
    x_vv: np.ndarray,
    y_vv: np.ndarray,
    theta: np.ndarray,
    x_vobj: np.ndarray,
    y_vobj: np.ndarray,
    target_theta: np.ndarray,
    radius: float,
    angles: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """C1-C3 errors.

    Parameters
    ----------
    x_vv, y_vv, theta : numpy.ndarray, shape (..., n_t, N)
        Virtual-vehicle positions (m) and headings (rad).
    x_vobj, y_vobj, target_theta : numpy.ndarray, shape (n_t,)
        True virtual target (m) and target heading (rad).
    radius : float
        :math:`\\xi`, m.
    angles : numpy.ndarray, shape (N,)
        Assigned angles, rad.

    Returns
    -------
    err_radius (m), err_spacing (rad), err_heading (rad), each of shape (..., n_t, N).
    """
    dx = x_vv - x_vobj[:, None]
    dy = y_vv - y_vobj[:, None]
    err_radius = np.hypot(dx, dy) - radius
    phi = np.arctan2(dy, dx)
    assigned = np.roll(angles, -1) - angles
    err_spacing = wrap_angle(np.roll(phi, -1, axis=-1) - phi - assigned)
    err_heading = wrap_angle(theta - target_theta[:, None])
    return err_radius, err_spacing, err_heading


def summary_metrics(
    time: np.ndarray,
    err_radius: np.ndarray,
    err_spacing: np.ndarray,
    err_heading: np.ndarray,
    radius: float,
    *,
    tail: float = 0.1,
    settle_fraction: float = 0.05,
) -> dict[str, np.ndarray]:
    """Per-trial summary metrics.

    ``final_max_abs_err_*`` is the largest over vehicles of the mean absolute
    error over the last ``tail`` fraction of the run; ``settling_time_radius``
    is the time from which on every :math:`|e^{rad}_i| \\le` ``settle_fraction``
    :math:`\\cdot\\xi` (NaN when that never holds up to the end).

    Parameters
    ----------
    time : numpy.ndarray, shape (n_t,)
    err_radius, err_spacing, err_heading : numpy.ndarray, shape (T, n_t, N)

    Returns
    -------
    dict of numpy.ndarray, each of shape (T,)
    """
    start = time[0] + (1.0 - tail) * (time[-1] - time[0])
    window = time >= start - 1e-12
    out: dict[str, np.ndarray] = {}
    for name, err in (
        ("radius", err_radius),
        ("spacing", err_spacing),
        ("heading", err_heading),
    ):
        out[f"final_max_abs_err_{name}"] = np.abs(err[:, window, :]).mean(axis=1).max(axis=1)
    bad = (np.abs(err_radius) > settle_fraction * radius).any(axis=2)  # (T, n_t)
    settle = np.full(bad.shape[0], np.nan)
    for k in range(bad.shape[0]):
        idx = np.flatnonzero(bad[k])
        if idx.size == 0:
            settle[k] = time[0]
        elif idx[-1] < time.size - 1:
            settle[k] = time[idx[-1] + 1]
    out["settling_time_radius"] = settle
    return out
