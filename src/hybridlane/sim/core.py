"""The batched simulation: one step of every environment at once, with no loop over
vehicles or environments (the only loop is over the physics steps of one decision).

The action is projected into Table 1's ranges once per decision. Per physics step:
integrate (Eq. 3-5) -> lanes, neighbour roles and ideal lane (Eq. 7-8) and the
neighbour block of the state (Eq. 2) -> rewards (Eq. 11-19) -> events (collision,
boundary exit, end of section). The observation (Eq. 1, 6) is assembled once, at the
end of the decision.

Everything runs component-major (state.py): quantities are rows [N, E] or [4, E] over
the environments, so every NumPy call works on long contiguous rows and reductions over
vehicles or roles run along a leading axis. The fields of ``StepResult`` keep the
environment-first shapes below (some are transposed views of component-major arrays).

That NumPy code is the reference implementation. With the built-in scripted traffic,
``Simulation`` runs the same step as one numba-compiled kernel instead (sim/fused.py),
with bit-identical results and without NumPy's per-call cost; ``backend`` chooses.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from hybridlane.config import Config
from hybridlane.sim import rewards
from hybridlane.sim.actions import parameter_bounds, project_action
from hybridlane.sim.events import boundary_exit_rows, collision_rows, end_of_section_rows
from hybridlane.sim.kinematics import integrate_rows, speed_bounds
from hybridlane.sim.neighbours import ideal_lane_rows, role_keys, role_rows
from hybridlane.sim.observation import (OBSERVATION_SIZE, assemble_rows, neighbour_rows, normalisation_scale,
                                        extra_bounds, extra_values, observation_size, road_rows,
                                        sentinel_table, with_extras)
from hybridlane.sim.scenarios import AccelerationProfile, Scenario, initial_state, perturbation_size
from hybridlane.sim.shield import InverseTTCShield
from hybridlane.sim.traffic import ScriptedTraffic

NUM_TERMS = len(rewards.TERM_NAMES)
BACKENDS = ("auto", "numba", "numpy")


def _fused_module():
    """sim/fused.py, or None where numba cannot be imported."""
    try:
        from hybridlane.sim import fused
    except ImportError:
        return None
    return fused


@dataclass
class StepResult:
    """What one decision step produced for every environment (arrays with leading axis E)."""

    obs: np.ndarray  # [E, 24] float32, more with observation.ego_speed / section_end
    reward: np.ndarray  # [E] weighted total (Eq. 19) plus terminal penalty, scaled if reward.scale_output
    terminated: np.ndarray  # [E] bool
    truncated: np.ndarray  # [E] bool
    terms: np.ndarray  # [E, 9] R1..R5 and our comfort, efficiency, inverse TTC, time gap, unweighted, summed over the physics steps (a view of [9, E])
    penalty: np.ndarray  # [E] terminal penalty, or the section-end charge (raw units)
    total: np.ndarray  # [E] weighted total plus penalty, raw units
    ideal_lane: np.ndarray  # [E] n_0* at the end of the step
    roles: np.ndarray  # [E, 4] vehicle index of V1..V4, -1 where missing (a view of [4, E])
    collision: np.ndarray  # [E] bool
    boundary_exit: np.ndarray  # [E] bool
    end_of_section: np.ndarray  # [E] bool
    time_limit: np.ndarray  # [E] bool
    projected: np.ndarray  # [E] bool: the parameters were clipped into k's range
    applied: np.ndarray  # [E, 2] (a_x, a_y) after projection (and the safety filter, if on)
    substeps: np.ndarray  # [E] physics steps simulated (fewer when the episode ended early)
    trajectory: dict[str, np.ndarray] = field(default_factory=dict)  # [n_sub, E, N] per key, if recorded
    shielded: np.ndarray | None = None  # [E] bool: the safety filter changed the action (None: it is off)


class _Percept:
    """What one look at the road gives: lanes [N, E], roles, ideal lane, and the rows of S1/S2."""

    __slots__ = ("lanes", "found", "roles", "target", "near", "offset", "rows")


class Simulation:
    """``num_envs`` copies of one scenario, stepped together.

    ``reset`` and ``step`` work on arrays; the Gymnasium environments wrap this class.
    ``traffic`` supplies the surrounding vehicles' accelerations (see traffic.py).
    ``backend``: ``"numba"`` runs each decision step as one compiled kernel (sim/fused.py;
    the built-in ``ScriptedTraffic`` only), ``"numpy"`` the reference NumPy kernels, with
    bit-identical results; ``"auto"`` is numba where numba imports and the traffic is the
    built-in one, else NumPy. ``self.backend`` says which runs.
    """

    def __init__(self, cfg: Config, scenario: Scenario, num_envs: int = 1, traffic=None, backend: str = "auto"):
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {', '.join(map(repr, BACKENDS))}, got {backend!r}")
        self.cfg = cfg
        self.scenario = scenario
        self.num_envs = num_envs
        self.traffic = traffic if traffic is not None else ScriptedTraffic(scenario)
        scripted = type(self.traffic) is ScriptedTraffic
        if backend == "numba" and not scripted:
            raise ValueError("backend='numba' runs the built-in ScriptedTraffic only; "
                             "use backend='numpy' (or 'auto') with a traffic callable")
        fused = _fused_module() if backend != "numpy" and scripted else None
        if backend == "numba" and fused is None:
            raise ImportError("backend='numba' needs numba (pip install numba), which cannot be imported")
        self._fused = fused
        self.backend = "numpy" if fused is None else "numba"
        self._low, self._high = parameter_bounds(cfg.dynamics)
        self._shield = None  # the safety filter (sim/shield.py), compiled on the numba backend
        if cfg.dynamics.shield_inverse_ttc > 0:
            shield = InverseTTCShield(cfg)
            self._shield = shield if fused is None else functools.partial(fused.shield, shield)
        self._speed_bounds = speed_bounds(cfg.dynamics)
        self._weights = rewards.weight_vector(cfg)
        nonzero = np.flatnonzero(self._weights)  # a weight of 0 adds nothing
        self._weighted_rows = nonzero if nonzero.size else np.array([0])
        self._weight_column = self._weights[self._weighted_rows, None]
        self._scale = normalisation_scale(cfg) if cfg.observation.normalize else None
        # the values after the 24 (observation.py): the ego's speeds, its distance to the section's end
        self._ego_speed = cfg.observation.ego_speed
        self._end_length = cfg.road.section_length if cfg.observation.section_end else None
        self._extras = self._ego_speed or self._end_length is not None
        self._extra_scale = extra_bounds(cfg) if cfg.observation.normalize else None
        self._out_scale = cfg.reward.training_scale if cfg.reward.scale_output else 1.0
        # constants of the hot path, read once here rather than from the config every step
        road, dyn, rc = cfg.road, cfg.dynamics, cfg.reward
        self._lane_width = road.lane_width
        self._road_width = 2.0 * road.lane_width
        self._half_width = 0.5 * road.vehicle_width
        self._vehicle_width = road.vehicle_width
        self._ttc_cap = 1.0 / dyn.dt
        self._ttc_threshold = rc.inverse_ttc_threshold
        self._time_gap_tolerance, self._time_gap_cap = rc.time_gap_tolerance, rc.time_gap_cap
        self._time_gap_window = rc.time_gap_window
        self._time_gap_progress = rc.time_gap_progress
        self._tie_previous = rc.ideal_lane_tie != "current"
        self._section_length = road.section_length
        self._body = np.array([road.vehicle_width, road.vehicle_length])[:, None, None]
        self._free_flow = road.free_flow_speed
        self._centres = (np.arange(3) - 0.5) * road.lane_width  # Eq. 8, indexed by lane
        self._sentinels = sentinel_table(cfg)
        self._dt, self._decision_steps = dyn.dt, dyn.decision_steps
        self._v_low = self._speed_bounds[0].reshape(2, 1, 1)
        self._v_high = self._speed_bounds[1].reshape(2, 1, 1)
        self._thresholds = np.array([rc.delta_1, rc.delta_2])[:, None, None]
        ttc_thresholds = rewards.inverse_ttc_thresholds(rc)  # R1's unless the term's margins widen them
        self._ttc_thresholds = None if ttc_thresholds == (rc.delta_1, rc.delta_2) else ttc_thresholds
        self._delta_3, self._floor, self._r3_bound = rc.delta_3, 2.0**rc.bound, rewards.car_following_bound(rc)
        self._tau, self._standstill = rc.tau, rc.standstill_distance
        self._r4_ceiling, self._r4_slope = rewards.lane_keeping_ceiling(rc), rewards.lane_keeping_slope(rc)
        self._sign_form, self._r5_magnitude = rc.lane_changing_form == "sign", abs(rc.bound)
        self._vx_max = dyn.lateral_speed_max
        self._terminal_penalty = rc.terminal_penalty
        self._section_end_penalty = rc.section_end_penalty
        self._time_limit = cfg.episode.max_time - 1e-9
        self._section_terminates = cfg.episode.end_of_section == "terminated"
        n = scenario.num_vehicles
        self._keys = role_keys(n, num_envs)
        self._tmp, self._tmp2 = np.empty((2, n, num_envs)), np.empty((2, n, num_envs))
        self._scratch_terms = np.empty((NUM_TERMS, num_envs))
        self._ones = np.ones(num_envs, np.int64)
        self._start = None  # see _unperturbed_start
        self.state = initial_state(scenario, cfg, num_envs)
        self.profile = AccelerationProfile.from_uniforms(cfg, np.full((num_envs, AccelerationProfile.size(cfg)), 0.5))
        self.obs = np.zeros((num_envs, observation_size(cfg)), np.float32)  # [E, observation_size] after the last reset/step
        self._lanes = np.ones((n, num_envs), np.int64)  # [N, E] after the last reset/step
        self.ideal_lanes = np.ones(num_envs, np.int64)  # [E] n_0* after the last reset/step
        self.roles = np.full((num_envs, 4), -1, np.int64)  # [E, 4] V1..V4 after the last reset/step
        if fused is not None:  # the kernel's constants, scratch and the empty history of a step not recorded
            steps = dyn.decision_steps
            profiled = np.flatnonzero(np.asarray(scenario.profiled))
            self._cf, self._ci = fused.constants(cfg, profiled, self._weighted_rows)
            self._no_profile = np.zeros((steps, num_envs)) if profiled.size else np.zeros((0, num_envs))
            self._log_args = np.empty(steps * num_envs * fused.LOG_ARGS_PER_STEP)
            self._log_mask = np.zeros((steps, num_envs), np.int64)
            self._no_history = (np.empty((0, 6, num_envs, n)), np.empty((0, num_envs)),
                                np.empty((0, num_envs, n), np.int64), np.empty((0, num_envs), np.int64))

    @property
    def lanes(self) -> np.ndarray:
        """[E, N] lane of every vehicle after the last reset/step (a view)."""
        return self._lanes.T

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
        if rows is not None and not perturb.any():  # the scenario's own start: copied from a cache, not recomputed
            self.profile.set_rows(rows, AccelerationProfile.from_uniforms(self.cfg, uniforms[:, n_pert:]))
            start, obs, lanes, target, roles = self._unperturbed_start()
            self.state.set_rows(rows, start)
            self.obs, self._lanes, self.ideal_lanes = self.obs.copy(), self._lanes.copy(), self.ideal_lanes.copy()
            self.roles = self.roles.copy()  # copies: the arrays the last step returned stay intact
            self.obs[rows], self._lanes[:, rows], self.ideal_lanes[rows], self.roles[rows] = obs, lanes, target, roles
            return self.obs
        fresh = initial_state(self.scenario, self.cfg, m, uniforms[:, :n_pert])
        if not perturb.all():
            fresh.set_rows(np.flatnonzero(~perturb), initial_state(self.scenario, self.cfg, int((~perturb).sum())))
        profile = AccelerationProfile.from_uniforms(self.cfg, uniforms[:, n_pert:])
        obs, lanes, target, roles = self._look(fresh.data)
        if rows is None:
            self.state, self.profile = fresh, profile
            self.obs, self._lanes, self.ideal_lanes, self.roles = obs, lanes, target, roles
        else:
            self.state.set_rows(rows, fresh)
            self.profile.set_rows(rows, profile)
            self.obs, self._lanes, self.ideal_lanes = self.obs.copy(), self._lanes.copy(), self.ideal_lanes.copy()
            self.roles = self.roles.copy()  # copies: the arrays the last step returned stay intact
            self.obs[rows], self._lanes[:, rows], self.ideal_lanes[rows], self.roles[rows] = obs, lanes, target, roles
        return self.obs

    def _unperturbed_start(self):
        """The unperturbed initial state of one environment and what is perceived there (computed once)."""
        if self._start is None:
            start = initial_state(self.scenario, self.cfg, 1)
            self._start = (start, *self._look(start.data))
        return self._start

    def _look(self, data: np.ndarray):
        """A reset's look at ``data`` [6, N, M]: observations [M, 24], lanes [N, M], ideal lanes [M], roles [M, 4]."""
        n, m = data.shape[1:]
        if self._fused is not None:
            obs, lanes = np.empty((m, OBSERVATION_SIZE), np.float32), np.empty((n, m), np.int64)
            target, roles = np.empty(m, np.int64), np.empty((4, m), np.int64)
            self._fused.perceive_kernel(data, self._cf, self._ci, obs, lanes, target, roles)
            return self._observed(obs, data), lanes, target, roles.T
        p = self._perceive(data, self._keys if m == self.num_envs else role_keys(n, m))
        return self._observed(assemble_rows(p.rows, self._scale), data), p.lanes, p.target, p.roles.T

    def _observed(self, obs: np.ndarray, data: np.ndarray) -> np.ndarray:
        """The observation of ``data`` [6, N, E] from its 24 values ``obs`` [E, 24]: the ego's speeds and its
        distance to the section's end appended where observed (``observation.ego_speed``, ``section_end``)."""
        if not self._extras:
            return obs
        return with_extras(obs, extra_values(data[:, 0], self._ego_speed, self._end_length), self._extra_scale)

    def _perceive(self, data: np.ndarray, keys: np.ndarray, previous: np.ndarray | None = None) -> _Percept:
        """Lanes (Eq. 5), roles V1..V4, ideal lane (Eq. 7) and the 24 rows of S1, S2 of ``data`` [6, N, E].

        ``previous`` is the ideal lane a step before (None at a reset); it settles ties of Eq. 7
        when ``reward.ideal_lane_tie`` is ``"previous"``."""
        p = _Percept()
        e = data.shape[2]
        p.lanes = lanes = np.add(np.greater_equal(data[0], self._lane_width), 1)  # Eq. 5
        delta = data[0:2, 1:] - data[0:2, :1]  # (x_i - x_0, y_i - y_0) [2, N-1, E]
        dist = np.abs(delta)
        p.near = dist < self._body  # for the collision test
        flat, p.found, p.roles = role_rows(delta[1], dist[1], lanes[1:] != lanes[0], keys)
        p.rows = rows = np.empty((OBSERVATION_SIZE, e))
        neighbour_rows(data, lanes, flat, p.found, self._sentinels, rows[:20].reshape(4, 5, e).transpose(1, 0, 2))
        leaders = np.where(p.found[0::2], data[3].take(flat[0::2]), self._free_flow)  # v_y of V1, V3
        p.target = ideal_lane_rows(lanes[0], leaders[0], leaders[1], previous if self._tie_previous else None)
        p.offset = np.empty(e)
        road_rows(data[0, 0], lanes[0], p.target, self._centres, rows[20:], p.offset, self._road_width)
        return p

    def _reward_terms(self, data: np.ndarray, p: _Percept, out: np.ndarray) -> None:
        """R1..R5 and our comfort, efficiency, inverse TTC and time gap [9, E] at the current state into ``out``."""
        e = data.shape[2]
        block = p.rows[:20].reshape(4, 5, e).transpose(1, 0, 2)  # [5, 4, E]
        dist = np.abs(block[:2])  # (|dx|, |dy|) [2, 4, E]
        near = dist < self._thresholds  # (|dx| < delta_1, |dy| < delta_2), shared by R1 and the inverse TTC
        rewards.safety_vehicles_rows(dist, p.found, self._thresholds, self._floor, out=out[0], near=near)
        rewards.safety_boundary_rows(p.rows[20:22], self._delta_3, self._floor, out=out[1])
        rewards.car_following_rows(dist[1, 0], p.found[0], data[3, 0], self._tau, self._standstill,
                                   self._free_flow, self._r3_bound, out=out[2])
        rewards.lane_keeping_rows(p.offset, self._r4_ceiling, self._r4_slope, out=out[3])
        rewards.lane_changing_rows(data[2, 0], p.lanes[0], p.target, self._sign_form, self._r5_magnitude,
                                   self._vx_max, out=out[4])
        rewards.comfort_rows(data[4:6, 0], out=out[5])
        rewards.efficiency_rows(data[3, 0], self._free_flow, out=out[6])
        if self._ttc_thresholds is None:
            ttc_near, (delta_1, delta_2) = near, self._thresholds[:, 0, 0]
        else:
            ttc_near, (delta_1, delta_2) = None, self._ttc_thresholds
        rewards.inverse_ttc_rows(block, dist, p.found, delta_1, delta_2, self._vehicle_width, self._ttc_cap,
                                 out=out[7], near=ttc_near, threshold=self._ttc_threshold)
        in_ideal = p.lanes[0] == p.target  # the ideal lane's leader: V1 in it, else V3
        lead_gap, has_lead = np.where(in_ideal, dist[1, 0], dist[1, 2]), np.where(in_ideal, p.found[0], p.found[2])
        rewards.time_gap_rows(lead_gap, has_lead, data[3, 0], self._tau, self._standstill, self._time_gap_tolerance,
                              self._time_gap_cap, out=out[8])
        if self._time_gap_window:  # only within the window before the end (criterion 5's settled steps)
            out[8] *= rewards.time_left_rows(data[1], data[3], self._section_length) <= self._time_gap_window
        if self._time_gap_progress:  # the shaping part, on every step
            out[8] += rewards.time_gap_progress_rows(
                lead_gap, has_lead, data[3, 0], np.where(in_ideal, block[3, 0], block[3, 2]), data[5, 0], self._tau,
                self._standstill, self._time_gap_tolerance, self._time_gap_cap, self._time_gap_progress, self._dt)

    def step(self, k: np.ndarray, params: np.ndarray, record: bool = False) -> StepResult:
        """Hold action (k [E], (a_x, a_y) [E, 2]) for ``dynamics.decision_steps`` physics steps."""
        shielded = None
        if self._shield is not None:  # after Table 1's projection; the kernel's own projection is then a no-op
            applied, projected = project_action(np.asarray(k, np.int64), np.asarray(params, float), self._low,
                                                self._high)
            k, params, shielded = self._shield(np.asarray(k, np.int64), applied, self.state.data)
        if self._fused is not None:
            result = self._step_fused(k, params, record)
        else:
            result = self._step_numpy(k, params, record)
        if shielded is not None:
            result.projected, result.shielded = projected, shielded
        if self._section_end_penalty:
            self._charge_section_end(result)
        return result

    def _charge_section_end(self, r: StepResult) -> None:
        """``reward.section_end_penalty`` times dp_c (Eq. 6) where the section ended without a failure, added to
        ``r``'s penalty, total and reward (either backend's)."""
        reached = r.end_of_section & ~(r.collision | r.boundary_exit)
        if not reached.any():
            return
        dp_c = np.abs(self.state.data[0, 0] - self._centres.take(r.ideal_lane))
        cost = np.where(reached, self._section_end_penalty * dp_c, 0.0)
        r.penalty = r.penalty + cost
        r.total = r.total + cost
        r.reward = r.reward + cost * self._out_scale

    def _step_numpy(self, k: np.ndarray, params: np.ndarray, record: bool) -> StepResult:
        e = self.num_envs
        applied, projected = project_action(k, params, self._low, self._high)
        terms = np.empty((NUM_TERMS, e))
        alive = ended = None  # set once an environment ends (then "before" freezes it)
        all_alive = True
        history: list[tuple] = []
        state = self.state
        target = self.ideal_lanes
        for i in range(self._decision_steps):
            data, t = state.data, state.t
            before = None if all_alive else (data.copy(), t.copy())
            accel = self.traffic(state, self.profile)
            accel[:, 0] = applied.T
            integrate_rows(data, t, accel, self._dt, self._v_low, self._v_high, self._tmp, self._tmp2)
            if before is not None:  # ended environments stay frozen
                np.copyto(data, before[0], where=ended)
                np.copyto(t, before[1], where=ended)
            p = self._perceive(data, self._keys, target)
            target = p.target
            sub = terms if i == 0 else self._scratch_terms
            self._reward_terms(data, p, sub)
            if i == 0:
                substeps = self._ones.copy()
                coll = collision_rows(p.near)
                bound = boundary_exit_rows(data[0, 0], self._half_width, self._road_width)
                end = end_of_section_rows(data[1], self._section_length)
            elif all_alive:
                terms += sub
                substeps += 1
                coll = collision_rows(p.near)
                bound = boundary_exit_rows(data[0, 0], self._half_width, self._road_width)
                end = end_of_section_rows(data[1], self._section_length)
            else:
                terms += np.where(alive, sub, 0.0)
                substeps += alive
                coll = coll | (alive & collision_rows(p.near))
                bound = bound | (alive & boundary_exit_rows(data[0, 0], self._half_width, self._road_width))
                end = end | (alive & end_of_section_rows(data[1], self._section_length))
            if record:
                history.append((t.copy(), data.copy(), p.lanes, p.target))
            failed = coll | bound
            ended = failed | end
            all_alive = not np.logical_or.reduce(ended)
            if not all_alive:
                alive = ~ended
                if np.logical_and.reduce(ended):
                    break
        obs = self._observed(assemble_rows(p.rows, self._scale), state.data)
        time_limit = state.t >= self._time_limit
        if self._section_terminates:
            terminated = ended
            truncated = ~ended & time_limit
        else:
            terminated = failed
            truncated = ~failed & (end | time_limit)
        penalty = np.multiply(failed, self._terminal_penalty)
        # the weighted terms summed in a fixed order, so that every E gives the same bits (BLAS would not)
        weighted = np.multiply(terms.take(self._weighted_rows, axis=0), self._weight_column)
        total = weighted[0].copy()
        for row in weighted[1:]:
            total += row
        total += penalty
        self.obs, self._lanes, self.ideal_lanes, self.roles = obs, p.lanes, p.target, p.roles.T
        return StepResult(
            obs=obs, reward=total * self._out_scale, terminated=terminated, truncated=truncated,
            terms=terms.T, penalty=penalty, total=total, ideal_lane=p.target, roles=p.roles.T,
            collision=coll, boundary_exit=bound, end_of_section=end, time_limit=time_limit & ~terminated,
            projected=projected, applied=applied, substeps=substeps,
            trajectory=_stack_history(history) if record else {},
        )

    def _step_fused(self, k: np.ndarray, params: np.ndarray, record: bool) -> StepResult:
        """``step`` as one call of sim/fused.py's kernel (plus NumPy's log2 where R1 or R2 need it)."""
        f, e, n = self._fused, self.num_envs, self.scenario.num_vehicles
        k = np.ascontiguousarray(k, dtype=np.int64)
        params = np.ascontiguousarray(params, dtype=np.float64)
        state = self.state
        accel = self._no_profile
        if accel.shape[0]:  # scenario 4's profile, by AccelerationProfile itself, at the physics steps' times
            accel = np.empty_like(accel)
            t = state.t.copy()
            for i in range(self._decision_steps):
                accel[i] = self.profile(t)
                t += self._dt
        obs = np.empty((e, OBSERVATION_SIZE), np.float32)
        fo, bo, io = np.empty((f.F_SIZE, e)), np.empty((f.B_SIZE, e), bool), np.empty((f.O_LANES + n, e), np.int64)
        if record:
            steps = self._decision_steps
            history = (np.empty((steps, 6, e, n)), np.empty((steps, e)), np.empty((steps, e, n), np.int64),
                       np.empty((steps, e), np.int64))
        else:
            history = self._no_history
        n_sub, n_log = f.step_kernel(state.data, state.t, k, params, accel, self.ideal_lanes, self._cf, self._ci,
                                     record, obs, fo, bo, io, self._log_args, self._log_mask, *history)
        if n_log:
            logs = self._log_args[:n_log]
            np.log2(logs, out=logs)
            f.finish_log_terms(self._log_args, self._log_mask, self._cf, self._ci, fo, bo, io, state.t)
        ideal, roles, lanes = io[f.O_IDEAL], io[f.O_ROLES:f.O_LANES].T, io[f.O_LANES:]
        obs = self._observed(obs, state.data)
        self.obs, self._lanes, self.ideal_lanes, self.roles = obs, lanes, ideal, roles
        trajectory = {}
        if record:
            data, t, lane, ideal_lane = (h[:n_sub] for h in history) if n_sub < self._decision_steps else history
            trajectory = {"t": t, "x": data[:, 0], "y": data[:, 1], "vx": data[:, 2], "vy": data[:, 3],
                          "ax": data[:, 4], "ay": data[:, 5], "lane": lane, "ideal_lane": ideal_lane}
        return StepResult(
            obs=obs, reward=fo[f.F_REWARD], terminated=bo[f.B_TERMINATED], truncated=bo[f.B_TRUNCATED],
            terms=fo[f.F_TERMS:f.F_APPLIED].T, penalty=fo[f.F_PENALTY], total=fo[f.F_TOTAL], ideal_lane=ideal,
            roles=roles, collision=bo[f.B_COLLISION], boundary_exit=bo[f.B_BOUNDARY], end_of_section=bo[f.B_END],
            time_limit=bo[f.B_TIME_LIMIT], projected=bo[f.B_PROJECTED], applied=fo[f.F_APPLIED:].T,
            substeps=io[f.O_SUBSTEPS], trajectory=trajectory,
        )


def _stack_history(history: list[tuple]) -> dict[str, np.ndarray]:
    """Per-physics-step records as arrays [n_sub, E, N] (``t`` and ``ideal_lane``: [n_sub, E])."""
    if len(history) == 1:
        t, data, lanes, ideal = (a[None] for a in history[0])
    else:
        t, data, lanes, ideal = (np.stack(a) for a in zip(*history))
    data = data.transpose(0, 1, 3, 2)  # [n_sub, 6, E, N]
    return {"t": t, "x": data[:, 0], "y": data[:, 1], "vx": data[:, 2], "vy": data[:, 3],
            "ax": data[:, 4], "ay": data[:, 5], "lane": lanes.transpose(0, 2, 1), "ideal_lane": ideal}
