"""The compiled kernel (sim/fused.py) against the NumPy reference: bit for bit, step for step.

Every rollout runs the same seeded random actions through ``backend="numba"`` and
``backend="numpy"`` and asserts equality (``assert_array_equal``, not ``approx``) of the
observation, reward, flags, the whole ``info`` (types included) and the state after every
step, across episode ends: the single env resets itself, the vector env autoresets, and
with ``default``'s five physics steps per decision its environments end at different
physics steps of one decision (the ended ones frozen, the history still recorded).
"""

from __future__ import annotations

import numpy as np
import pytest

from hybridlane.config import load_config
from hybridlane.envs import LaneChangeEnv, LaneChangeVectorEnv
from hybridlane.sim import Simulation, core
from hybridlane.sim.scenarios import get_scenario
from hybridlane.sim.seeding import counter_uniforms
from hybridlane.sim.traffic import ScriptedTraffic

pytest.importorskip("numba")

STEPS = 120
SHORT = {"episode": {"max_time": 4.0}}  # time limits
SHORT_ROAD = {"road": {"section_length": 100.0}}  # ends of section, in scenarios 2 and 4 within 5 s
VARIANTS = [  # (preset, overrides): the options that change the step's arithmetic, both ways
    ("paper", None),
    ("default", None),
    ("paper", {"observation": {"normalize": True}, "reward": {"ideal_lane_tie": "previous"}, **SHORT}),
    ("default", {"observation": {"normalize": True}, "reward": {"ideal_lane_tie": "current",
                                                                  "lane_changing_form": "sign"}, **SHORT_ROAD}),
    ("paper", {"reward": {"lane_changing_form": "speed", "scale_output": True}, **SHORT_ROAD}),
    ("default", {"episode": {"end_of_section": "terminated", "max_time": 6.0}}),
    ("default", {"reward": {"inverse_ttc_threshold": 0.05, "weights": {"inverse_ttc": 100.0}}}),
    ("default", {"reward": {"inverse_ttc_delta_1_margin": 0.5, "inverse_ttc_delta_2_margin": 4.0,
                            "weights": {"inverse_ttc": 100.0}}}),
    ("default", {"reward": {"car_following_bound_scale": 3.0, "lane_keeping_cap": 1.2}}),
    ("paper", {"reward": {"lane_keeping_linear": 0.4, "lane_keeping_cap": 1.2}, **SHORT}),
    ("default", {"reward": {"lane_keeping_linear": 0.7}, **SHORT_ROAD}),
    ("default", {"reward": {"time_gap_tolerance": 0.1, "time_gap_cap": 0.7, "weights": {"time_gap": 30.0}}}),
    ("default", {"reward": {"time_gap_window": 3.0, "weights": {"time_gap": 5.0}}, **SHORT_ROAD}),  # off, then on
    ("default", {"reward": {"time_gap_window": 3.0, "time_gap_progress": 20.0, "time_gap_cap": 3.0,
                            "weights": {"time_gap": 5.0}}, **SHORT_ROAD}),  # the shaping in and out of the window
    ("default", {"dynamics": {"shield_inverse_ttc": 0.1}}),  # the filter runs before either backend's step
    ("default", {"observation": {"ego_speed": True}}),
    ("paper", {"observation": {"ego_speed": True, "normalize": True}, **SHORT}),
    ("default", {"observation": {"section_end": True, "normalize": True}, "reward": {"section_end_penalty": -50.0},
                 **SHORT_ROAD}),  # the section's end observed and charged, after either backend's step
]


def _actions(rng: np.random.Generator, size: int, steps: int):
    """Random actions held for random stretches (so that lane changes and road exits happen)."""
    k = np.empty((steps, size), np.int64)
    a = np.empty((steps, size, 2))
    for e in range(size):
        i = 0
        while i < steps:
            run = int(rng.integers(1, 15))
            k[i:i + run, e] = rng.integers(0, 3)
            a[i:i + run, e] = rng.uniform([-3.5, -4.5], [3.5, 4.5])  # beyond Table 1: some get projected
            i += run
    return k, a


