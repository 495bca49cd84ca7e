"""A scripted patient pass: overtake V2, change to lane 2, settle behind lane 2's leader.

A demonstrator for the agent's training (``train.baseline_controller = "scripted-pass"``)
and a reference controller for the one-change scenarios 1, 2 and 4 (``hybridlane evaluate
--policy scripted-pass``). It drives the manoeuvre issue 4 asks for, gently: MOBIL+IDM
waits behind V1 on some starts of scenario 2 and lingers, this controller never does.
It is not a baseline of the paper. Its gains (``config.scripted_pass``) came from a
random search on starts other than the evaluation's (``tools/tune_scripted_pass.py``).

Every physics step it reads the state of all vehicles (``vehicles``, as MOBIL+IDM) and
commands, with Table 3's V2 (index 2) the vehicle to pass and lane 2 the target lane:

- **Longitudinal.** A speed target ``v_ref`` tracked with gain ``speed_gain``, capped at
  ``pass_acceleration`` until the ego is ``pass_distance`` ahead of V2 and at
  ``follow_acceleration`` after, and changed by at most ``jerk x dt`` per call:
  - passing: ``v_V2 + pass_speed_margin``;
  - then following lane 2's leader L: ``v_L + follow_gain (dy_L - d_s - tau v_L)``, whose
    fixed point is the time gap ``tau`` of Eq. 15-16 (centre to centre) and whose closing
    speed over the gap, the longitudinal inverse TTC of Eq. 30, stays below ``follow_gain``;
    behind an accelerating leader (scenario 4) ``follow_feedforward`` f feeds L's acceleration
    ``a_L`` forward, as CACC does: ``v_ref`` loses ``f tau a_L`` and the command gains ``f a_L``;
    ``v_f`` without a leader (scenario 1);
  - while the ego is laterally within ``delta_1`` of lane 1's centre (where Eq. 30 counts
    the longitudinal case to lane 1's leader V1), at most ``v_V1 + origin_gain (dy_V1 - d_s)``.
- **Behind V2.** When that bound is below V2's speed before the pass is done, the ego cannot
  pass V2 without closing on V1 too fast, so it lets V2 by: the same laws with V2's side
  swapped (``v_V2 - pass_speed_margin`` until V2 is ``pass_distance`` ahead, then V2 is lane
  2's leader to follow).
- **Lateral.** While V2 is within ``move_distance`` (set at or beyond ``delta_2``, so V2 is
  past Eq. 30's lateral case when the move starts) the ego creeps towards lane 2 at
  ``creep_gain (|dx_V2| - delta_1)``, a lateral inverse TTC to V2 below ``creep_gain``, and
  stops at ``delta_1``, where Eq. 30 would count the longitudinal case to V2 beside it. Then it
  moves to lane 2's centre at up to ``lateral_speed``, with ``lateral_acceleration`` of
  which ``lateral_braking_share`` brakes it onto the centre, the last of the way at
  ``lateral_position_gain``. The lateral speed is tracked with ``lateral_speed_gain``.
- ``k`` follows the sign of ``a_x`` (as MOBIL+IDM's), so Table 1's projection never alters the
  command.

The arithmetic is batched over environments (arrays [E, N]); ``act`` is the one-environment
case of ``act_batch``.
"""

from __future__ import annotations

import numpy as np

from hybridlane.baselines.controller import last_state
from hybridlane.baselines.mobil import nearest_in_lane
from hybridlane.config import Config
from hybridlane.sim.actions import CHANGE_LEFT, CHANGE_RIGHT, KEEP_LANE

ORIGIN_LANE, TARGET_LANE = 1, 2  # the one-change scenarios: from lane 1 to lane 2 (Table 3)
PASSED_VEHICLE = 2  # Table 3's V2: in lane 2, level with the ego at t = 0, in every scenario
SCENARIOS = (1, 2, 4)  # the scenarios of that one change (scenario 3 expects two)


def unsupported_scenario(scenario: int) -> str | None:
    """Why the scripted pass cannot drive ``scenario`` (a message), or None when it can."""
    if scenario in SCENARIOS:
        return None
    return f"the scripted pass makes one change to lane 2: scenarios {', '.join(map(str, SCENARIOS))}, not {scenario}"


