"""The layouts of a run's arrays, declared once: the state, the record and the target rows.

Every producer and reader of these arrays imports the names and positions
from here: the compiled kernels, :mod:`encircle.simulate`, the results, the
runtime's world and the NumPy reference of the benchmarks.

State
    One array of shape (trials, N, :data:`CHANNELS`) per run; channel ``c``
    of vehicle ``i`` is ``state[trial, i, c]``, named by :data:`STATE_CHANNELS`:
    the pose ``x, y, theta`` of (4) (m, m, rad), the consensus-filter state
    ``xc`` of (34) (m, leaders only) and the low-pass states ``Theta_bar``
    (rad) and ``s_bar`` (m/s) of the speed-adaptive formation (25)-(26).
Record
    The recorded vehicle variables, in row order of the kernels' record array
    (trials, len(VEHICLE_VARS), n_rec, N): :data:`VEHICLE_VARS`.
Estimate record
    The leaders' target estimates (:data:`ESTIMATE_VARS`), a record of their own
    (trials, len(ESTIMATE_VARS), n_rec, m) kept only in the estimated mode.
Target rows
    Per-instant target variables of a result (:data:`TARGET_VARS`).
"""

from __future__ import annotations

__all__ = [
    "ANGLE",
    "CHANNELS",
    "ERROR_VARS",
    "ESTIMATE_TARGET_VARS",
    "ESTIMATE_VARS",
    "FILT",
    "POSE",
    "SPEED",
    "STATE_CHANNELS",
    "TARGET_VARS",
    "UNITS",
    "VEHICLE_VARS",
]

#: Channels of the state, in order.
STATE_CHANNELS = ("x", "y", "theta", "filter_x", "filter_y", "angle_bar", "speed_bar")
CHANNELS = len(STATE_CHANNELS)
#: Pose x, y, theta.
POSE = slice(0, 3)
#: Consensus-filter state (leaders only).
FILT = slice(3, 5)
#: Low-pass state of the formation angle Theta_bar (25).
ANGLE = 5
#: Low-pass state of the speed statistic s_bar (25).
SPEED = 6

#: Recorded vehicle variables (dims trial, time, vehicle), in record-row order.
VEHICLE_VARS = (
    "x",
    "y",
    "theta",
    "v",
    "omega",
    "u_x",
    "u_y",
    "x_vv",
    "y_vv",
    "R_x",
    "R_y",
    "meas_x",
    "meas_y",
    "filter_x",
    "filter_y",
)
#: The leaders' estimates of the target (dims trial, time, vehicle; NaN for followers),
#: recorded only with ``filter.target_velocity = "estimated"`` (encircle.tracking).
ESTIMATE_VARS = ("est_vx", "est_vy", "est_theta", "est_omega")
#: The target's true velocity (dim time), kept beside the estimates (the reference of the
#: ``target_velocity_rmse`` metric).
ESTIMATE_TARGET_VARS = ("target_vx", "target_vy")
#: C1-C3 error signals (dims trial, time, vehicle), derived from the record.
ERROR_VARS = ("err_radius", "err_spacing", "err_heading")
#: Target variables (dim time).
TARGET_VARS = ("target_x", "target_y", "target_theta", "x_vobj", "y_vobj")

#: Unit and meaning of every recorded variable.
UNITS: dict[str, tuple[str, str]] = {
    "x": ("m", "vehicle position x, eq. (4)"),
    "y": ("m", "vehicle position y, eq. (4)"),
    "theta": ("rad", "vehicle heading, eq. (4)"),
    "v": ("m/s", "linear speed command, eq. (10)"),
    "omega": ("rad/s", "angular speed command, eq. (10)"),
    "u_x": ("m/s", "virtual-vehicle input u_i x, eqs. (14)-(15)"),
    "u_y": ("m/s", "virtual-vehicle input u_i y, eqs. (14)-(15)"),
    "x_vv": ("m", "virtual-vehicle position x, eq. (6)"),
    "y_vv": ("m", "virtual-vehicle position y, eq. (6)"),
    "R_x": ("m", "enclosing position R_i x, eq. (16) or (25)"),
    "R_y": ("m", "enclosing position R_i y, eq. (16) or (25)"),
    "meas_x": ("m", "leader's noisy target measurement x, eq. (32); NaN for followers"),
    "meas_y": ("m", "leader's noisy target measurement y, eq. (32); NaN for followers"),
    "filter_x": ("m", "consensus-filter state x, eq. (34); NaN for followers"),
    "filter_y": ("m", "consensus-filter state y, eq. (34); NaN for followers"),
    "est_vx": ("m/s", "leader's Kalman estimate of the target velocity x; NaN for followers"),
    "est_vy": ("m/s", "leader's Kalman estimate of the target velocity y; NaN for followers"),
    "est_theta": ("rad", "leader's estimate of the target heading; NaN for followers"),
    "est_omega": ("rad/s", "leader's estimate of the target turn rate; NaN for followers"),
    "err_radius": ("m", "C1 error ||r_vv,i - r_vobj|| - xi"),
    "err_spacing": ("rad", "C2 error wrap(phi_{i+1} - phi_i - assigned spacing)"),
    "err_heading": ("rad", "C3 error wrap(theta_i - theta_obj)"),
    "target_x": ("m", "target position x, eq. (11)"),
    "target_y": ("m", "target position y, eq. (11)"),
    "target_theta": ("rad", "target heading"),
    "target_vx": ("m/s", "target velocity x, eq. (11)"),
    "target_vy": ("m/s", "target velocity y, eq. (11)"),
    "x_vobj": ("m", "virtual target x, eq. (12)"),
    "y_vobj": ("m", "virtual target y, eq. (12)"),
}
