"""Parameters of the MOBIL+IDM baseline (Sec. 4.2).

IDM (Treiber, Hennecke & Helbing 2000) drives longitudinally, MOBIL (Kesting,
Treiber & Helbing 2007) decides lane changes, and a quintic polynomial in the
lateral position carries a change out. Published values unless the paper fixes
them: with ``headway = "paper"`` (the default) IDM's time gap T is the paper's
``reward.tau`` and its jam distance s0 is the paper's standstill distance ``d_s``
turned into a bumper-to-bumper gap, ``s0 = d_s - road.vehicle_length`` (Eq. 16
measures ``d_s`` centre to centre; IDM's gap is bumper to bumper). IDM's desired
speed v0 is the free-flow speed ``road.free_flow_speed``. The lane-change duration
is not a field: it follows from the lateral bounds (see baselines/trajectory.py).
"""

from __future__ import annotations

from dataclasses import dataclass

from hybridlane.config.fields import param


@dataclass(frozen=True)
class BaselineConfig:
    # --- IDM (Treiber, Hennecke & Helbing 2000; car values of Kesting et al. 2007, Table 1)
    max_acceleration: float = param(
        1.4, "m/s^2", "Kesting et al. 2007, Table 1 (IDM a, cars)", lo=0.0, lo_open=True,
    )
    comfortable_deceleration: float = param(
        2.0, "m/s^2", "Kesting et al. 2007, Table 1 (IDM b, cars)", lo=0.0, lo_open=True,
    )
    acceleration_exponent: float = param(4.0, "", "Treiber et al. 2000 (IDM delta)", lo=0.0, lo_open=True)
    headway: str = param(
        "paper", "", "DECISIONS.md (the paper's tau and d_s feed IDM's T and s0)", choices=("paper", "published"),
        doc="paper: T = reward.tau, s0 = reward.standstill_distance - road.vehicle_length; "
            "published: T = time_gap, s0 = jam_distance",
    )
    time_gap: float = param(
        1.5, "s", "Kesting et al. 2007, Table 1 (IDM T, cars)", lo=0.0, lo_open=True,
        doc="used only with headway = 'published'",
    )
    jam_distance: float = param(
        2.0, "m", "Treiber et al. 2000; Kesting et al. 2007 (IDM s0)", lo=0.0,
        doc="bumper-to-bumper; used only with headway = 'published'",
    )
    # --- MOBIL, symmetric rules (Kesting, Treiber & Helbing 2007, Table 2)
    politeness: float = param(0.5, "", "Kesting et al. 2007, Table 2 (MOBIL p)", lo=0.0)
    changing_threshold: float = param(0.1, "m/s^2", "Kesting et al. 2007, Table 2 (MOBIL Delta a_th)", lo=0.0)
    safe_deceleration: float = param(
        4.0, "m/s^2", "Kesting et al. 2007, Table 2 (MOBIL b_safe)", lo=0.0, lo_open=True,
    )
    # --- Tracking of the predetermined lateral trajectory (ours)
    lateral_position_gain: float = param(
        0.5, "1/s^2", "ours", lo=0.0,
        doc="feedback on the lateral position error, added to the quintic's feed-forward acceleration; "
            "also holds the lane centre between changes",
    )
    lateral_speed_gain: float = param(
        1.0, "1/s", "ours", lo=0.0,
        doc="feedback on the lateral speed error (with the position gain: damping ratio ~0.7)",
    )


