"""Every value of the road, the vehicles, the rewards and the episodes.

Each field carries its unit and its source: the paper's table or equation,
DECISIONS.md (where the paper is silent or contradicts itself), or "ours" with
the reason. Axes follow the paper: x is lateral (0 at the left/upper road edge,
positive towards the right), y is longitudinal.
"""

from __future__ import annotations

from dataclasses import dataclass

from hybridlane.config.fields import param, section


@dataclass(frozen=True)
class RoadConfig:
    lane_width: float = param(3.75, "m", "Table 2, L", lo=0.0, lo_open=True)
    section_length: float = param(
        500.0, "m", "DECISIONS.md", lo=0.0, lo_open=True,
        doc="long enough for scenario 3's two lane changes at the free-flow speed",
    )
    vehicle_length: float = param(5.0, "m", "DECISIONS.md", lo=0.0, lo_open=True)
    vehicle_width: float = param(1.8, "m", "DECISIONS.md", lo=0.0, lo_open=True)
    free_flow_speed: float = param(15.0, "m/s", "DECISIONS.md, v_y^f of Eq. 15-16", lo=0.0, lo_open=True)


@dataclass(frozen=True)
class DynamicsConfig:
    dt: float = param(0.1, "s", "DECISIONS.md, Delta t of Eq. 3-4", lo=0.0, lo_open=True)
    decision_steps: int = param(
        1, "", "ours", lo=1,
        doc="physics steps an action is held for (rewards summed); 1 is the paper",
    )
    lateral_speed_max: float = param(1.0, "m/s", "DECISIONS.md, |v_x| bound", lo=0.0, lo_open=True)
    longitudinal_speed_min: float = param(0.0, "m/s", "DECISIONS.md", lo=0.0)
    longitudinal_speed_max: float = param(20.0, "m/s", "DECISIONS.md, v_max", lo=0.0, lo_open=True)
    lateral_accel_bound: float = param(0.3, "m/s^2", "Table 2, a_x^b", lo=0.0, lo_open=True)
    longitudinal_accel_bound: float = param(3.0, "m/s^2", "Table 2, a_y^b", lo=0.0, lo_open=True)
    keep_lane_tolerance: float = param(0.01, "m/s^2", "Table 2, epsilon (Table 1 ranges)", lo=0.0)
    shield_inverse_ttc: float = param(
        0.0, "1/s", "ours (the paper has no safety filter)", lo=0.0,
        doc="a safety filter (sim/shield.py): caps the ego's accelerations each decision so that Eq. 30's "
            "inverse TTC to each car it closes on, predicted (their accelerations held) at every physics step "
            "of the decision, is at most this; 0 is off "
            "(the paper)",
    )
    shield_delta_1_margin: float = param(
        0.3, "m", "ours", lo=0.0,
        doc="the filter's longitudinal case reaches |dx| < delta_1 + this, so a car the ego is moving "
            "behind counts before Eq. 30 does",
    )
    shield_delta_2_margin: float = param(
        2.0, "m", "ours", lo=0.0,
        doc="the filter's lateral case reaches |dy| < delta_2 + this (as the delta_1 margin)",
    )


@dataclass(frozen=True)
class RewardWeights:
    """Weights of Eq. 19 (Sec. 3: 20, 20, 0.5, 3, 1)."""

    safety_vehicles: float = param(20.0, "", "Sec. 3, weight of R1", lo=0.0)
    safety_boundary: float = param(20.0, "", "Sec. 3, weight of R2", lo=0.0)
    car_following: float = param(0.5, "", "Sec. 3, weight of R3", lo=0.0)
    lane_keeping: float = param(3.0, "", "Sec. 3, weight of R4", lo=0.0)
    lane_changing: float = param(1.0, "", "Sec. 3, weight of R5", lo=0.0)
    comfort: float = param(
        0.0, "s^4/m^2", "ours (the paper has no such term)", lo=0.0,
        doc="weight of -(a_x^2 + a_y^2), the per-step quantity of Eq. 29's comfort metric; 0 is the paper",
    )
    efficiency: float = param(
        0.0, "", "ours (the paper has no such term)", lo=0.0,
        doc="weight of min(v_y0, v_f) / v_f, the ego's speed as a fraction of free flow (R3 does not value "
            "speed behind a slow leader); 0 is the paper",
    )
    inverse_ttc: float = param(
        0.0, "s", "ours (the paper has no such term)", lo=0.0,
        doc="weight of minus the largest inverse TTC against V1..V4, the per-step quantity of Eq. 30's metric "
            "(R1 counts distance, not closing speed); 0 is the paper",
    )
    time_gap: float = param(
        0.0, "", "ours (the paper has no such term)", lo=0.0,
        doc="weight of minus the time-gap hinge to the ideal lane's leader, V1 in that lane, V3 before the "
            "crossing (criterion 5 of the agent issue; R3 asks for a speed, never for the gap itself); 0 is the paper",
    )


