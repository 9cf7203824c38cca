r"""Each leader's estimate of the target's velocity, heading and turn rate (Kalman filter).

With ``filter.target_velocity = "estimated"`` a leader uses, in (12) and (14), not
the target's true velocity, heading and turn rate (Assumption 3) but its own
estimates of them, from its own noisy measurements (32)
:math:`z_s = r_{obj}(t_s) + w_s`, taken every sensor period :math:`T` (s).

The estimator is the linear Kalman filter of the *nearly-constant-acceleration*
model (continuous Wiener-process acceleration, white jerk of power spectral
density q, m^2/s^5; Bar-Shalom, Li and Kirubarajan, *Estimation with Applications
to Tracking and Navigation*, 2001, section 6.2.3), one per leader, run at the
sensor instants. Its state is :math:`x = [p_x, p_y, v_x, v_y, a_x, a_y]`, and

.. math:: x_s^- = \Phi x_{s-1}, \quad P_s^- = \Phi P_{s-1}\Phi^T + Q,
.. math:: K_s = P_s^- H^T (H P_s^- H^T + W)^{-1}, \quad
          x_s = x_s^- + K_s (z_s - H x_s^-), \quad
          P_s = (I - K_s H) P_s^- (I - K_s H)^T + K_s W K_s^T,

with :math:`\Phi = \Phi_1 \otimes I_2`, :math:`Q = q\,Q_1 \otimes I_2`,
:math:`H = [I_2\ 0\ 0]` and

.. math:: \Phi_1 = \begin{bmatrix}1 & T & T^2/2\\ 0 & 1 & T\\ 0 & 0 & 1\end{bmatrix},\quad
          Q_1 = \begin{bmatrix}T^5/20 & T^4/8 & T^3/6\\ T^4/8 & T^3/3 & T^2/2\\
          T^3/6 & T^2/2 & T\end{bmatrix}.

The first measurement initialises it: :math:`x_0 = [z_0, 0, 0]`,
:math:`P_0 = \operatorname{diag}(W, \sigma_v^2 I_2, \sigma_a^2 I_2)`
(:data:`SPEED_PRIOR`, :data:`ACCEL_PRIOR`). The covariances and gains do not depend
on the data, and every leader shares W and T, so the gain sequence
:math:`K_s` is computed once per run (:func:`tracking_gains`) and the compiled
kernels only apply the two lines of the state update (:func:`track` is the
reference).

From the estimated velocity and acceleration, the heading and turn rate of planar
motion:

.. math:: \hat\theta = \operatorname{atan2}(\hat v_y, \hat v_x), \qquad
          \hat\omega = \frac{\hat v_x \hat a_y - \hat v_y \hat a_x}{\|\hat v\|^2}
          \quad\text{if } \|\hat v\|^2 > \operatorname{tr} P_{s,vv}, \text{ else } 0,

the turn rate being taken as zero while the estimated speed is within the
filter's own one-sigma velocity uncertainty (the heading is not yet observable
there and the quotient would amplify the noise). Between sensor instants the
estimates are held, like the measurement.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = [
    "ACCEL_PRIOR",
    "SPEED_PRIOR",
    "STATE",
    "TrackingGains",
    "kinematics",
    "nca_model",
    "track",
    "track_update",
    "tracking_gains",
]

#: Prior standard deviation of each velocity component at the first measurement, m/s:
#: of the order of the targets' speeds (the paper's are 0.04 and 0.06 m/s).
SPEED_PRIOR = 0.1
#: Prior standard deviation of each acceleration component, m/s^2.
ACCEL_PRIOR = 0.01
#: Length of the stacked state [p_x, p_y, v_x, v_y, a_x, a_y].
STATE = 6


def nca_model(period: float, jerk: float) -> tuple[np.ndarray, np.ndarray]:
    r"""Transition :math:`\Phi` and process covariance Q of the model, each (6, 6).

    Parameters
    ----------
    period : float
        Sensor period T, s.
    jerk : float
        Power spectral density q of the white jerk, m^2/s^5 (>= 0).
    """
    t = float(period)
    phi1 = np.array([[1.0, t, 0.5 * t * t], [0.0, 1.0, t], [0.0, 0.0, 1.0]])
    q1 = np.array(
        [
            [t**5 / 20.0, t**4 / 8.0, t**3 / 6.0],
            [t**4 / 8.0, t**3 / 3.0, t**2 / 2.0],
            [t**3 / 6.0, t**2 / 2.0, t],
        ]
    )
    eye = np.eye(2)
    return np.kron(phi1, eye), float(jerk) * np.kron(q1, eye)


class TrackingGains(NamedTuple):
    """The data-independent part of the filter over a run's sensor samples.

    Attributes
    ----------
    gain : numpy.ndarray, shape (S, 6, 2)
        :math:`K_s`; row 0 is :math:`[I_2; 0; 0]` (the initialisation x_0 = [z_0, 0, 0]).
    velocity_variance : numpy.ndarray, shape (S,)
        :math:`\\operatorname{tr} P_{s,vv}`, the expected squared velocity error, m^2/s^2.
    covariance : numpy.ndarray, shape (S, 6, 6)
        :math:`P_s`.
    """

    gain: np.ndarray
    velocity_variance: np.ndarray
    covariance: np.ndarray


def tracking_gains(period: float, jerk: float, cov: np.ndarray, samples: int) -> TrackingGains:
    """The gains and covariances of the first ``samples`` sensor instants.

    Parameters
    ----------
    period : float
        T, s.
    jerk : float
        q, m^2/s^5.
    cov : numpy.ndarray, shape (2, 2)
        W, m^2 (possibly singular).
    samples : int
        S >= 1.
    """
    phi, q = nca_model(period, jerk)
    w = np.asarray(cov, dtype=float)
    h = np.zeros((2, STATE))
    h[:, :2] = np.eye(2)
    eye = np.eye(STATE)
    gain = np.zeros((samples, STATE, 2))
    pcov = np.zeros((samples, STATE, STATE))
    gain[0, :2] = np.eye(2)
    p = np.zeros((STATE, STATE))
    p[:2, :2] = w
    p[2:4, 2:4] = SPEED_PRIOR**2 * np.eye(2)
    p[4:, 4:] = ACCEL_PRIOR**2 * np.eye(2)
    pcov[0] = p
    for s in range(1, samples):
        pm = phi @ p @ phi.T + q
        innov = h @ pm @ h.T + w
        k = np.linalg.solve(innov, h @ pm).T  # innov is symmetric
        a = eye - k @ h
        p = a @ pm @ a.T + k @ w @ k.T
        gain[s] = k
        pcov[s] = p
    vvar = pcov[:, 2, 2] + pcov[:, 3, 3]
    return TrackingGains(gain, vvar, pcov)


def track(meas: np.ndarray, period: float, jerk: float, cov: np.ndarray) -> np.ndarray:
    """The filter's state after each measurement.

    Parameters
    ----------
    meas : numpy.ndarray, shape (..., S, 2)
        One leader's measurements :math:`z_s` (leading axes: trials, leaders), m.
    period, jerk, cov
        As in :func:`tracking_gains`.

    Returns
    -------
    numpy.ndarray, shape (..., S, 6)
        :math:`x_s = [p, v, a]`: m, m/s, m/s^2.
    """
    z = np.asarray(meas, dtype=float)
    samples = z.shape[-2]
    gains = tracking_gains(period, jerk, cov, samples).gain
    phi, _ = nca_model(period, jerk)
    out = np.zeros((*z.shape[:-1], STATE))
    x = np.zeros((*z.shape[:-2], STATE))
    for s in range(samples):
        x = track_update(x, z[..., s, :], gains[s], phi if s > 0 else None)
        out[..., s, :] = x
    return out


def track_update(
    state: np.ndarray, meas: np.ndarray, gain: np.ndarray, phi: np.ndarray | None
) -> np.ndarray:
    r"""One step of the filter: :math:`x^- = \Phi x`, :math:`x = x^- + K (z - H x^-)`.

    Parameters
    ----------
    state : numpy.ndarray, shape (..., 6)
        :math:`x_{s-1}`.
    meas : numpy.ndarray, shape (..., 2)
        :math:`z_s`, m.
    gain : numpy.ndarray, shape (6, 2)
        :math:`K_s` (:attr:`TrackingGains.gain` ``[s]``).
    phi : numpy.ndarray, shape (6, 6), or None
        :math:`\Phi`; ``None`` at the first sample (:math:`x^- = 0`, the initialisation).

    Returns
    -------
    numpy.ndarray, shape (..., 6)
        :math:`x_s`.
    """
    pred = np.asarray(state) @ phi.T if phi is not None else np.zeros(np.shape(state))
    return np.asarray(pred + (np.asarray(meas) - pred[..., :2]) @ gain.T)


def kinematics(states: np.ndarray, velocity_variance: np.ndarray) -> tuple[np.ndarray, ...]:
    r"""Velocity, heading and turn rate of filter states.

    Parameters
    ----------
    states : numpy.ndarray, shape (..., S, 6)
        From :func:`track`.
    velocity_variance : numpy.ndarray, shape (S,)
        :math:`\operatorname{tr} P_{s,vv}` (:attr:`TrackingGains.velocity_variance`).

    Returns
    -------
    velocity : numpy.ndarray, shape (..., S, 2), m/s
    heading : numpy.ndarray, shape (..., S), rad
    turn_rate : numpy.ndarray, shape (..., S), rad/s; zero where
        :math:`\|\hat v\|^2 \le \operatorname{tr} P_{s,vv}`.
    """
    vx, vy = states[..., 2], states[..., 3]
    ax, ay = states[..., 4], states[..., 5]
    speed2 = vx * vx + vy * vy
    ok = speed2 > velocity_variance
    turn = np.where(ok, (vx * ay - vy * ax) / np.where(ok, speed2, 1.0), 0.0)
    return states[..., 2:4], np.arctan2(vy, vx), turn
