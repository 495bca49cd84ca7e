"""Checkpoint and policy files: atomic msgpack round trips, one-line errors, load_policy (contract 2)."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest

from hybridlane.agents import enable_compilation_cache, load_policy
from hybridlane.agents.checkpoint import POLICY_FORMAT, read_msgpack, write_msgpack
from hybridlane.agents.policy import Policy, build_agent, policy_payload
from hybridlane.config import preset, to_dict
from hybridlane.experiments import UsageError

enable_compilation_cache()  # the compiled agent functions survive between test runs


def test_msgpack_round_trip_is_atomic(tmp_path):
    path = tmp_path / "sub" / "x.msgpack"
    payload = {"a": np.arange(6, dtype=np.float32).reshape(2, 3), "n": 3, "s": "text", "nested": {"b": np.zeros(2)}}
    write_msgpack(path, "hybridlane-checkpoint", payload)
    write_msgpack(path, "hybridlane-checkpoint", payload)  # overwrite in place
    doc = read_msgpack(path, "hybridlane-checkpoint")
    np.testing.assert_array_equal(doc["a"], payload["a"])
    assert doc["n"] == 3 and doc["s"] == "text" and doc["format"] == "hybridlane-checkpoint"
    assert [p.name for p in path.parent.iterdir()] == ["x.msgpack"]  # no temporary file left behind


@pytest.mark.parametrize("content", [b"", b"\x93garbage\xff\x00" * 3, b"not msgpack at all"])
def test_corrupt_file_is_one_line_usage_error(tmp_path, content):
    path = tmp_path / "bad.msgpack"
    path.write_bytes(content)
    with pytest.raises(UsageError) as err:
        read_msgpack(path, "hybridlane-checkpoint")
    assert "\n" not in str(err.value) and str(path) in str(err.value)


def test_truncated_file_is_usage_error(tmp_path):
    path = tmp_path / "t.msgpack"
    write_msgpack(path, POLICY_FORMAT, {"big": np.ones(1000)})
    path.write_bytes(path.read_bytes()[:-100])
    with pytest.raises(UsageError, match="corrupt or truncated"):
        read_msgpack(path, POLICY_FORMAT)


def test_wrong_kind_is_rejected(tmp_path):
    path = tmp_path / "c.msgpack"
    write_msgpack(path, "hybridlane-checkpoint", {})
    with pytest.raises(UsageError, match="not a hybridlane-policy file"):
        read_msgpack(path, POLICY_FORMAT)


def _policy_file(tmp_path, cfg, seed=0):
    agent = build_agent(cfg)
    state = agent.init(jax.random.key(seed))
    path = tmp_path / "policy.msgpack"
    write_msgpack(path, POLICY_FORMAT, policy_payload(cfg, state, 1, 7))
    return path, state


def test_policy_save_load_gives_identical_parameters_and_actions(tmp_path):
    cfg = preset("default")
    path, state = _policy_file(tmp_path, cfg)
    for spec in (path, tmp_path, str(path)):
        policy = load_policy(spec)
        assert isinstance(policy, Policy)
        assert to_dict(policy.config) == to_dict(cfg) and policy.scenario == 1 and policy.episode == 7
        assert policy.decision_steps == cfg.dynamics.decision_steps
        for a, b in zip(jax.tree.leaves(policy.actor_params), jax.tree.leaves(state.actor)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    obs = np.random.default_rng(0).normal(size=(5, 24)).astype(np.float32)
    live = Policy(cfg, state.actor, state.critic)
    k, x = policy.act_batch(obs)
    k2, x2 = live.act_batch(obs)
    np.testing.assert_array_equal(k, k2)
    np.testing.assert_array_equal(x, x2)
    k1, a1 = policy.act(obs[0], {})
    assert isinstance(k1, int) and a1.shape == (2,) and k1 == k[0]


def test_policy_with_mismatched_networks_is_usage_error(tmp_path):
    cfg = preset("default")
    path, _ = _policy_file(tmp_path, cfg)
    doc = read_msgpack(path, POLICY_FORMAT)
    wider = dataclasses.replace(cfg, agent=dataclasses.replace(cfg.agent, hidden_size=cfg.agent.hidden_size + 1))
    from hybridlane.config import to_toml

    doc["config_toml"] = to_toml(wider)  # the stored networks no longer fit the stored config
    write_msgpack(path, POLICY_FORMAT, {k: v for k, v in doc.items() if k not in ("format", "format_version", "package_version")})
    with pytest.raises(UsageError) as err:
        load_policy(path)
    assert "does not match" in str(err.value) and "\n" not in str(err.value)


def test_load_policy_bad_specs(tmp_path):
    with pytest.raises(UsageError, match="no such policy"):
        load_policy(tmp_path / "missing")
    with pytest.raises(UsageError, match="not a training run"):
        load_policy(tmp_path)
    with pytest.raises(UsageError, match="no pretrained policy"):
        load_policy("pretrained:s99")
    bad = tmp_path / "bad.msgpack"
    bad.write_bytes(b"\x00\x01")
    with pytest.raises(UsageError):
        load_policy(bad)


def test_an_ensemble_policy_file_loads_as_the_ensemble_of_its_members(tmp_path):
    """train.exam_ensemble's policy file (ensemble_payload): every member's networks under ``ensemble``; it
    loads as Policy.ensemble of them, acts as that ensemble, and a broken member list is a one-line error."""
    from hybridlane.agents.policy import ensemble_payload

    cfg = preset("default")
    agent = build_agent(cfg)
    states = [agent.init(jax.random.key(seed)) for seed in (0, 1, 2)]
    path = tmp_path / "policy.msgpack"
    write_msgpack(path, POLICY_FORMAT, ensemble_payload([policy_payload(cfg, s, 2, e) for s, e in zip(states, (40, 0, 32))]))
    policy = load_policy(path)
    assert [m.episode for m in policy.members] == [40, 0, 32] and policy.episode == 40 and policy.scenario == 2
    live = Policy.ensemble([Policy(cfg, s.actor, s.critic) for s in states])
    obs = np.random.default_rng(1).normal(size=(16, 24)).astype(np.float32)
    for a, b in zip(policy.act_batch(obs), live.act_batch(obs)):
        np.testing.assert_array_equal(a, b)
    single = Policy(cfg, states[0].actor, states[0].critic)
    assert policy.digest() == live.digest() != single.digest()
    np.testing.assert_allclose(policy.q_values(obs), np.mean([Policy(cfg, s.actor, s.critic).q_values(obs)
                                                             for s in states], axis=0), rtol=1e-6)
    with pytest.raises(ValueError):
        Policy.ensemble([single])
    doc = read_msgpack(path, POLICY_FORMAT)
    bare = {k: v for k, v in doc.items() if k not in ("format", "format_version", "package_version")}
    first = bare["ensemble"]["0"]  # write_msgpack stores a list as {"0": ..., "1": ...}
    for broken, message in (({**bare, "ensemble": [first]}, "two or more"),
                            ({**bare, "ensemble": [first, {"actor": bare["actor"]}]}, "no critic")):
        write_msgpack(path, POLICY_FORMAT, broken)
        with pytest.raises(UsageError, match=message) as err:
            load_policy(path)
        assert "\n" not in str(err.value)
