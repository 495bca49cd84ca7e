"""A trained policy as a controller (contract 1), and ``load_policy`` (contract 2).

``load_policy(spec)`` takes a run directory (its ``policy.msgpack``, else its
``checkpoint.msgpack``), a policy or checkpoint file, or ``pretrained:sN`` (a policy
shipped under ``hybridlane/pretrained/sN.msgpack``; ``pretrained:sN-paper``, the paper
preset's). The policy acts greedily:
``k = argmax_k Q(s, k, x_k(s))`` and the parameters ``x_k(s)`` of that k. A policy file may hold an
ensemble of networks (``train.exam_ensemble``, ``Policy.ensemble``): it acts on their mean Q and mean
parameters (``PDQN.ensemble_greedy``).
"""

from __future__ import annotations

import functools
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from hybridlane.agents.checkpoint import (
    CHECKPOINT_FORMAT, CHECKPOINT_NAME, POLICY_FORMAT, POLICY_NAME, read_msgpack, restore_tree,
)
from hybridlane.config import Config, ConfigError, load_config
from hybridlane.experiments import UsageError


def build_agent(cfg: Config):
    """The P-DQN / MP-DQN agent for a configuration: Table 1's ranges, the input scale of the networks.

    Agents are pure functions of their inputs, so one is shared per (agent config, ranges, scale):
    training runs and policies of one configuration reuse its compiled functions.
    """
    from hybridlane.sim.actions import parameter_bounds
    from hybridlane.sim.observation import observation_scale, observation_size

    low, high = parameter_bounds(cfg.dynamics)
    scale = observation_scale(cfg) if cfg.agent.scale_inputs and not cfg.observation.normalize else None
    as_key = lambda a: None if a is None else tuple(np.asarray(a, float).ravel().tolist())  # noqa: E731
    return _shared_agent(cfg.agent, as_key(low), as_key(high), as_key(scale), observation_size(cfg))


@functools.lru_cache(maxsize=16)
def _shared_agent(agent_cfg, low: tuple, high: tuple, scale: tuple | None, obs_dim: int):
    from hybridlane.agents.pdqn import PDQN

    shape = (3, 2)
    return PDQN(agent_cfg, np.reshape(low, shape), np.reshape(high, shape), None if scale is None else np.array(scale),
                obs_dim=obs_dim)