class ScriptedPassController:
    """Pass V2, change to lane 2 and follow its leader at the time gap tau (module docstring).

    The contract of ``MobilIdmController``: ``reset()``, ``act(obs, info)``, ``decision_steps = 1``,
    and the batched ``reset_batch(num_envs)``, ``act_batch(obs, vehicles)``.
    """

    decision_steps: int | None = 1
    name = "scripted-pass"

    def __init__(self, config: Config):
        self.cfg = config
        self.reset_batch(1)

    def reset(self) -> None:
        self.reset_batch(1)

    def reset_batch(self, num_envs: int) -> None:
        self.passed = np.zeros(num_envs, bool)  # the ego has been pass_distance ahead of V2
        self.behind = np.zeros(num_envs, bool)  # the ego lets V2 by (lane 1's leader too close to pass it)
        self.moving = np.zeros(num_envs, bool)  # the move to lane 2's centre has started
        self.a_prev = np.zeros(num_envs)  # the last longitudinal command, m/s^2 (for the jerk limit)

    def act(self, obs: np.ndarray, info: dict) -> tuple[int, np.ndarray]:
        """The action for the state of the last ``reset``/``step`` (``info["vehicles"]``, last row)."""
        k, params = self.act_batch(None, last_state(info))
        return int(k[0]), params[0]

    def act_batch(self, obs: np.ndarray | None, vehicles: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        cfg, p = self.cfg, self.cfg.scripted_pass
        dyn, road, rc = cfg.dynamics, cfg.road, cfg.reward
        x, y, vx, vy, ay = (np.asarray(vehicles[key], float) for key in ("x", "y", "vx", "vy", "ay"))
        lanes = np.asarray(vehicles["lane"], np.int64)
        if self.passed.shape[0] != x.shape[0]:
            raise ValueError(f"controller holds {self.passed.shape[0]} environments, got {x.shape[0]}: call reset_batch")
        v2 = PASSED_VEHICLE
        ahead_of_v2 = y[:, 0] - y[:, v2]  # m, > 0 once the ego is past V2
        leader1, v_leader1, gap1, _ = self._leader(y, vy, ay, lanes, ORIGIN_LANE)
        near_origin = np.abs(x[:, 0] - (ORIGIN_LANE - 0.5) * road.lane_width) < rc.delta_1
        cap = np.where(near_origin & (leader1 >= 0), v_leader1 + p.origin_gain * (gap1 - rc.standstill_distance), np.inf)
        # Passing V2 would close on lane 1's leader faster than origin_gain allows: let V2 by instead.
        self.behind |= ~self.passed & ~self.moving & (cap < vy[:, v2])
        self.passed |= ~self.behind & (ahead_of_v2 >= p.pass_distance)
        self.passed |= self.behind & (-ahead_of_v2 >= p.pass_distance)
        self.moving |= np.where(self.behind, -ahead_of_v2, ahead_of_v2) >= p.move_distance

        # Longitudinal speed target (m/s).
        leader, v_leader, gap, a_leader = self._leader(y, vy, ay, lanes, TARGET_LANE)
        following = self.passed & (leader >= 0)
        # f a_L behind an accelerating leader: tau v_L grows by tau a_L per second, so the ego runs that
        # much slower than L and takes L's acceleration besides (0 without a leader or before the pass).
        feedforward = np.where(following, a_leader, 0.0) * p.follow_feedforward
        follow = np.where(leader >= 0, v_leader - rc.tau * feedforward
                          + p.follow_gain * (gap - rc.standstill_distance - rc.tau * v_leader), road.free_flow_speed)
        v_ref = np.where(self.passed, follow, vy[:, v2] + np.where(self.behind, -1.0, 1.0) * p.pass_speed_margin)
        top = np.where(following, p.follow_speed_max, road.free_flow_speed)
        v_ref = np.clip(np.minimum(v_ref, cap), 0.0, top)
        bound = np.where(self.passed, p.follow_acceleration, p.pass_acceleration)
        a_y = np.clip(p.speed_gain * (v_ref - vy[:, 0]), -bound, bound) + feedforward
        step = p.jerk * dyn.dt
        a_y = np.clip(a_y, self.a_prev - step, self.a_prev + step)
        a_y = np.clip(a_y, -dyn.longitudinal_accel_bound, dyn.longitudinal_accel_bound)
        self.a_prev = a_y

        # Lateral speed target (m/s): the creep beside V2, then the move onto lane 2's centre.
        error = (TARGET_LANE - 0.5) * road.lane_width - x[:, 0]
        braking = np.sqrt(2.0 * p.lateral_braking_share * p.lateral_acceleration * np.abs(error))
        move = np.sign(error) * np.minimum.reduce([np.full_like(error, p.lateral_speed), braking,
                                                    p.lateral_position_gain * np.abs(error)])
        creep = p.creep_gain * np.maximum(np.abs(x[:, v2] - x[:, 0]) - rc.delta_1, 0.0)
        vx_ref = np.where(self.moving, move, np.sign(error) * creep)
        a_x = np.clip(p.lateral_speed_gain * (vx_ref - vx[:, 0]), -p.lateral_acceleration, p.lateral_acceleration)
        a_x = np.clip(a_x, -dyn.lateral_accel_bound, dyn.lateral_accel_bound)

        eps = dyn.keep_lane_tolerance
        k = np.where(a_x > eps, CHANGE_RIGHT, np.where(a_x < -eps, CHANGE_LEFT, KEEP_LANE))
        return k.astype(np.int64), np.stack((a_x, a_y), axis=1)

    @staticmethod
    def _leader(y, vy, ay, lanes, lane: int):
        """Lane ``lane``'s nearest vehicle ahead of the ego: index (MISSING if none), speed, centre gap dy (m),
        longitudinal acceleration (m/s^2)."""
        leader = nearest_in_lane(y, lanes, y[:, 0], np.full(y.shape[0], lane), ahead=True)
        li = np.maximum(leader, 0)[:, None]
        vy_l, y_l, ay_l = (np.take_along_axis(a, li, 1)[:, 0] for a in (vy, y, ay))
        return leader, vy_l, y_l - y[:, 0], ay_l
