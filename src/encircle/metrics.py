r"""Control objectives C1-C3 as error signals and summary metrics (the paper's Section II).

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

import itertools
import warnings
from dataclasses import dataclass

import numpy as np

from .formation import wrap_angle

__all__ = [
    "EFFORT_METRICS",
    "ENSEMBLE_METRICS",
    "FILTER_WINDOW",
    "FINAL_WINDOW",
    "METRICS",
    "QUANTILES",
    "RUN_METRICS",
    "SAFETY_METRICS",
    "SETTLE_FRACTION",
    "SUMMARY_METRICS",
    "TEAM_METRICS",
    "Metric",
    "body_metrics",
    "control_effort",
    "filter_window",
    "final_window",
    "objective_errors",
    "respace_time",
    "summary_metrics",
    "team_summary_metrics",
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
#: Tolerances of the re-spacing time: every spacing error below RESPACE_SPACING (rad) and
#: every radius error below RESPACE_RADIUS of the radius.
RESPACE_SPACING = 0.05
RESPACE_RADIUS = 0.05

#: Metrics of a changing team (``docs/changing-teams.md``); NaN for a team that does not change.
TEAM_METRICS: tuple[Metric, ...] = (
    Metric(
        "respace_time",
        "s",
        f"time from the last loss or join until every spacing error to even spacing "
        f"2 pi / n among the vehicles present stays below {RESPACE_SPACING:g} rad and every "
        f"|C1| below {RESPACE_RADIUS:.0%} of xi; NaN if never, or with no loss or join",
        "C2",
        "from the last loss or join",
        "re-spacing time after the last loss or join",
    ),
)
SUMMARY_METRICS = SUMMARY_METRICS + SAFETY_METRICS + TEAM_METRICS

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

#: Metrics computed from a run's recorded inputs (a run that keeps signals, every K-th
#: step at least): not part of the kernels' summary.
EFFORT_METRICS: tuple[Metric, ...] = (
    Metric(
        "control_effort",
        "m/s",
        "RMS over vehicles and recorded instants of the virtual input |u_i| of (14)-(15)",
        "effort",
        "whole run (recorded instants)",
        "control effort RMS |u_i|",
    ),
)

#: Every metric by name.
METRICS: dict[str, Metric] = {
    m.name: m for m in (*SUMMARY_METRICS, *RUN_METRICS, *ENSEMBLE_METRICS, *EFFORT_METRICS)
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
    present: np.ndarray | None = None,
    *,
    even: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """C1-C3 errors (with ``present``, of a changing team: :func:`_present_errors`).

    Parameters
    ----------
    x_vv, y_vv, theta : numpy.ndarray, shape (..., n_t, N)
        Virtual-vehicle positions (m) and headings (rad).
    x_vobj, y_vobj, target_theta : numpy.ndarray, shape (n_t,)
        True virtual target (m) and target heading (rad).
    radius : float
        :math:`\\xi`, m.
    angles : numpy.ndarray, shape (N,)
        Assigned angles, rad; with ``present``, shape (n_t, N), at each instant.
    present : numpy.ndarray of bool, shape (n_t, N), optional
        The vehicles present (a changing team); ``even``: C2 against even spacing.

    Returns
    -------
    err_radius (m), err_spacing (rad), err_heading (rad), each of shape (..., n_t, N).
    """
    dx = x_vv - x_vobj[:, None]
    dy = y_vv - y_vobj[:, None]
    if present is not None:
        return _present_errors(dx, dy, theta, target_theta, radius, angles, present, even)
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


def control_effort(u_x: np.ndarray, u_y: np.ndarray) -> np.ndarray:
    r"""The ``control_effort`` metric, :math:`\sqrt{\langle \|u_i(t_k)\|^2\rangle_{i,k}}`, m/s.

    Parameters
    ----------
    u_x, u_y : numpy.ndarray, shape (T, n_t, N)
        The virtual inputs of (14)-(15) at the recorded instants, m/s (NaN for a
        vehicle absent, left out).

    Returns
    -------
    numpy.ndarray, shape (T,)
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a trial with no value gives NaN
        return np.sqrt(np.nanmean(u_x * u_x + u_y * u_y, axis=(1, 2)))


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


# ------------------------------------------------------------ a changing team
def _circle_successors(angles: np.ndarray, present: np.ndarray) -> np.ndarray:
    """Each present vehicle's successor round the circle in the order of ``angles``, (N,)
    int (-1 for an absent vehicle; a vehicle alone is its own successor)."""
    idx = np.flatnonzero(present)
    nxt = np.full(present.size, -1)
    if idx.size:
        order = idx[np.argsort(np.mod(angles[idx], 2.0 * np.pi), kind="stable")]
        nxt[order] = np.roll(order, -1)
    return nxt


