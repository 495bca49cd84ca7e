import dataclasses

import pytest

from hybridlane.config import Config, ConfigError, PRESETS, load_config, preset, to_toml, with_overrides


def test_config_is_the_paper():
    cfg = Config()
    assert cfg.road.lane_width == 3.75  # Table 2
    assert (cfg.reward.delta_1, cfg.reward.delta_2, cfg.reward.delta_3) == (2.8, 14.0, 1.5)
    assert (cfg.reward.tau, cfg.reward.standstill_distance, cfg.reward.bound) == (2.0, 10.0, -20.0)
    assert (cfg.dynamics.lateral_accel_bound, cfg.dynamics.longitudinal_accel_bound) == (0.3, 3.0)
    assert cfg.dynamics.keep_lane_tolerance == 0.01
    w = cfg.reward.weights
    assert (w.safety_vehicles, w.safety_boundary, w.car_following, w.lane_keeping, w.lane_changing) == (20, 20, 0.5, 3, 1)
    assert cfg.reward.training_scale == 1e-3
    assert cfg.dynamics.decision_steps == 1 and cfg.reward.terminal_penalty == 0.0
    assert cfg.episode.end_of_section == "terminated"


def test_config_is_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        Config().road.lane_width = 4.0  # type: ignore[misc]


def test_presets():
    assert preset("paper") == Config()
    default = preset("default")
    assert default.dynamics.decision_steps == 5
    assert default.reward.terminal_penalty == -1000.0
    assert default.episode.end_of_section == "truncated"
    assert set(PRESETS) == {"paper", "default"}
    with pytest.raises(ConfigError, match="unknown preset 'fast'"):
        preset("fast")


def test_load_none_is_default_preset():
    assert load_config(None) == preset("default")
    assert load_config(None, "paper") == Config()


def test_toml_file_overrides_its_preset(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('preset = "paper"\n[reward.weights]\nlane_keeping = 5\n[dynamics]\ndecision_steps = 2\n')
    cfg = load_config(path)
    assert cfg.reward.weights.lane_keeping == 5.0 and isinstance(cfg.reward.weights.lane_keeping, float)
    assert cfg.dynamics.decision_steps == 2
    assert cfg.reward.terminal_penalty == 0.0  # from the paper base
    assert load_config(path, "default").reward.terminal_penalty == -1000.0


def test_to_toml_round_trip(tmp_path):
    cfg = with_overrides(preset("default"), ["reward.weights.car_following=0.7", "episode.max_time=90",
                                             'refine.stage_set=["comfort:reward.tau=1.5", "comfort:dynamics.dt=0.05"]'])
    assert cfg.refine.stage_set == ("comfort:reward.tau=1.5", "comfort:dynamics.dt=0.05")  # a list, held as a tuple
    path = tmp_path / "exact.toml"
    path.write_text(to_toml(cfg))
    assert load_config(path) == cfg


@pytest.mark.parametrize(
    "data, message",
    [
        ({"reward": {"delta_9": 1.0}}, "unknown config key 'reward.delta_9'"),
        ({"rewards": {}}, "unknown config key 'rewards'"),
        ({"dynamics": {"decision_steps": 2.5}}, "dynamics.decision_steps: expected an integer"),
        ({"dynamics": {"dt": "fast"}}, "dynamics.dt: expected a number"),
        ({"dynamics": {"dt": -0.1}}, r"dynamics.dt: -0.1 is out of range \(must be > 0.0\)"),
        ({"reward": {"bound": 5}}, "reward.bound: 5.0 is out of range"),
        ({"reward": {"bound": 0}}, r"reward.bound: 0.0 is out of range \(must be < 0.0\)"),
        ({"reward": {"lane_changing_form": "cubic"}}, "reward.lane_changing_form: 'cubic' is not one of"),
        ({"observation": {"normalize": 1}}, "observation.normalize: expected true or false"),
        ({"reward": {"weights": 3}}, "reward.weights: expected a table"),
        ({"observation": {"missing_gap": 20.0}}, "observation.missing_gap must be at least"),
        ({"train": {"failed_start_test": "greedy"}}, "failed_start_test = \"greedy\" needs train.failed_start_share"),
        ({"refine": {"section_end_penalty": -300.0}}, "refine.section_end_penalty needs observation.section_end"),
        ({"train": {"baseline_filter": "criteria"}}, "train.baseline_filter needs train.baseline_share"),
        ({"train": {"baseline_controller": "scripted-pass"}}, "train.baseline_controller needs train.baseline_share"),
        ({"train": {"baseline_share_decay": 0.5}}, "train.baseline_share_decay needs train.baseline_share"),
        ({"agent": {"demonstration_weight": 1.0}}, "agent.demonstration_weight needs train.baseline_share"),
        ({"refine": {"stage_set": "comfort:reward.tau=2"}}, "refine.stage_set: expected a list of strings"),
        ({"refine": {"stage_set": ["comfort:reward.tau=2", 3]}}, "refine.stage_set: expected a list of strings"),
        ({"train": {"exam_ensemble": 1}}, "train.exam_ensemble must be 0 or at least 2"),
        ({"refine": {"last_exam_ensemble": 1, "inverse_ttc_episodes": 10}}, "refine.last_exam_ensemble must be 0 or at"),
        ({"train": {"exam_ensemble": 3, "exam_episodes": 0}}, "train.exam_ensemble needs train.exam_episodes"),
        ({"train": {"exam_ensemble": 3}, "refine": {"inverse_ttc_episodes": 10}},
         "a refine stage cannot start from: give the chain's last stage refine.last_exam_ensemble"),
        ({"refine": {"last_exam_ensemble": 3}}, "refine.last_exam_ensemble needs refine stages and an exam"),
    ],
)
def test_bad_values_name_the_field(data, message):
    with pytest.raises(ConfigError, match=message):
        load_config(data)


def test_bad_toml_is_one_clear_error(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[reward\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(path)
    with pytest.raises(ConfigError, match="config file not found"):
        load_config(tmp_path / "missing.toml")


def test_overrides_parse_toml_values():
    cfg = with_overrides(Config(), ["reward.lane_changing_form=speed", "observation.normalize=true", "dynamics.dt=0.05"])
    assert cfg.reward.lane_changing_form == "speed" and cfg.observation.normalize and cfg.dynamics.dt == 0.05
    with pytest.raises(ConfigError, match="expected section.field=value"):
        with_overrides(Config(), ["reward.tau"])


def test_every_field_documents_unit_and_source():
    def walk(obj, prefix=""):
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if f.metadata.get("section"):
                yield from walk(value, f"{prefix}{f.name}.")
            else:
                yield f"{prefix}{f.name}", f.metadata

    fields = list(walk(Config()))
    assert len(fields) > 30
    for name, meta in fields:
        assert "source" in meta and meta["source"], f"{name} has no source"
        assert "unit" in meta, f"{name} has no unit"


def test_a_config_and_a_preset_together_is_an_error():
    cfg = with_overrides(Config(), ["reward.weights.lane_keeping=5"])
    assert load_config(cfg) is cfg
    with pytest.raises(ConfigError, match="not both"):
        load_config(cfg, "paper")
