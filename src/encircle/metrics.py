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

from dataclasses import dataclass

import numpy as np

from .formation import wrap_angle

__all__ = [
    "ENSEMBLE_METRICS",
    "FILTER_WINDOW",
    "FINAL_WINDOW",
    "METRICS",
    "QUANTILES",
    "RUN_METRICS",
    "SAFETY_METRICS",
    "SETTLE_FRACTION",
    "SUMMARY_METRICS",
    "Metric",
    "body_metrics",
    "filter_window",
    "final_window",
    "objective_errors",
    "summary_metrics",
]

#: Fraction of the run, at its end, over which the final C1-C3 errors are averaged.
FINAL_WINDOW = 0.1
#: The settling time is the time from which every |C1| <= SETTLE_FRACTION * xi.
SETTLE_FRACTION = 0.05
#: Fraction of the run, at its end, over which the filter RMSE is taken.
FILTER_WINDOW = 0.5
#: Probabilities of the ensemble percentiles of a metrics-only run.
QUANTILES = (0.05, 0.5, 0.95)


@dataclass(frozen=True)
class Metric:
    """One summary metric: the single description every table, file and plot reads.

    Attributes
    ----------
    name : str
        Key in :attr:`encircle.Result.metrics`, ``metrics.json``, sweep stores.
    unit : str
        SI unit (``"1"`` for a count or a flag).
    long_name : str
        One-line meaning, as written into netCDF attributes.
    objective : str
        ``"C1"``, ``"C2"``, ``"C3"``, ``"filter"`` or ``"run"``.
    window : str
        The part of the run it is computed over, in words.
    label : str
        Short label for tables (the CLI's metrics table).
    worst : str
        ``"max"`` or ``"min"``: which end of the trials' values is the worst case
        (:attr:`encircle.Result.metrics`).
    """

    name: str
    unit: str
    long_name: str
    objective: str
    window: str
    label: str
    worst: str = "max"


_FINAL = f"last {FINAL_WINDOW:.0%} of the run"
_HALF = f"last {FILTER_WINDOW:.0%} of the run"

#: Per-trial summary metrics of every run, in table order.
SUMMARY_METRICS: tuple[Metric, ...] = (
    Metric(
        "final_max_abs_err_radius",
        "m",
        "largest over vehicles of the final-window mean |C1|",
        "C1",
        _FINAL,
        "radius error |‖r_vv,i − r_vobj‖ − ξ|, final",
    ),
    Metric(
        "settling_time_radius",
        "s",
        f"time from which every |C1| <= {SETTLE_FRACTION:.0%} of xi; NaN if never",
        "C1",
        "whole run",
        f"settling time (within {SETTLE_FRACTION * 100:g} % of ξ)",
    ),
    Metric(
        "final_max_abs_err_spacing",
        "rad",
        "largest over vehicles of the final-window mean |C2|",
        "C2",
        _FINAL,
        "spacing error |Δφ − Δa|, final",
    ),
    Metric(
        "final_max_abs_err_heading",
        "rad",
        "largest over vehicles of the final-window mean |C3|",
        "C3",
        _FINAL,
        "heading error |θ_i − θ_obj|, final",
    ),
    Metric(
        "filter_rmse",
        "m",
        "RMS filter error over leaders, second half of the run",
        "filter",
        _HALF,
        "RMS error of the leaders' estimate (34)",
    ),
    Metric(
        "target_velocity_rmse",
        "m/s",
        "RMS error of the leaders' Kalman estimates of the target velocity over leaders, "
        'second half of the run (filter.target_velocity = "estimated"; NaN otherwise)',
        "filter",
        _HALF,
        "RMS error of the estimated velocity",
    ),
)

#: Body and safety-filter metrics of every run, safety filter on or off (part of the summary).
SAFETY_METRICS: tuple[Metric, ...] = (
    Metric(
        "min_separation",
        "m",
        "smallest distance between two body centres (x, y) over the run",
        "safety",
        "whole run",
        "smallest body-centre separation",
        "min",
    ),
    Metric(
        "min_target_distance",
        "m",
        "smallest distance between a body centre and the target over the run",
        "safety",
        "whole run",
        "smallest body-centre distance to the target",
        "min",
    ),
    Metric(
        "collisions",
        "1",
        "pairs of vehicles whose bodies (discs of safety.robot_radius) ever overlapped",
        "safety",
        "whole run",
        "colliding pairs",
    ),
    Metric(
        "safety_infeasible",
        "1",
        "vehicle commands whose safety QP was infeasible (relaxed fallback used)",
        "safety",
        "whole run",
        "infeasible safety solves",
    ),
    Metric(
        "safety_deadlocks",
        "1",
        "vehicles held by the safety filter away from their circle, nearly at rest relative "
        "to the target, for a whole deadlock window (runs that keep metrics, filter on)",
        "safety",
        "sliding 5 s window",
        "deadlocked vehicles",
    ),
    Metric(
        "start_redraws",
        "1",
        "random initial poses redrawn to start inside the safe set",
        "safety",
        "initial poses",
        "redrawn initial poses",
    ),
)
SUMMARY_METRICS = SUMMARY_METRICS + SAFETY_METRICS