class Policy:
    """The greedy P-DQN policy: a controller with ``reset()`` and ``act(obs, info) -> (k, (a_x, a_y))``."""

    def __init__(self, config: Config, actor_params: Any, critic_params: Any, scenario: int | None = None,
                 algo: str | None = None, episode: int | None = None, agent=None):
        self.config = config
        self.scenario = scenario
        self.algo = algo or config.agent.algo
        self.episode = episode  # training episodes behind these weights
        self.decision_steps: int | None = config.dynamics.decision_steps
        self.agent = agent if agent is not None else build_agent(config)  # reuse one to skip recompiling
        self.actor_params, self.critic_params = actor_params, critic_params
        self.members: tuple[Policy, ...] = ()  # an ensemble's policies (``ensemble``); () for one network pair
        self._stacks = None

    @classmethod
    def ensemble(cls, members: list["Policy"]) -> "Policy":
        """The action ensemble of ``members`` (policies of one config, two or more): it acts on their mean Q
        and mean parameters (``PDQN.ensemble_greedy``); its own networks, ``episode`` and scenario are the
        first member's."""
        import jax

        if len(members) < 2 or any(m.members for m in members):
            raise ValueError("an ensemble needs two or more policies of one network pair each")
        lead = members[0]
        out = cls(lead.config, lead.actor_params, lead.critic_params, lead.scenario, lead.algo, lead.episode,
                  agent=lead.agent)
        out.members = tuple(members)
        stack = lambda trees: jax.tree.map(lambda *leaves: np.stack([np.asarray(a) for a in leaves]), *trees)  # noqa: E731
        out._stacks = (stack([m.actor_params for m in members]), stack([m.critic_params for m in members]))
        return out

    def digest(self) -> str:
        """SHA-256 of the networks' weights (actor, then critic): which policy this is, whatever file holds it."""
        import hashlib

        import jax

        h = hashlib.sha256()
        pairs = [(m.actor_params, m.critic_params) for m in self.members] or [(self.actor_params, self.critic_params)]
        for leaf in jax.tree.leaves(pairs):
            a = np.ascontiguousarray(np.asarray(leaf))
            h.update(f"{a.dtype}{a.shape}".encode())
            h.update(a.tobytes())
        return h.hexdigest()

    def reset(self) -> None:
        """Nothing to reset: the policy is a function of the current observation."""

    def act(self, obs: np.ndarray, info: dict | None = None) -> tuple[int, np.ndarray]:
        k, x = self.act_batch(np.asarray(obs, np.float32)[None, :])
        return int(k[0]), x[0]

    def reset_batch(self, num_envs: int) -> None:
        """Nothing to reset (batched evaluation, ``experiments.record.record_batch``)."""

    def act_batch(self, obs: np.ndarray, vehicles: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Greedy actions for observations [E, obs_dim] (24 and the extras it observes): k [E] and (a_x, a_y) of that k [E, 2].

        ``vehicles`` (the batched ``info``) is accepted for the controller interface and unused.
        """
        obs = np.asarray(obs, np.float32)
        if obs.shape[-1] != self.agent.obs_dim:  # an environment of another observation.ego_speed / section_end
            seen = self.config.observation
            raise ValueError(f"this policy observes {self.agent.obs_dim} values (observation.ego_speed = "
                             f"{seen.ego_speed}, observation.section_end = {seen.section_end}), "
                             f"the environment gave {obs.shape[-1]}")
        if self._stacks is not None:
            k, x = self.agent.ensemble_greedy(*self._stacks, obs)
        else:
            k, x = self.agent.greedy(self.actor_params, self.critic_params, obs)
        k, x = np.asarray(k), np.asarray(x, np.float64)
        return k, x[np.arange(len(k)), k]

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """Q(s, k, x_k(s)) for k = 0, 1, 2 (diagnostics; an ensemble's mean over its members)."""
        obs = np.asarray(obs, np.float32)
        if self.members:
            return np.mean([m.q_values(obs) for m in self.members], axis=0)
        x = self.agent.parameters(self.actor_params, obs)
        return np.asarray(self.agent.q_values(self.critic_params, obs, x))


def policy_payload(cfg: Config, state, scenario: int | None, episode: int) -> dict:
    """What a policy file holds: the exact config, the online networks, where they come from."""
    from flax import serialization

    from hybridlane.config import to_toml

    return {"config_toml": to_toml(cfg), "algo": cfg.agent.algo, "scenario": -1 if scenario is None else scenario,
            "episode": episode, "actor": serialization.to_state_dict(state.actor),
            "critic": serialization.to_state_dict(state.critic)}


def ensemble_payload(payloads: list[dict]) -> dict:
    """What a policy file of an ensemble holds (``Policy.ensemble``): the first member's payload, whose
    networks stay its ``actor`` and ``critic``, and every member's episode and networks under ``ensemble``."""
    return {**payloads[0], "ensemble": [{"episode": p["episode"], "actor": p["actor"], "critic": p["critic"]}
                                        for p in payloads]}


def policy_from_document(doc: dict, path: Path) -> Policy:
    """A Policy from a policy or checkpoint file's contents (checkpoints hold the policy under ``policy``);
    one with an ``ensemble`` list (``ensemble_payload``) is the ensemble of its members."""
    import jax

    if doc.get("format") == CHECKPOINT_FORMAT:
        doc = doc["policy"]
    try:
        cfg = load_config(_toml_mapping(doc["config_toml"], path))
    except ConfigError as err:
        raise UsageError(f"{path}: the stored configuration is not valid here ({err})") from None
    except KeyError:
        raise UsageError(f"{path}: the file has no configuration") from None
    agent = build_agent(cfg)
    template = agent.init(jax.random.key(0))
    try:
        actor = restore_tree(template.actor, doc["actor"], "the actor network", path)
        critic = restore_tree(template.critic, doc["critic"], "the critic network", path)
    except KeyError as err:
        raise UsageError(f"{path}: the file has no {err.args[0]} network") from None
    scenario = None if int(doc.get("scenario", -1)) < 0 else int(doc["scenario"])
    algo = str(doc.get("algo", cfg.agent.algo))
    if "ensemble" not in doc:
        return Policy(cfg, actor, critic, scenario, algo, int(doc.get("episode", 0)), agent=agent)
    members = doc["ensemble"]
    if isinstance(members, dict) and set(members) == {str(i) for i in range(len(members))}:
        members = [members[str(i)] for i in range(len(members))]  # write_msgpack stores a list as {"0": ...}
    if not isinstance(members, list) or len(members) < 2 or not all(isinstance(m, dict) for m in members):
        raise UsageError(f"{path}: the file's ensemble is not a list of two or more networks")
    try:
        return Policy.ensemble([
            Policy(cfg, restore_tree(template.actor, m["actor"], f"member {i}'s actor network", path),
                   restore_tree(template.critic, m["critic"], f"member {i}'s critic network", path),
                   scenario, algo, int(m.get("episode", 0)), agent=agent) for i, m in enumerate(members)])
    except KeyError as err:
        raise UsageError(f"{path}: a member of the file's ensemble has no {err.args[0]} network") from None


def load_policy(spec: str | Path) -> Policy:
    """A trained policy from a run directory, a policy/checkpoint file, or ``pretrained:sN``."""
    text = str(spec)
    if text.startswith("pretrained:"):
        name = text.split(":", 1)[1]
        ref = resources.files("hybridlane").joinpath("pretrained", f"{name}.msgpack")
        if not ref.is_file():
            raise UsageError(f"no pretrained policy {name!r} (hybridlane/pretrained/{name}.msgpack is not shipped)")
        with resources.as_file(ref) as path:
            return policy_from_document(read_msgpack(path, POLICY_FORMAT), path)
    path = Path(spec)
    if path.is_dir():
        for name, kind in ((POLICY_NAME, POLICY_FORMAT), (CHECKPOINT_NAME, CHECKPOINT_FORMAT)):
            if (path / name).is_file():
                return policy_from_document(read_msgpack(path / name, kind), path / name)
        raise UsageError(f"{path}: no {POLICY_NAME} or {CHECKPOINT_NAME} in this directory (not a training run?)")
    if not path.exists():
        raise UsageError(f"no such policy: {path} (give a run directory, a .msgpack file or pretrained:sN)")
    try:
        doc = read_msgpack(path, POLICY_FORMAT)
    except UsageError:
        doc = read_msgpack(path, CHECKPOINT_FORMAT)
    return policy_from_document(doc, path)


def _toml_mapping(text: str, path: Path) -> dict:
    import tomllib

    try:
        return tomllib.loads(str(text))
    except tomllib.TOMLDecodeError as err:
        raise UsageError(f"{path}: the stored configuration is not valid TOML ({err})") from None
