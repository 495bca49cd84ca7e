"""The MOBIL+IDM baseline of Sec. 4.2 as a controller of the environment.

Every physics step (``decision_steps = 1``) it reads the state of all vehicles
from ``info["vehicles"]`` (perfect perception: the same state the observation is
built from) and emits the hybrid action ``(k, (a_x, a_y))`` of Table 1:

- **Longitudinal, IDM**: ``a_y`` is IDM's acceleration behind the leader in the
  ego's lane; during a lane change, the lower of IDM behind the leaders of the
  origin and the target lane (the ego must neither hit the car it leaves nor the
  one it joins).
- **Decision, MOBIL**: while no change is in progress, MOBIL (symmetric, two
  lanes) weighs a change to the other lane; once it says change, no new decision
  is taken until the manoeuvre ends.
- **Lateral, quintic**: the lateral position follows a quintic from the current
  lane centre to the target centre (baselines/trajectory.py), with a duration
  derived from a_x^b and the lateral speed bound. The command is the quintic's
  mean acceleration over the coming step, ``(v_ref(t + dt) - v_ref(t)) / dt``,
  which makes the discrete Eq. 3-4 reproduce the polynomial's speed exactly at
  every step, plus a small PD feedback on position and speed errors. Between
  changes the same PD holds the lane centre.
- ``k`` follows the sign of the commanded ``a_x``: 2 above +eps, 0 below -eps,
  else 1, so the environment's projection (Table 1) never alters the command.

The arithmetic is batched over environments (arrays [E, N]); ``act`` is the
one-environment case of ``act_batch``.
"""

from __future__ import annotations

import numpy as np

from hybridlane.baselines.idm import IDMParams, idm_acceleration
from hybridlane.baselines.mobil import lane_change_accelerations, mobil_decision, nearest_in_lane
from hybridlane.baselines.trajectory import QuinticLaneChange, quintic_duration
from hybridlane.config import Config
from hybridlane.sim.actions import CHANGE_LEFT, CHANGE_RIGHT, KEEP_LANE

STATE_KEYS = ("x", "y", "vx", "vy", "ay", "lane")


def last_state(info: dict) -> dict[str, np.ndarray]:
    """The current state of ``info["vehicles"]`` (its last row) as one environment of ``act_batch``:
    ``t`` [1] and ``x, y, vx, vy, ay, lane`` [1, N]."""
    veh = info["vehicles"]
    current = {"t": np.asarray(veh["t"], float).reshape(-1)[-1:]}
    for key in STATE_KEYS:
        current[key] = np.atleast_2d(np.asarray(veh[key]))[-1:]
    return current


