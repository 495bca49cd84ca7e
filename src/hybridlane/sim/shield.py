"""A safety filter on the ego's accelerations (ours; the paper has none): a one-step barrier on Eq. 30.

With ``dynamics.shield_inverse_ttc`` = theta > 0 the simulation caps the ego's applied accelerations,
once per decision and after Table 1's projection, so that the inverse TTC of Eq. 30 to every other
vehicle, predicted to the end of the decision (h = decision_steps x dt) with that vehicle's current
acceleration held, is at most theta at each of its physics steps. Each axis is a barrier ``closing <= theta x gap`` on the ratio
of Eq. 30, a discrete-time control barrier function with decay rate 1 (Agrawal and Sreenath 2017):

- longitudinal (a_y), against each vehicle *ahead* (dy < 0) with ``|dx| < delta_1 + margin``:
  with gap g = |dy| and closing speed s, constant accelerations give, a time tau later,
  ``s' = s + (a - a_i) tau`` and ``g' = g - s tau - (a - a_i) tau^2 / 2``, and ``s' <= theta g'`` is
  ``a <= a_i + (theta (g - s tau) - s) / (tau (1 + theta tau / 2))``, taken at the end of every
  physics step of the decision (tau = dt, 2 dt, ..., h): under braking the ratio can peak inside it;
- lateral (a_x), against each vehicle with ``|dy| < delta_2 + margin`` and a lateral gap between the
  bodies (``|dx| >= width``, as the metric), on the side the ego closes towards: the same bound with
  |dx| and the lateral closing speed.

Vehicles closing on the ego from behind are left out: the ego is not the one closing, and the only
remedy, speeding up, would push it into whatever is ahead. Where a bound is out of Table 2's
range the acceleration stops at the range's edge (the barrier is then broken for this decision).
A changed a_x gets the lane decision k that Table 1 gives its sign, so no projection undoes it.

On the numba backend ``Simulation`` runs the same filter compiled (sim/fused.py, ``shield_kernel``: the
same operations in the same order, bit for bit this one).

The filter knows the other vehicles' state but not their future, so it is exact only for traffic
that holds its acceleration over the decision; docs/environment.md gives its use and its limits.
"""

from __future__ import annotations

import numpy as np

from hybridlane.config import Config
from hybridlane.sim.actions import CHANGE_LEFT, CHANGE_RIGHT, KEEP_LANE


class InverseTTCShield:
    """The filter's constants, read once from the config (``dynamics.shield_*``, ``reward.delta_*``)."""

    def __init__(self, cfg: Config):
        dyn, rc = cfg.dynamics, cfg.reward
        self.theta = dyn.shield_inverse_ttc  # 1/s
        self.lon_reach = rc.delta_1 + dyn.shield_delta_1_margin  # m of |dx|
        self.lat_reach = rc.delta_2 + dyn.shield_delta_2_margin  # m of |dy|
        self.width = cfg.road.vehicle_width
        self.ax_bound, self.ay_bound = dyn.lateral_accel_bound, dyn.longitudinal_accel_bound
        self.eps = dyn.keep_lane_tolerance
        # Eq. 30 is measured at every physics step, and under braking the ratio can peak inside the
        # decision: the bound holds at each step's end, tau_j = j dt (j = 1..decision_steps).
        self.taus = dyn.dt * np.arange(1, dyn.decision_steps + 1)  # s
        self.dens = self.taus * (1.0 + 0.5 * self.theta * self.taus)

    def _slack(self, gap: np.ndarray, closing: np.ndarray) -> np.ndarray:
        """The largest relative acceleration (towards the other) that keeps closing <= theta gap at the
        end of every physics step of the decision."""
        tau, den = self.taus, self.dens
        return np.min((self.theta * (gap[..., None] - closing[..., None] * tau) - closing[..., None]) / den, axis=-1)

    def __call__(self, k: np.ndarray, applied: np.ndarray, data: np.ndarray):
        """(k [E], applied (a_x, a_y) [E, 2], the state ``data`` [6, N, E]) -> (k, filtered [E, 2], shielded [E])."""
        x, y, vx, vy, ax, ay = data
        dx, dy = x[0] - x[1:], y[0] - y[1:]  # [N - 1, E], ego minus other
        dvx, dvy = vx[0] - vx[1:], vy[0] - vy[1:]
        out = applied.copy()

        ahead = (dy < 0) & (np.abs(dx) < self.lon_reach)
        lon_cap = ay[1:] + self._slack(-dy, dvy)  # closing on a car ahead: s = v_ego - v_other
        cap = np.min(np.where(ahead, lon_cap, np.inf), axis=0)
        out[:, 1] = np.clip(np.minimum(applied[:, 1], cap), -self.ay_bound, self.ay_bound)

        beside = (np.abs(dy) < self.lat_reach) & (np.abs(dx) >= self.width)
        closing = -np.sign(dx) * dvx  # > 0 when the lateral gap shrinks
        gain = self._slack(np.abs(dx), closing)
        towards_right = beside & (dx < 0)  # the other at larger x: a_x > 0 closes
        towards_left = beside & (dx > 0)
        upper = np.min(np.where(towards_right, ax[1:] + gain, np.inf), axis=0)
        lower = np.max(np.where(towards_left, ax[1:] - gain, -np.inf), axis=0)
        lateral = np.minimum(np.maximum(applied[:, 0], lower), upper)
        out[:, 0] = np.clip(lateral, -self.ax_bound, self.ax_bound)

        shielded = np.any(out != applied, axis=1)
        sign_k = np.where(out[:, 0] > self.eps, CHANGE_RIGHT, np.where(out[:, 0] < -self.eps, CHANGE_LEFT, KEEP_LANE))
        k = np.where(out[:, 0] != applied[:, 0], sign_k, k)
        return k, out, shielded