@dataclass(frozen=True)
class ScriptedPassConfig:
    """The scripted patient pass (baselines/scripted_pass.py): a demonstrator for the training
    (``train.baseline_controller``) and a reference controller for scenarios 1, 2 and 4. Not in the
    paper. The defaults are the most balanced plan of a random search over these fields on
    perturbed starts of scenario 2, the evaluation's and twice as wide, other than the evaluation's
    seeds (``tools/tune_scripted_pass.py``, docs/research-log.md, session 29)."""

    pass_speed_margin: float = param(
        2.7689, "m/s", "ours (tools/tune_scripted_pass.py)", lo=0.0,
        doc="the speed over V2's while the ego passes it",
    )
    pass_acceleration: float = param(
        0.8579, "m/s^2", "ours (tools/tune_scripted_pass.py)", lo=0.0, lo_open=True,
        doc="the longitudinal acceleration's bound while passing",
    )
    pass_distance: float = param(
        18.8774, "m", "ours (tools/tune_scripted_pass.py)", lo=0.0,
        doc="the ego this far ahead of V2 (centre to centre; behind it, when it lets V2 by) ends the pass: from then "
            "on it follows lane 2's leader",
    )
    speed_gain: float = param(
        0.6727, "1/s", "ours (tools/tune_scripted_pass.py)", lo=0.0, lo_open=True,
        doc="a_y = speed_gain (v_ref - v_y), before the bounds",
    )
    follow_gain: float = param(
        0.1265, "1/s", "ours (tools/tune_scripted_pass.py)", lo=0.0, lo_open=True,
        doc="v_ref = v_L + follow_gain (dy_L - d_s - tau v_L) behind lane 2's leader L: the time gap tau of "
            "Eq. 15-16 at rest, and a closing speed over the gap (Eq. 30's longitudinal case) below follow_gain",
    )
    follow_acceleration: float = param(
        0.3505, "m/s^2", "ours (tools/tune_scripted_pass.py)", lo=0.0, lo_open=True,
        doc="the longitudinal acceleration's bound after the pass (the feedback's; the feed-forward adds to it)",
    )
    follow_speed_max: float = param(
        15.0, "m/s", "ours (docs/research-log.md, session 30)", lo=0.0, lo_open=True,
        doc="the speed target's cap behind lane 2's leader (before the pass and without a leader: road.free_flow_speed); "
            "above the free-flow speed the ego can close a gap on scenario 4's leaders, which speed up to ~14 m/s",
    )
    follow_feedforward: float = param(
        0.0, "", "ours (docs/research-log.md, session 30)", lo=0.0, hi=1.0,
        doc="f, the share of lane 2's leader's acceleration a_L fed forward behind it (as in CACC): v_ref "
            "loses f tau a_L, the gap tau v_L grows by while L speeds up, and the command gains f a_L beyond "
            "follow_acceleration; 1 tracks the time gap of an accelerating leader without lag, 0 = none (the "
            "leaders of scenarios 1-3 keep their speed, so it acts in scenario 4 alone)",
    )
    origin_gain: float = param(
        0.1192, "1/s", "ours (tools/tune_scripted_pass.py)", lo=0.0,
        doc="while within delta_1 of lane 1's centre, v_ref <= v_V1 + origin_gain (dy_V1 - d_s): a closing speed "
            "on lane 1's leader V1 over the gap below origin_gain",
    )
    jerk: float = param(
        1.4431, "m/s^3", "ours (tools/tune_scripted_pass.py)", lo=0.0, lo_open=True,
        doc="the rate limit of the longitudinal command: it changes by at most jerk x dynamics.dt per call (held "
            "for several physics steps, as a demonstrator's is, that is a lower rate in time; the defaults were "
            "tuned so)",
    )
    creep_gain: float = param(
        0.1154, "1/s", "ours (tools/tune_scripted_pass.py)", lo=0.0,
        doc="beside V2, the ego creeps towards lane 2 at v_x = creep_gain (|dx_V2| - delta_1): a lateral inverse "
            "TTC to V2 (Eq. 30) below creep_gain, stopping where Eq. 30's longitudinal case to V2 would begin",
    )
    move_distance: float = param(
        14.5352, "m", "ours (tools/tune_scripted_pass.py; at least reward.delta_2)", lo=0.0,
        doc="the ego this far ahead of V2 (or behind it) starts the move to lane 2's centre (V2 is then past Eq. 30's "
            "lateral case)",
    )
    lateral_speed: float = param(
        1.0, "m/s", "ours (tools/tune_scripted_pass.py)", lo=0.0, lo_open=True,
        doc="the lateral speed's bound of the move (dynamics.lateral_speed_max bounds it too)",
    )
    lateral_acceleration: float = param(
        0.2608, "m/s^2", "ours (tools/tune_scripted_pass.py)", lo=0.0, lo_open=True,
        doc="the lateral acceleration's bound (dynamics.lateral_accel_bound bounds it too)",
    )
    lateral_braking_share: float = param(
        0.7, "", "ours", lo=0.0, lo_open=True, hi=1.0,
        doc="the move brakes onto the centre with this share of lateral_acceleration, leaving the rest to the "
            "speed tracking",
    )
    lateral_position_gain: float = param(
        0.8, "1/s", "ours", lo=0.0, lo_open=True,
        doc="near the centre the move's speed target is this times the distance to it",
    )
    lateral_speed_gain: float = param(
        3.0, "1/s", "ours", lo=0.0, lo_open=True, doc="a_x = lateral_speed_gain (v_x,ref - v_x), before the bounds",
    )