def assert_same(a, b, where=""):
    """Equal values and equal types, recursively (dicts, sequences, arrays, scalars)."""
    assert type(a) is type(b), f"{where}: {type(a)} != {type(b)}"
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for key in a:
            assert_same(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, (tuple, list)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, f"{where}: {a.dtype}{a.shape} != {b.dtype}{b.shape}"
        np.testing.assert_array_equal(a, b, err_msg=where)
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def _assert_same_state(sims, where):
    np.testing.assert_array_equal(sims[0].state.data, sims[1].state.data, err_msg=f"{where}: state")
    np.testing.assert_array_equal(sims[0].state.t, sims[1].state.t, err_msg=f"{where}: t")


@pytest.mark.parametrize("scenario", [1, 2, 3, 4])
@pytest.mark.parametrize("variant", range(len(VARIANTS)))
def test_single_env_backends_agree(scenario, variant):
    preset, overrides = VARIANTS[variant]
    envs = [LaneChangeEnv(scenario=scenario, config=overrides, preset=preset, backend=b) for b in ("numba", "numpy")]
    assert [env.sim.backend for env in envs] == ["numba", "numpy"]
    rng = np.random.default_rng(scenario * 10 + variant)
    ks, params = _actions(rng, 1, STEPS)
    ends = 0
    outs = [env.reset(seed=scenario) for env in envs]
    for i in range(STEPS):
        assert_same(outs[0], outs[1], f"step {i}")
        _assert_same_state([env.sim for env in envs], f"step {i}")
        action = (int(ks[i, 0]), params[i, 0].astype(np.float32))
        outs = [env.step(action) for env in envs]
        if outs[0][2] or outs[0][3]:
            assert_same(outs[0], outs[1], f"step {i}")
            ends += 1
            perturb = bool(ends % 2)
            outs = [env.reset(options={"perturb": perturb}) for env in envs]
    assert_same(outs[0], outs[1], "last step")
    if variant == 1 or variant > 2:  # these episodes are short enough to end in STEPS decisions
        assert ends > 0


@pytest.mark.parametrize("scenario", [1, 2, 3, 4])
@pytest.mark.parametrize("variant", range(len(VARIANTS)))
def test_vector_env_backends_agree(scenario, variant):
    preset, overrides = VARIANTS[variant]
    n = 7
    vecs = [LaneChangeVectorEnv(n, scenario=scenario, config=overrides, preset=preset, backend=b)
            for b in ("numba", "numpy")]
    rng = np.random.default_rng(100 + scenario * 10 + variant)
    ks, params = _actions(rng, n, STEPS)
    outs = [vec.reset(seed=scenario, options={"perturb": np.arange(n) % 2 == 0}) for vec in vecs]
    ends = 0
    for i in range(STEPS):
        assert_same(outs[0], outs[1], f"step {i}")
        _assert_same_state([vec.sim for vec in vecs], f"step {i}")
        outs = [vec.step((ks[i], params[i].astype(np.float32))) for vec in vecs]
        ends += int(np.sum(outs[0][2] | outs[0][3]))
    assert_same(outs[0], outs[1], "last step")
    if variant == 1 or variant > 2:
        assert ends > 0


@pytest.mark.parametrize("scenario", [2, 4])
@pytest.mark.parametrize("record", [False, True])
@pytest.mark.parametrize("preset", ["paper", "default"])
def test_simulation_backends_agree(scenario, record, preset):
    """``Simulation.step`` itself: every ``StepResult`` field, the trajectory of envs that end at
    different physics steps, masked resets perturbed or not."""
    n = 7
    cfg = load_config(SHORT_ROAD, preset)
    sims = [Simulation(cfg, get_scenario(scenario), n, backend=b) for b in ("numba", "numpy")]
    seeds, episodes = np.arange(n, dtype=np.uint64), np.zeros(n, np.uint64)
    for sim in sims:
        sim.reset(counter_uniforms(seeds, episodes, sim.noise_size), np.arange(n) % 3 == 0)
    rng = np.random.default_rng(scenario)
    ks, params = _actions(rng, n, STEPS)
    partial = 0
    for i in range(STEPS):
        results = [sim.step(ks[i], params[i], record=record) for sim in sims]
        fields = list(results[0].__dataclass_fields__)
        assert_same({f: getattr(results[0], f) for f in fields}, {f: getattr(results[1], f) for f in fields},
                    f"step {i}")
        _assert_same_state(sims, f"step {i}")
        assert_same((sims[0].obs, sims[0].lanes, sims[0].ideal_lanes, sims[0].roles),
                    (sims[1].obs, sims[1].lanes, sims[1].ideal_lanes, sims[1].roles), f"step {i}")
        r = results[0]
        done = r.terminated | r.truncated
        partial += int(np.any(r.substeps < r.substeps.max()))
        if done.any():
            episodes += done.astype(np.uint64)
            uniforms = counter_uniforms(seeds[done], episodes[done], sims[0].noise_size)
            perturb = rng.random(int(done.sum())) < 0.5
            obs = [sim.reset(uniforms, perturb, mask=done) for sim in sims]
            assert_same(obs[0], obs[1], f"reset after step {i}")
    if preset == "default":
        assert partial > 0  # some environments ended before others within one decision


def test_auto_backend_and_errors(monkeypatch):
    cfg, scenario = load_config(None, "paper"), get_scenario(1)
    assert Simulation(cfg, scenario).backend == "numba"
    assert Simulation(cfg, scenario, traffic=ScriptedTraffic(scenario)).backend == "numba"
    assert Simulation(cfg, scenario, backend="numpy").backend == "numpy"

    def custom(state, profile):  # a user's traffic (the seam for IDM neighbours): the NumPy path
        return np.zeros((2,) + state.data.shape[1:])

    assert Simulation(cfg, scenario, traffic=custom).backend == "numpy"
    with pytest.raises(ValueError, match="ScriptedTraffic"):
        Simulation(cfg, scenario, traffic=custom, backend="numba")
    with pytest.raises(ValueError, match="backend must be"):
        Simulation(cfg, scenario, backend="jax")
    monkeypatch.setattr(core, "_fused_module", lambda: None)  # as if numba did not import
    assert Simulation(cfg, scenario).backend == "numpy"
    assert LaneChangeEnv(scenario=1).sim.backend == "numpy"
    with pytest.raises(ImportError, match="numba"):
        Simulation(cfg, scenario, backend="numba")