#: Metrics of a run as a whole that sweeps store beside the summary metrics.
RUN_METRICS: tuple[Metric, ...] = (
    Metric(
        "divergence_time",
        "s",
        "time of the numerical failure; NaN when the run finished",
        "run",
        "whole run",
        "divergence time",
    ),
    Metric(
        "diverged",
        "1",
        "the run raised NumericalError (diverged or non-finite)",
        "run",
        "whole run",
        "diverged",
    ),
)

#: Ensemble percentiles over trials of the worst vehicle's C1-C3 errors (record="metrics").
ENSEMBLE_METRICS: tuple[Metric, ...] = tuple(
    Metric(
        f"quantile_err_{what}",
        unit,
        f"ensemble percentiles over trials of max_i |{objective}|",
        objective,
        "every ensemble instant",
        f"{what} error percentiles",
    )
    for what, unit, objective in (
        ("radius", "m", "C1"),
        ("spacing", "rad", "C2"),
        ("heading", "rad", "C3"),
    )
)

#: Every metric by name.
METRICS: dict[str, Metric] = {
    m.name: m for m in (*SUMMARY_METRICS, *RUN_METRICS, *ENSEMBLE_METRICS)
}


def final_window(time: np.ndarray) -> np.ndarray:
    """Mask of the instants in the final window (the last :data:`FINAL_WINDOW` of the run)."""
    return time >= time[0] + (1.0 - FINAL_WINDOW) * (time[-1] - time[0]) - 1e-12


def filter_window(time: np.ndarray) -> np.ndarray:
    """Mask of the instants over which the filter RMSE is taken (the second half)."""
    return time >= time[0] + (1.0 - FILTER_WINDOW) * (time[-1] - time[0])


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
    tail: float = FINAL_WINDOW,
    settle_fraction: float = SETTLE_FRACTION,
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


def body_metrics(
    x: np.ndarray,
    y: np.ndarray,
    target_x: np.ndarray,
    target_y: np.ndarray,
    robot_radius: float,
) -> dict[str, np.ndarray]:
    r"""The body metrics of recorded positions.

    :math:`\min_{k, i<j} \|r_i(t_k) - r_j(t_k)\|` (``min_separation``),
    :math:`\min_{k, i} \|r_i(t_k) - r_{obj}(t_k)\|` (``min_target_distance``) and the
    number of pairs :math:`i < j` with :math:`\|r_i(t_k) - r_j(t_k)\| < 2\rho` at some
    :math:`t_k` (``collisions``), with :math:`r_i = (x_i, y_i)` the body centre.

    Parameters
    ----------
    x, y : numpy.ndarray, shape (T, n_t, N)
        Body centres, m.
    target_x, target_y : numpy.ndarray, shape (n_t,)
        Target position, m.
    robot_radius : float
        :math:`\rho`, m.

    Returns
    -------
    dict of numpy.ndarray, each of shape (T,)
    """
    n = x.shape[-1]
    sep2 = np.full(x.shape[0], np.inf)
    hits = np.zeros(x.shape[0])
    limit = (2.0 * robot_radius) ** 2
    for i in range(n - 1):
        dx = x[..., i, None] - x[..., i + 1 :]
        dy = y[..., i, None] - y[..., i + 1 :]
        d2 = dx * dx + dy * dy  # (T, n_t, N - i - 1)
        sep2 = np.minimum(sep2, d2.min(axis=(1, 2)))
        hits += (d2 < limit).any(axis=1).sum(axis=1)
    tx = x - target_x[:, None]
    ty = y - target_y[:, None]
    t2 = (tx * tx + ty * ty).min(axis=(1, 2))
    return {
        "min_separation": np.sqrt(sep2),
        "min_target_distance": np.sqrt(t2),
        "collisions": hits,
    }
