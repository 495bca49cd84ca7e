"""One typed, frozen configuration for everything the paper fixes or leaves open.

``Config()`` holds the paper's values as DECISIONS.md reads them (the ``paper``
preset). The ``default`` preset departs from it only where measurements showed
that it must; ``PRESETS`` lists each departure. Configurations load from TOML::

    preset = "default"            # optional, the base the file's values override
    [reward.weights]
    lane_keeping = 5.0
    [dynamics]
    decision_steps = 5

A wrong key, type or out-of-range value raises ``ConfigError`` naming the field.
"""

from __future__ import annotations

import dataclasses
import tomllib
import typing
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hybridlane.config.agent import AgentConfig, CurriculumConfig, RefineConfig, TrainConfig
from hybridlane.config.baseline import BaselineConfig, ScriptedPassConfig
from hybridlane.config.env import (
    DynamicsConfig,
    EpisodeConfig,
    ObservationConfig,
    RewardConfig,
    RewardWeights,
    RoadConfig,
    TrafficConfig,
)
from hybridlane.config.fields import ConfigError, check_value, param, section

__all__ = [
    "AgentConfig", "BaselineConfig", "Config", "ConfigError", "CurriculumConfig", "DynamicsConfig", "EpisodeConfig",
    "ObservationConfig", "PRESETS", "RefineConfig", "RewardConfig", "RewardWeights", "RoadConfig", "ScriptedPassConfig",
    "TrafficConfig", "TrainConfig",
    "load_config", "param", "preset", "section", "to_dict", "to_flat_dict", "to_toml", "with_overrides",
]


@dataclass(frozen=True)
class Config:
    road: RoadConfig = section(RoadConfig)
    dynamics: DynamicsConfig = section(DynamicsConfig)
    reward: RewardConfig = section(RewardConfig)
    episode: EpisodeConfig = section(EpisodeConfig)
    observation: ObservationConfig = section(ObservationConfig)
    traffic: TrafficConfig = section(TrafficConfig)
    baseline: BaselineConfig = section(BaselineConfig)
    scripted_pass: ScriptedPassConfig = section(ScriptedPassConfig)
    agent: AgentConfig = section(AgentConfig)
    train: TrainConfig = section(TrainConfig)
    refine: RefineConfig = section(RefineConfig)
    curriculum: CurriculumConfig = section(CurriculumConfig)

    def __post_init__(self) -> None:
        _check_consistency(self)


# Each preset is a set of overrides on Config() (the paper). Every departure of
# `default` is listed, with its evidence, in docs/departures.md.
PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "default": {
        # DECISIONS.md trial: at 0.1 s decisions gamma looks ~1 s ahead; a lane change takes ~7 s.
        "dynamics": {"decision_steps": 5},
        # Without the terminal penalty an early boundary exit ends the penalties and beats the lane change;
        # the comfort cost (ours, docs/agent.md) makes the learned control 3x smoother at no cost in safety.
        # R3 does not value speed behind a slow leader and Eq. 7 lets the ego make a lane ideal by braking,
        # so scenario 3's overtaking never paid; R5 as a constant +-|R^b| paid for creeping and weaving
        # (docs/departures.md): an efficiency term, R5 proportional to v_x, ties of Eq. 7 keep the ideal lane.
        "reward": {"terminal_penalty": -1000.0, "weights": {"comfort": 0.3, "efficiency": 5.0},
                   "lane_changing_form": "speed", "ideal_lane_tie": "previous"},
        # Reaching the section's end is a time limit of the scenario, not a failure: bootstrap there.
        "episode": {"end_of_section": "truncated"},
        # docs/agent.md: MP-DQN learned scenario 1, P-DQN not (same seed); gamma 0.95 per 0.5 s decision
        # (~10 s horizon); epsilon 1 -> 0.05 over 300 episodes.
        "agent": {"algo": "mpdqn", "gamma": 0.95, "epsilon_start": 1.0, "epsilon_end": 0.05, "epsilon_decay_episodes": 300},
        # docs/agent.md: trained on the one unperturbed start the policy fails the evaluation's perturbed
        # starts (scenario 2: 91 of 100 crash or leave the road); trained on perturbed starts, 0 of 100.
        # The last policy can be a worse one than training found (scenario 1 seed 1: 0 of 101 centred);
        # keeping the check with most successes on criteria 1-5 over 11 starts gave 101/101 in 3 of 3 seeds.
        # docs/research-log.md (session 6): the kept checks' policies still missed criteria 2 or 5 in 1-3% of 101
        # episodes, too rare for 11 check starts to see; 1.5x the paper's budgets gave more checks passing
        # 11 of 11, and an exam of the 8 best on 200 more starts picks among them (100 let a 98% one through).
        "train": {"perturb_starts": True, "keep_best": True, "check_episodes": 11, "check_success": "criteria",
                  "episodes": 3000, "episodes_scenario_4": 4500, "exam_episodes": 200},
        # docs/agent.md: from scratch, scenario 3 merges behind V2 (0 of 3 seeds make both changes); started
        # from the scenario-1 policy, which passes V2 first, 3 of 3 do; then the paper's 2,000 episodes.
        "curriculum": {"scenario_3_from": 1, "episodes": 2000},
    },
}