@dataclass(frozen=True)
class RewardConfig:
    delta_1: float = param(2.8, "m", "Table 2, lateral risk threshold (Eq. 11, 30)", lo=0.0, lo_open=True)
    delta_2: float = param(14.0, "m", "Table 2, longitudinal risk threshold (Eq. 11, 30)", lo=0.0, lo_open=True)
    delta_3: float = param(1.5, "m", "Table 2, boundary risk threshold (Eq. 13)", lo=0.0, lo_open=True)
    tau: float = param(2.0, "s", "Table 2, desired time gap (Eq. 15-16)", lo=0.0, lo_open=True)
    standstill_distance: float = param(10.0, "m", "Table 2, d_s (Eq. 15-16)", lo=0.0)
    bound: float = param(-20.0, "", "Table 2, R^b (Eq. 11, 13, 14, 18)", hi=0.0, hi_open=True, doc="must be negative")
    weights: RewardWeights = section(RewardWeights)
    training_scale: float = param(1e-3, "", "Sec. 3, rewards x 1e-3 in training", lo=0.0, lo_open=True)
    scale_output: bool = param(False, "", "ours", doc="the env returns the weighted total times training_scale")
    lane_keeping_cap: float = param(
        0.0, "m", "ours (docs/research-log.md, \"R4's cap\"); 0 is Eq. 17", lo=0.0,
        doc="R4 is -min((x_0 - p_c*)^2, cap^2): the same pull to the centre within cap of it, but waiting in the "
            "other lane costs cap^2 per step instead of 3.75^2 (Eq. 17 charges 14 m^2 a step until the crossing); "
            "0 = no cap",
    )
    lane_keeping_linear: float = param(
        0.0, "m", "ours (docs/research-log.md, \"R4 near the centre\"); 0 is Eq. 17", lo=0.0,
        doc="R4 is -(|x_0 - p_c*|^2 + 2 l |x_0 - p_c*|) with l this: Eq. 17's pull, -dR4/d|offset| = 2 (|offset| + l), "
            "stays 2 l at the centre, where the square is flat (a residual lateral speed in keep lane, whose a_x "
            "Table 1 bounds by eps, drifts the ego 0.4-0.5 m off centre in the last seconds); the cap applies to the "
            "sum; 0 = Eq. 17",
    )
    car_following_bound_scale: float = param(
        1.0, "", "ours (docs/research-log.md, \"R3's floor\"); 1 is Eq. 14", lo=1.0,
        doc="R3's floor is this times R^b: Eq. 14 is flat once the speed error passes sqrt(-R^b) = 4.5 m/s, so "
            "an ego at a 10 m/s leader's speed 40 m or more behind it (v* = v_f = 15 m/s) feels no pull to "
            "close up; R1, R2 and R5 keep R^b",
    )
    lane_changing_form: str = param(
        "sign", "", "DECISIONS.md (Eq. 18 read with the text's sign)", choices=("sign", "speed"),
        doc="sign: +-|R^b| by the direction of v_x; speed: |R^b| v_x / v_x,max towards the ideal lane",
    )
    ideal_lane_tie: str = param(
        "current", "", "DECISIONS.md (Eq. 7: else the current lane)", choices=("current", "previous"),
        doc="when neither lane's leader is strictly faster, the ideal lane is the ego's current lane (Eq. 7) or "
            "the previous ideal lane (so braking or drifting across the line never makes a lane ideal)",
    )
    inverse_ttc_threshold: float = param(
        0.0, "1/s", "ours (the paper has no such term)", lo=0.0,
        doc="the inverse-TTC term counts only the part above this level, -max(0, ITTC - threshold): a hinge "
            "that asks for no time to collision shorter than 1 / threshold without taxing harmless closing; "
            "0 is the plain term",
    )
    inverse_ttc_delta_1_margin: float = param(
        0.0, "m", "ours (the paper has no such term)", lo=0.0,
        doc="widens delta_1 in the inverse-TTC term only: its longitudinal case counts while |dx| < delta_1 + "
            "this, so a policy trained on it keeps clear of Eq. 30's edge, where a perturbed start tips a "
            "crossing inside; R1 and the metric keep delta_1; 0 is the plain term",
    )
    inverse_ttc_delta_2_margin: float = param(
        0.0, "m", "ours (the paper has no such term)", lo=0.0,
        doc="widens delta_2 in the inverse-TTC term only: its lateral case counts while |dy| < delta_2 + this "
            "(as the delta_1 margin); 0 is the plain term",
    )
    time_gap_tolerance: float = param(
        0.25, "", "ours: criterion 5's band, tau +-25%", lo=0.0,
        doc="the time-gap term counts only the relative error |T / tau - 1| beyond this, T = (dy - d_s) / v_y0 "
            "to the ideal lane's leader, centre to centre (the gap R3 and Eq. 15-16 use)",
    )
    time_gap_cap: float = param(
        1.0, "", "ours", lo=0.0, lo_open=True,
        doc="the time-gap term's largest cost per step: an ego far behind, or stopped, costs this, not an "
            "unbounded error",
    )
    time_gap_window: float = param(
        0.0, "s", "ours: criterion 5 judges the last 15 s", lo=0.0,
        doc="the time-gap term counts only while the episode's end is at most this far ahead, estimated at "
            "constant speeds as the least (section_length - y_i) / v_y,i over the vehicles (the episode ends "
            "when the first reaches the end): it then charges what criterion 5 judges, where it judges it, "
            "instead of every step of the catch-up; the 24 values do not show the end, so observe it "
            "(observation.section_end); 0 = every step",
    )
    time_gap_progress: float = param(
        0.0, "", "ours: potential-based shaping (Ng et al. 1999)", lo=0.0,
        doc="adds to the time-gap term, on every step and in or out of its window, this times dt d(Phi)/dt, Phi "
            "minus the hinge |T / tau - 1| - tolerance (capped): over a catch-up it sums to about this times the "
            "error it removes, however fast, and drifting out of the band costs as much at once; so it credits the "
            "catch-up when it happens rather than when the window charges its result, without the every-step "
            "term's premium on hurrying; weighted with the term by reward.weights.time_gap; 0 = none",
    )
    terminal_penalty: float = param(
        0.0, "", "ours (DECISIONS.md trial)", hi=0.0,
        doc="added once, raw units, when an episode ends in a collision or a boundary exit",
    )
    section_end_penalty: float = param(
        0.0, "1/m", "ours (the paper has no such term)", hi=0.0,
        doc="added once, raw units per metre of dp_c = |x_0 - p_c*| (Eq. 6), when the ego reaches the end of the "
            "section without a collision or a boundary exit: the section's end as a place to be in the ideal "
            "lane and centred (criterion 2), which truncation at the end otherwise leaves unasked; pair it with "
            "observation.section_end, or the state does not show when it comes; keep it times the widest dp_c "
            "(about 1.5 L) well inside terminal_penalty: the charge adds to what leaving the road saves (in "
            "scenario 3 at -150 the stages collapse to road exits, docs/research-log.md session 21); 0 = none",
    )


