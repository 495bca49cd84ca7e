"""The batched simulation: one step of every environment at once, with no loop over
vehicles or environments (the only loop is over the physics steps of one decision).

The action is projected into Table 1's ranges once per decision. Per physics step:
integrate (Eq. 3-5) -> lanes, neighbour roles and ideal lane (Eq. 7-8) and the
neighbour block of the state (Eq. 2) -> rewards (Eq. 11-19) -> events (collision,
boundary exit, end of section). The observation (Eq. 1, 6) is assembled once, at the
end of the decision.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hybridlane.config import Config
from hybridlane.sim import events, rewards
from hybridlane.sim.actions import parameter_bounds, project_action
from hybridlane.sim.kinematics import integrate, lane_index, speed_bounds
from hybridlane.sim.neighbours import LEADER_V1, find_neighbours, ideal_lane, lane_centre
from hybridlane.sim.observation import assemble, neighbour_block, normalisation_scale, road_block
from hybridlane.sim.scenarios import AccelerationProfile, Scenario, initial_state, perturbation_size
from hybridlane.sim.state import TrafficState
from hybridlane.sim.traffic import ScriptedTraffic



@dataclass
class StepResult:
    """What one decision step produced for every environment (arrays with leading axis E)."""

    obs: np.ndarray  # [E, 24] float32
    reward: np.ndarray  # [E] weighted total (Eq. 19) plus terminal penalty, scaled if reward.scale_output
    terminated: np.ndarray  # [E] bool
    truncated: np.ndarray  # [E] bool
    terms: np.ndarray  # [E, 8] R1..R5 and our comfort, efficiency, inverse TTC, unweighted, summed over the physics steps
    penalty: np.ndarray  # [E] terminal penalty (raw units)
    total: np.ndarray  # [E] weighted total plus penalty, raw units
    ideal_lane: np.ndarray  # [E] n_0* at the end of the step
    roles: np.ndarray  # [E, 4] vehicle index of V1..V4, -1 where missing
    collision: np.ndarray  # [E] bool
    boundary_exit: np.ndarray  # [E] bool
    end_of_section: np.ndarray  # [E] bool
    time_limit: np.ndarray  # [E] bool
    projected: np.ndarray  # [E] bool: the parameters were clipped into k's range
    applied: np.ndarray  # [E, 2] (a_x, a_y) after projection
    substeps: np.ndarray  # [E] physics steps simulated (fewer when the episode ended early)
    trajectory: dict[str, np.ndarray] = field(default_factory=dict)  # [n_sub, E, N] per key, if recorded


class Simulation:
    """``num_envs`` copies of one scenario, stepped together.

    ``reset`` and ``step`` work on arrays; the Gymnasium environments wrap this class.
    ``traffic`` supplies the surrounding vehicles' accelerations (see traffic.py).
    """

    def __init__(self, cfg: Config, scenario: Scenario, num_envs: int = 1, traffic=None):
        self.cfg = cfg
        self.scenario = scenario
        self.num_envs = num_envs
        self.traffic = traffic if traffic is not None else ScriptedTraffic(scenario)
        self._low, self._high = parameter_bounds(cfg.dynamics)
        self._speed_bounds = speed_bounds(cfg.dynamics)
        self._weights = rewards.weight_vector(cfg)
        self._scale = normalisation_scale(cfg) if cfg.observation.normalize else None
        self._out_scale = cfg.reward.training_scale if cfg.reward.scale_output else 1.0
        self.state = initial_state(scenario, cfg, num_envs)
        self.profile = AccelerationProfile.from_uniforms(cfg, np.full((num_envs, AccelerationProfile.size(cfg)), 0.5))
        self.obs = np.zeros((num_envs, 24), np.float32)  # [E, 24] after the last reset/step
        self.lanes = np.ones((num_envs, scenario.num_vehicles), np.int64)  # [E, N] after the last reset/step
        self.ideal_lanes = np.ones(num_envs, np.int64)  # [E] n_0* after the last reset/step
        self.roles = np.full((num_envs, 4), -1, np.int64)  # [E, 4] V1..V4 after the last reset/step

    @property
    def noise_size(self) -> int:
        """Uniform numbers consumed by one perturbed reset: perturbation, then profile."""
        return perturbation_size(self.scenario) + AccelerationProfile.size(self.cfg)

    def reset(self, uniforms: np.ndarray, perturb: np.ndarray | bool, mask: np.ndarray | None = None) -> np.ndarray:
        """Reset the environments where ``mask`` [E] is true (all if None); returns all observations [E, 24].

        ``uniforms`` [M, noise_size] in [0, 1), one row per environment reset (M = E, or the
        number of true entries of ``mask``), seed the perturbation and scenario 4's profile;
        ``perturb`` ([M] or one bool) says which of them start perturbed.
        """
        rows = None if mask is None else np.flatnonzero(mask)
        m = self.num_envs if rows is None else rows.size
        perturb = np.broadcast_to(np.asarray(perturb, bool), (m,))
        n_pert = perturbation_size(self.scenario)
        fresh = initial_state(self.scenario, self.cfg, m, uniforms[:, :n_pert])
        if not perturb.all():
            fresh.set_rows(np.flatnonzero(~perturb), initial_state(self.scenario, self.cfg, int((~perturb).sum())))
        profile = AccelerationProfile.from_uniforms(self.cfg, uniforms[:, n_pert:])
        obs, lanes, roles, _, target, _ = self._observe(fresh)
        if rows is None:
            self.state, self.profile = fresh, profile
            self.obs, self.lanes, self.ideal_lanes, self.roles = obs, lanes, target, roles
        else:
            self.state.set_rows(rows, fresh)
            self.profile.set_rows(rows, profile)
            self.obs, self.lanes, self.ideal_lanes = self.obs.copy(), self.lanes.copy(), self.ideal_lanes.copy()
            self.roles = self.roles.copy()  # copies: the arrays the last step returned stay intact
            self.obs[rows], self.lanes[rows], self.ideal_lanes[rows], self.roles[rows] = obs, lanes, target, roles
        return self.obs

    def _perceive(self, s: TrafficState, previous: np.ndarray | None = None):
        """Lanes, roles V1..V4, ideal lane and the neighbour block S1 of state ``s``.

        ``previous`` is the ideal lane a step before (None at a reset); it settles ties of Eq. 7
        when ``reward.ideal_lane_tie`` is ``"previous"``."""
        cfg = self.cfg
        lanes = lane_index(s.x, cfg.road.lane_width)
        roles, found = find_neighbours(s.y, lanes)
        if cfg.reward.ideal_lane_tie == "current":
            previous = None
        target = ideal_lane(lanes[:, 0], roles, found, s.vy, cfg.road.free_flow_speed, previous)
        block = neighbour_block(s.kinematics, lanes, roles, found, cfg)
        return lanes, roles, found, target, block

    def _assemble(self, s: TrafficState, lanes, target, block) -> np.ndarray:
        """The 24-value observation (Eq. 1) from S1 and the road block S2 (Eq. 6)."""
        return assemble(block, road_block(s.x[:, 0], lanes[:, 0], target, self.cfg), self._scale)

    def _observe(self, s: TrafficState):
        lanes, roles, found, target, block = self._perceive(s)
        return self._assemble(s, lanes, target, block), lanes, roles, found, target, block

    def _reward_terms(self, lanes, roles, found, target, block) -> np.ndarray:
        """R1..R5 and our comfort, efficiency and inverse TTC [E, 8] at the current state."""
        s, cfg = self.state, self.cfg
        x0, ego_lane = s.x[:, 0], lanes[:, 0]
        terms = np.empty((self.num_envs, len(rewards.TERM_NAMES)))
        terms[:, 0] = rewards.safety_vehicles(block, found, cfg)
        terms[:, 1] = rewards.safety_boundary(x0, cfg)
        terms[:, 2] = rewards.car_following(np.abs(block[:, LEADER_V1, 1]), found[:, LEADER_V1], s.vy[:, 0], cfg)
        terms[:, 3] = rewards.lane_keeping(x0, lane_centre(target, cfg.road.lane_width))
        terms[:, 4] = rewards.lane_changing(s.vx[:, 0], ego_lane, target, cfg)
        terms[:, 5] = rewards.comfort(s.ax[:, 0], s.ay[:, 0])
        terms[:, 6] = rewards.efficiency(s.vy[:, 0], cfg)
        terms[:, 7] = rewards.inverse_ttc(block, found, cfg)
        return terms

    def step(self, k: np.ndarray, params: np.ndarray, record: bool = False) -> StepResult:
        """Hold action (k [E], (a_x, a_y) [E, 2]) for ``dynamics.decision_steps`` physics steps."""
        cfg, e = self.cfg, self.num_envs
        applied, projected = project_action(k, params, self._low, self._high)
        terms = np.zeros((e, len(rewards.TERM_NAMES)))
        alive = np.ones(e, bool)
        all_alive = True
        coll = bound = end = np.zeros(e, bool)
        substeps = np.zeros(e, np.int64)
        history: list[tuple] = []
        target = self.ideal_lanes
        for _ in range(cfg.dynamics.decision_steps):
            before = None if all_alive else self.state.copy()
            accel = self.traffic(self.state, self.profile)
            accel[:, 0] = applied
            integrate(self.state, accel, cfg.dynamics, self._speed_bounds)
            if before is not None:  # ended environments stay frozen
                self.state.assign(before, ~alive)
            lanes, roles, found, target, block = self._perceive(self.state, target)
            sub_terms = self._reward_terms(lanes, roles, found, target, block)
            s = self.state
            if all_alive:
                terms += sub_terms
                substeps += 1
                coll = events.collision(s.x, s.y, cfg)
                bound = events.boundary_exit(s.x[:, 0], cfg)
                end = events.end_of_section(s.y, cfg)
            else:
                terms += np.where(alive[:, None], sub_terms, 0.0)
                substeps += alive
                coll = coll | (alive & events.collision(s.x, s.y, cfg))
                bound = bound | (alive & events.boundary_exit(s.x[:, 0], cfg))
                end = end | (alive & events.end_of_section(s.y, cfg))
            if record:
                history.append((s.t.copy(), s.kinematics.copy(), s.accel, lanes, target))
            alive = ~(coll | bound | end)
            all_alive = bool(alive.all())
            if not all_alive and not alive.any():
                break
        obs = self._assemble(self.state, lanes, target, block)
        time_limit = self.state.t >= cfg.episode.max_time - 1e-9
        if cfg.episode.end_of_section == "terminated":
            terminated, truncated = coll | bound | end, ~(coll | bound | end) & time_limit
        else:
            terminated = coll | bound
            truncated = ~terminated & (end | time_limit)
        penalty = np.where(coll | bound, cfg.reward.terminal_penalty, 0.0)
        total = terms @ self._weights + penalty
        self.obs, self.lanes, self.ideal_lanes, self.roles = obs, lanes, target, roles
        return StepResult(
            obs=obs, reward=total * self._out_scale, terminated=terminated, truncated=truncated,
            terms=terms, penalty=penalty, total=total, ideal_lane=target, roles=roles,
            collision=coll, boundary_exit=bound, end_of_section=end, time_limit=time_limit & ~terminated,
            projected=projected, applied=applied, substeps=substeps,
            trajectory=_stack_history(history) if record else {},
        )


def _stack_history(history: list[tuple]) -> dict[str, np.ndarray]:
    """Per-physics-step records as arrays [n_sub, E, N] (``t`` and ``ideal_lane``: [n_sub, E])."""
    if len(history) == 1:
        t, kin, accel, lanes, ideal = (a[None] for a in history[0])
    else:
        t, kin, accel, lanes, ideal = (np.stack(a) for a in zip(*history))
    return {"t": t, "x": kin[..., 0], "y": kin[..., 1], "vx": kin[..., 2], "vy": kin[..., 3],
            "ax": accel[..., 0], "ay": accel[..., 1], "lane": lanes, "ideal_lane": ideal}
