"""Point-mass kinematics in both axes (Eq. 3-4) and the lane index (Eq. 5)."""

from __future__ import annotations

import numpy as np

from hybridlane.config import DynamicsConfig
from hybridlane.sim.state import TrafficState


def lane_index(x: np.ndarray, lane_width: float) -> np.ndarray:
    """Eq. 5: n = floor(x / L) + 1 on the two-lane road, i.e. 1 + [x >= L].

    A centre beyond a road edge keeps the lane on that side (the episode ends there anyway).
    """
    return np.add(np.greater_equal(x, lane_width), 1)


def speed_bounds(dyn: DynamicsConfig) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of (v_x, v_y): |v_x| <= v_x,max and v_y in [v_min, v_max]."""
    return (np.array([-dyn.lateral_speed_max, dyn.longitudinal_speed_min]),
            np.array([dyn.lateral_speed_max, dyn.longitudinal_speed_max]))


def integrate_rows(data: np.ndarray, t: np.ndarray, accel: np.ndarray, dt: float, low: np.ndarray,
                   high: np.ndarray, tmp: np.ndarray, tmp2: np.ndarray) -> None:
    """One step of Eq. 3-4 in place on the component-major state ``data`` [6, N, E].

    ``accel`` [2, N, E] holds the requested (a_x, a_y); ``low``/``high`` [2, 1, 1] the
    speed bounds; ``tmp``/``tmp2`` are scratch arrays [2, N, E]. The accelerations are
    first limited so that the speed stays within its bounds at the end of the step;
    Eq. 3-4 then hold exactly with the applied accelerations, stored in ``data[4:]``.
    """
    pos, speed, a = data[0:2], data[2:4], data[4:6]
    np.subtract(low, speed, out=tmp)
    np.divide(tmp, dt, out=tmp)
    np.maximum(accel, tmp, out=a)
    np.subtract(high, speed, out=tmp)
    np.divide(tmp, dt, out=tmp)
    np.minimum(a, tmp, out=a)
    np.multiply(speed, dt, out=tmp)
    np.multiply(a, 0.5 * dt * dt, out=tmp2)
    tmp += tmp2
    pos += tmp  # Eq. 4
    np.multiply(a, dt, out=tmp)
    speed += tmp  # Eq. 3
    t += dt


def integrate(state: TrafficState, accel: np.ndarray, dyn: DynamicsConfig, bounds=None) -> None:
    """Advance ``state`` in place by one step of Eq. 3-4 in both axes; ``accel`` is [E, N, 2] (a_x, a_y).

    Accelerations are first limited so that the speed stays within its bounds at the
    end of the step; Eq. 3-4 then hold exactly with the applied accelerations, which
    are stored in ``state.accel``. (The simulation calls ``integrate_rows`` directly.)
    """
    low, high = speed_bounds(dyn) if bounds is None else bounds
    requested = np.ascontiguousarray(np.asarray(accel, float).transpose(2, 1, 0))
    tmp, tmp2 = np.empty_like(requested), np.empty_like(requested)
    integrate_rows(state.data, state.t, requested, dyn.dt, np.reshape(low, (2, 1, 1)),
                   np.reshape(high, (2, 1, 1)), tmp, tmp2)