def _present_errors(
    dx: np.ndarray,
    dy: np.ndarray,
    theta: np.ndarray,
    target_theta: np.ndarray,
    radius: float,
    angles: np.ndarray,
    present: np.ndarray,
    even: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r"""C1-C3 errors over the vehicles present (NaN for the others).

    C2 of vehicle i is :math:`\operatorname{wrap}(\varphi_{s(i)} - \varphi_i -
    (a_{s(i)} - a_i))`, with :math:`s(i)` the next vehicle present round the circle in
    the order of the assigned angles :math:`a(t)` (or, with ``even``, against the even
    spacing :math:`2\pi/n` of the n vehicles present). ``dx, dy`` (T, n_t, N): the
    virtual points relative to the virtual target, m; the rest as
    :func:`objective_errors`.
    """
    absent = ~present[None]
    err_radius = np.where(absent, np.nan, np.hypot(dx, dy) - radius)
    err_heading = np.where(absent, np.nan, wrap_angle(theta - target_theta[:, None]))
    phi = np.arctan2(dy, dx)
    err_spacing = np.full(phi.shape, np.nan)
    # The order round the circle changes only with the membership (re-spacing keeps it).
    change = np.flatnonzero(np.any(present[1:] != present[:-1], axis=1)) + 1
    bounds = np.concatenate([[0], change, [present.shape[0]]])
    for k0, k1 in itertools.pairwise(bounds):
        nxt = _circle_successors(angles[k0], present[k0])
        idx = np.flatnonzero(nxt >= 0)
        if idx.size == 0:
            continue
        j = nxt[idx]
        if even:
            assigned = np.full((k1 - k0, idx.size), 2.0 * np.pi / idx.size)
        else:
            assigned = angles[k0:k1, j] - angles[k0:k1, idx]
        err_spacing[:, k0:k1, idx] = wrap_angle(phi[:, k0:k1, j] - phi[:, k0:k1, idx] - assigned)
    return err_radius, err_spacing, err_heading


def team_summary_metrics(
    time: np.ndarray,
    err_radius: np.ndarray,
    err_spacing: np.ndarray,
    err_heading: np.ndarray,
    radius: float,
) -> dict[str, np.ndarray]:
    """:func:`summary_metrics` over the vehicles present (NaN errors left out)."""
    window = final_window(time)
    out: dict[str, np.ndarray] = {}
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for name, err in (
            ("radius", err_radius),
            ("spacing", err_spacing),
            ("heading", err_heading),
        ):
            mean = np.nanmean(np.abs(err[:, window, :]), axis=1)
            out[f"final_max_abs_err_{name}"] = np.nanmax(mean, axis=1)
    bad = (np.abs(err_radius) > SETTLE_FRACTION * radius).any(axis=2)
    out["settling_time_radius"] = _time_from(time, bad, 0)
    return out


def _time_from(time: np.ndarray, bad: np.ndarray, k0: int) -> np.ndarray:
    """Per trial, the first instant from which ``bad`` (T, n_t) stays false on [k0, n_t); NaN
    if it is still true at the last instant."""
    out = np.full(bad.shape[0], np.nan)
    for k in range(bad.shape[0]):
        idx = np.flatnonzero(bad[k, k0:])
        if idx.size == 0:
            out[k] = time[k0]
        elif k0 + idx[-1] < time.size - 1:
            out[k] = time[k0 + idx[-1] + 1]
    return out


def respace_time(
    time: np.ndarray,
    err_radius: np.ndarray,
    even_spacing: np.ndarray,
    radius: float,
    event_time: float | None,
) -> np.ndarray:
    """The ``respace_time`` metric (:data:`TEAM_METRICS`), shape (T,), s.

    Parameters
    ----------
    time : numpy.ndarray, shape (n_t,)
    err_radius, even_spacing : numpy.ndarray, shape (T, n_t, N)
        C1 errors and the spacing errors to even spacing (:func:`objective_errors`
        with ``even``), NaN for the vehicles absent.
    event_time : float or None
        The last loss or join, s; None for none.
    """
    if event_time is None:
        return np.full(err_radius.shape[0], np.nan)
    with np.errstate(invalid="ignore"):
        bad = (np.abs(even_spacing) >= RESPACE_SPACING) | (
            np.abs(err_radius) >= RESPACE_RADIUS * radius
        )
    k0 = int(np.searchsorted(time, event_time - 1e-9))
    if k0 >= time.size:
        return np.full(err_radius.shape[0], np.nan)
    return _time_from(time, bad.any(axis=2), k0) - event_time