class MobilIdmController:
    """MOBIL lane decisions, IDM car following and a quintic lane-change trajectory.

    Contract: ``reset()``, ``act(obs, info) -> (k, np.array([a_x, a_y]))``,
    ``decision_steps = 1``. Batched (the protocol of ``experiments.record.record_batch``):
    ``reset_batch(num_envs)`` and ``act_batch(obs, vehicles) -> (k [E], params [E, 2])``
    with ``obs`` [E, 24] (unused here) and ``vehicles`` holding ``t`` [E] and
    ``x, y, vx, vy, lane`` [E, N] (the current state).
    """

    decision_steps: int | None = 1
    name = "mobil-idm"

    def __init__(self, config: Config):
        self.cfg = config
        self.idm = IDMParams.from_config(config)
        dyn, road = config.dynamics, config.road
        self.lane_change_duration = quintic_duration(
            road.lane_width, dyn.lateral_accel_bound, dyn.lateral_speed_max, dyn.dt
        )
        self.reset_batch(1)

    # -- state -------------------------------------------------------------------------------
    def reset(self) -> None:
        self.reset_batch(1)

    def reset_batch(self, num_envs: int) -> None:
        self.changing = np.zeros(num_envs, bool)
        self.origin_lane = np.ones(num_envs, np.int64)
        self.target_lane = np.ones(num_envs, np.int64)
        self.t0 = np.zeros(num_envs)
        self.lane_change_times: list[list[float]] = [[] for _ in range(num_envs)]  # decision times, for reports

    # -- acting ------------------------------------------------------------------------------
    def act(self, obs: np.ndarray, info: dict) -> tuple[int, np.ndarray]:
        """The action for the state of the last ``reset``/``step`` (``info["vehicles"]``, last row)."""
        k, params = self.act_batch(np.asarray(obs)[None], last_state(info))
        return int(k[0]), params[0]

    def act_batch(self, obs: np.ndarray | None, vehicles: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        cfg, dyn = self.cfg, self.cfg.dynamics
        width, length = cfg.road.lane_width, cfg.road.vehicle_length
        t = np.asarray(vehicles["t"], float)
        x, y, vx, vy = (np.asarray(vehicles[key], float) for key in ("x", "y", "vx", "vy"))
        lanes = np.asarray(vehicles["lane"], np.int64)
        if self.changing.shape[0] != t.shape[0]:
            raise ValueError(f"controller holds {self.changing.shape[0]} environments, got {t.shape[0]}: call reset_batch")
        duration = self.lane_change_duration

        # A manoeuvre ends on the step its duration is reached; MOBIL may decide again at once.
        self.changing &= t < self.t0 + duration - 0.5 * dyn.dt
        idle = ~self.changing
        if idle.any():
            ego_lane = lanes[:, 0]
            other = 3 - ego_lane  # two lanes: the other one
            acc = lane_change_accelerations(y, vy, lanes, other, length, self.idm)
            bc = cfg.baseline
            go = idle & mobil_decision(
                *acc.T, politeness=bc.politeness, threshold=bc.changing_threshold,
                safe_deceleration=bc.safe_deceleration,
            )
            self.origin_lane = np.where(idle, ego_lane, self.origin_lane)
            self.target_lane = np.where(go, other, np.where(idle, ego_lane, self.target_lane))
            self.t0 = np.where(go, t, self.t0)
            self.changing |= go
            for i in np.flatnonzero(go):
                self.lane_change_times[i].append(float(t[i]))

        # Lateral: the quintic (a constant lane centre when not changing) plus PD feedback.
        start = (self.origin_lane - 0.5) * width
        end = (np.where(self.changing, self.target_lane, self.origin_lane) - 0.5) * width
        ref = QuinticLaneChange(start=start, end=end, t0=self.t0, duration=duration)
        x_ref, v_ref = ref.position(t), ref.velocity(t)
        a_ff = (ref.velocity(t + dyn.dt) - v_ref) / dyn.dt
        bc = cfg.baseline
        a_x = a_ff + bc.lateral_position_gain * (x_ref - x[:, 0]) + bc.lateral_speed_gain * (v_ref - vx[:, 0])
        a_x = np.clip(a_x, -dyn.lateral_accel_bound, dyn.lateral_accel_bound)

        # Longitudinal: IDM behind the leader of the origin lane, and of the target lane while changing.
        a_y = self._idm_behind(y, vy, lanes, self.origin_lane)
        if self.changing.any():
            a_y = np.where(self.changing, np.minimum(a_y, self._idm_behind(y, vy, lanes, self.target_lane)), a_y)
        a_y = np.clip(a_y, -dyn.longitudinal_accel_bound, dyn.longitudinal_accel_bound)

        eps = dyn.keep_lane_tolerance
        k = np.where(a_x > eps, CHANGE_RIGHT, np.where(a_x < -eps, CHANGE_LEFT, KEEP_LANE))
        return k.astype(np.int64), np.stack((a_x, a_y), axis=1)

    def _idm_behind(self, y, vy, lanes, lane) -> np.ndarray:
        leader = nearest_in_lane(y, lanes, y[:, 0], lane, ahead=True)
        li = np.maximum(leader, 0)[:, None]
        gap = np.where(leader >= 0, np.take_along_axis(y, li, 1)[:, 0] - y[:, 0] - self.cfg.road.vehicle_length, np.inf)
        dv = vy[:, 0] - np.take_along_axis(vy, li, 1)[:, 0]
        return idm_acceleration(vy[:, 0], gap, dv, self.idm)