@dataclass(frozen=True)
class EpisodeConfig:
    end_of_section: str = param(
        "terminated", "", "Sec. 3 (terminated) / DECISIONS.md option", choices=("terminated", "truncated"),
        doc="truncated lets an agent bootstrap at the end of the section",
    )
    max_time: float = param(
        150.0, "s", "ours", lo=0.0, lo_open=True,
        doc="a truncation; the slowest car in every scenario ends the section within 100 s",
    )


@dataclass(frozen=True)
class ObservationConfig:
    missing_gap: float = param(
        200.0, "m", "DECISIONS.md sentinel", lo=0.0, lo_open=True,
        doc="a missing neighbour sits this far ahead/behind in its lane at the ego's speed",
    )
    normalize: bool = param(False, "", "ours", doc="divide each element by a fixed scale (see observation.py)")
    ego_speed: bool = param(
        False, "", "ours (Eq. 1-8 have no such values)",
        doc="append the ego's own speeds (v_x0, v_y0) to the 24 values: R3, the efficiency term and the time "
            "gap depend on v_y0, which the paper's state gives only relative to neighbours",
    )
    section_end: bool = param(
        False, "", "ours (Eq. 1-8 have no such value)",
        doc="append dp_e = road.section_length - y_0, the ego's distance to the end of the section (m), after "
            "the speeds: the episode ends there (Sec. 3), which the paper's state does not show",
    )


@dataclass(frozen=True)
class TrafficConfig:
    profile_amplitude: float = param(1.0, "m/s^2", "DECISIONS.md, scenario 4 (+-1 m/s^2)", lo=0.0)
    profile_components: int = param(3, "", "ours: sum of sinusoids, smooth and bounded", lo=1)
    profile_min_period: float = param(10.0, "s", "ours", lo=0.0, lo_open=True)
    profile_max_period: float = param(30.0, "s", "ours", lo=0.0, lo_open=True)
    profile_speed_swing: float = param(
        4.0, "m/s", "ours", lo=0.0,
        doc="bound on the leaders' speed change from their start, so they stay faster than V1 (5 m/s)",
    )
    perturb_position: float = param(2.0, "m", "DECISIONS.md evaluation perturbation, +- uniform", lo=0.0)
    perturb_speed: float = param(0.5, "m/s", "DECISIONS.md evaluation perturbation, +- uniform", lo=0.0)
    perturb_on_reset: bool = param(False, "", "ours", doc="perturb every reset (randomised training)")