def preset(name: str) -> Config:
    """The named preset: ``paper`` or ``default``."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r} (choose from {', '.join(PRESETS)})")
    return _merge(Config(), PRESETS[name], "")


def load_config(source: Config | Mapping[str, Any] | str | Path | None = None, preset_name: str | None = None) -> Config:
    """A Config from a Config, a mapping or a TOML file; None gives the ``default`` preset.

    A mapping or file may name its base with ``preset = "..."``; ``preset_name``
    overrides that. Values given override the base.
    """
    if isinstance(source, Config):
        if preset_name is not None:
            raise ConfigError(f"give a Config or a preset, not both (got a Config and preset {preset_name!r})")
        return source
    if source is None:
        data: dict[str, Any] = {}
    elif isinstance(source, Mapping):
        data = dict(source)
    else:
        path = Path(source)
        try:
            with path.open("rb") as fh:
                data = tomllib.load(fh)
        except FileNotFoundError:
            raise ConfigError(f"config file not found: {path}") from None
        except tomllib.TOMLDecodeError as err:
            raise ConfigError(f"{path}: not valid TOML ({err})") from None
    base_name = data.pop("preset", "default")
    if preset_name is not None:
        base_name = preset_name
    if not isinstance(base_name, str):
        raise ConfigError(f"preset: expected a string, got {base_name!r}")
    return _merge(preset(base_name), data, "")


def with_overrides(cfg: Config, assignments: Iterable[str]) -> Config:
    """Apply ``section.field=value`` strings (values in TOML syntax; bare words are strings)."""
    data: dict[str, Any] = {}
    for item in assignments:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"override {item!r}: expected section.field=value")
        try:
            value = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()
        node = data
        parts = key.strip().split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override {item!r}: {part} is both a value and a section")
        node[parts[-1]] = value
    return _merge(cfg, data, "")


def to_dict(cfg: Any) -> dict[str, Any]:
    """The configuration as plain nested dicts (for TOML, JSON, checkpoints)."""
    return dataclasses.asdict(cfg)


def to_flat_dict(cfg: Any) -> dict[str, Any]:
    """The configuration as one level of ``section.field`` keys (for diffs and comparisons)."""
    out: dict[str, Any] = {}

    def walk(node: Mapping[str, Any], prefix: str) -> None:
        for key, value in node.items():
            if isinstance(value, Mapping):
                walk(value, f"{prefix}{key}.")
            else:
                out[f"{prefix}{key}"] = value

    walk(to_dict(cfg), "")
    return out


def to_toml(cfg: Config) -> str:
    """The exact configuration as a TOML document that `load_config` reads back."""
    import tomli_w

    return tomli_w.dumps({"preset": "paper", **to_dict(cfg)})


def _merge(obj: Any, data: Mapping[str, Any], prefix: str) -> Any:
    if not isinstance(data, Mapping):
        raise ConfigError(f"{prefix.rstrip('.') or 'config'}: expected a table of values, got {data!r}")
    fields = {f.name: f for f in dataclasses.fields(obj)}
    hints = typing.get_type_hints(type(obj))
    changes: dict[str, Any] = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if key not in fields:
            known = ", ".join(fields) or "none"
            raise ConfigError(f"unknown config key {name!r} (known here: {known})")
        field = fields[key]
        if field.metadata.get("section"):
            changes[key] = _merge(getattr(obj, key), value, f"{name}.")
        else:
            changes[key] = check_value(name, value, field, hints[key])
    try:
        return dataclasses.replace(obj, **changes)
    except ConfigError:
        raise
    except (TypeError, ValueError) as err:  # pragma: no cover - defensive
        raise ConfigError(f"{prefix or 'config'}: {err}") from None


def _check_consistency(cfg: Config) -> None:
    """Relations between fields that one field's bounds cannot express."""
    road, dyn, rew, obs, traffic = cfg.road, cfg.dynamics, cfg.reward, cfg.observation, cfg.traffic
    if dyn.longitudinal_speed_min >= dyn.longitudinal_speed_max:
        raise ConfigError("dynamics.longitudinal_speed_min must be below dynamics.longitudinal_speed_max")
    if dyn.keep_lane_tolerance >= dyn.lateral_accel_bound:
        raise ConfigError("dynamics.keep_lane_tolerance must be below dynamics.lateral_accel_bound (Table 1)")
    if road.vehicle_width >= road.lane_width:
        raise ConfigError("road.vehicle_width must be below road.lane_width")
    headway = rew.tau * road.free_flow_speed + rew.standstill_distance  # d of Eq. 16
    if obs.missing_gap < max(rew.delta_2, headway):
        raise ConfigError(
            f"observation.missing_gap must be at least delta_2 and the headway d = {headway:g} m, "
            "so that a missing neighbour triggers no penalty"
        )
    # train.*_target (CONSTRAINED_TERMS): the checks measure them; each weight is its multiplier's start and floor
    tc, w = cfg.train, rew.weights
    if (tc.comfort_target or tc.inverse_ttc_target or tc.time_gap_target) and tc.check_success != "criteria":
        raise ConfigError("train.check_success must be \"criteria\" with train.comfort_target, inverse_ttc_target "
                          "or time_gap_target (the checks measure them)")
    if tc.comfort_target and not 0 < w.comfort <= tc.comfort_weight_max:
        raise ConfigError("train.comfort_target needs reward.weights.comfort above 0 and at most train.comfort_weight_max")
    if tc.inverse_ttc_target and not 0 < w.inverse_ttc <= tc.inverse_ttc_weight_max:
        raise ConfigError("train.inverse_ttc_target needs reward.weights.inverse_ttc above 0 and at most "
                          "train.inverse_ttc_weight_max")
    if tc.time_gap_target and not 0 < w.time_gap <= tc.time_gap_weight_max:
        raise ConfigError("train.time_gap_target needs reward.weights.time_gap above 0 and at most train.time_gap_weight_max")
    if tc.failed_start_test == "greedy" and not tc.failed_start_share:
        raise ConfigError("train.failed_start_test = \"greedy\" needs train.failed_start_share above 0 (it tests "
                          "the starts that share replays)")
    refine = cfg.refine
    if tc.baseline_filter != "none" and not (tc.baseline_share or refine.baseline_share):
        raise ConfigError("train.baseline_filter needs train.baseline_share or refine.baseline_share above 0 (it "
                          "filters the episodes those shares drive)")
    if cfg.agent.demonstration_weight and not (tc.baseline_share or refine.baseline_share):
        raise ConfigError("agent.demonstration_weight needs train.baseline_share or refine.baseline_share above 0 "
                          "(it clones the demonstrations those shares store)")
    if tc.baseline_share_decay and not (tc.baseline_share or refine.baseline_share):
        raise ConfigError("train.baseline_share_decay needs train.baseline_share or refine.baseline_share above 0 "
                          "(it lowers those shares)")
    if tc.baseline_controller != "mobil-idm" and not (tc.baseline_share or refine.baseline_share):
        raise ConfigError("train.baseline_controller needs train.baseline_share or refine.baseline_share above 0 "
                          "(it drives the episodes those shares give it)")
    if tc.exam_ensemble == 1:
        raise ConfigError("train.exam_ensemble must be 0 or at least 2 (an ensemble of one is the candidate itself)")
    if refine.last_exam_ensemble == 1:
        raise ConfigError("refine.last_exam_ensemble must be 0 or at least 2 (an ensemble of one is the candidate "
                          "itself)")
    stages = refine.comfort_episodes > 0 or refine.inverse_ttc_episodes > 0
    if tc.exam_ensemble and not tc.exam_episodes:
        raise ConfigError("train.exam_ensemble needs train.exam_episodes above 0 (the exam scores the ensembles)")
    if tc.exam_ensemble and stages:
        raise ConfigError("train.exam_ensemble makes the training's policy an ensemble, which a refine stage cannot "
                          "start from: give the chain's last stage refine.last_exam_ensemble instead")
    if refine.last_exam_ensemble and not (stages and (refine.exam_episodes or tc.exam_episodes)):
        raise ConfigError("refine.last_exam_ensemble needs refine stages and an exam (refine.exam_episodes or "
                          "train.exam_episodes above 0)")
    if refine.inverse_ttc_threshold_first and refine.inverse_ttc_stages < 2:
        raise ConfigError("refine.inverse_ttc_threshold_first needs refine.inverse_ttc_stages of 2 or more")
    if refine.section_end_penalty and not obs.section_end:
        raise ConfigError("refine.section_end_penalty needs observation.section_end (the state must show when "
                          "the charge comes)")
    if traffic.profile_min_period > traffic.profile_max_period:
        raise ConfigError("traffic.profile_min_period must not exceed traffic.profile_max_period")
