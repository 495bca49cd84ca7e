"""The P-DQN / MP-DQN update of ``hybridlane.agents.pdqn`` in PyTorch eager mode, for the benchmark.

One update is Algorithm 1, lines 10-14, as ``PDQN.update`` does it: the critic loss
(Eq. 26) against the target of Eq. 28 from the target networks, a clipped Adam step on
the critic, then the actor loss (Eq. 27) through the *updated* critic with the critic
frozen, a clipped Adam step on the actor, and the Polyak updates of both targets.
The networks have the same shapes: the kernel-1 convolution over the four neighbours'
five features (a Linear on the last axis is that convolution), ``hidden_layers`` ReLU
layers of ``hidden_size``, the actor's tanh squashed into Table 1's ranges, the
critic's inputs divided by the parameter bounds, MP-DQN's three masked passes.

``TorchPDQN.load_jax(state)`` copies a JAX ``TrainState``'s networks in, so the two can
be compared update for update (``bench_agent.py`` does, before timing).
Importing this module needs ``torch`` (the ``bench`` extra).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

NUM_DECISIONS, PARAM_DIM, NUM_ROLES, ROLE_FEATURES, ROAD_FEATURES = 3, 2, 4, 5, 4


class Encoder(nn.Module):
    def __init__(self, features: int):
        super().__init__()
        self.conv = nn.Linear(ROLE_FEATURES, features)  # Conv(kernel_size=1) over the four roles

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        s1 = s[..., : NUM_ROLES * ROLE_FEATURES].unflatten(-1, (NUM_ROLES, ROLE_FEATURES))
        h = torch.relu(self.conv(s1)).flatten(-2)  # [..., 4 F], role-major as in pdqn.Encoder
        return torch.cat([h, s[..., -ROAD_FEATURES:]], -1)


def _mlp(inputs: int, hidden: int, layers: int, out: int) -> nn.Sequential:
    dims = [inputs] + [hidden] * layers
    mods: list[nn.Module] = []
    for i in range(layers):
        mods += [nn.Linear(dims[i], dims[i + 1]), nn.ReLU()]
    return nn.Sequential(*mods, nn.Linear(hidden, out))


class Actor(nn.Module):
    def __init__(self, features: int, hidden: int, layers: int):
        super().__init__()
        self.encoder = Encoder(features)
        self.mlp = _mlp(NUM_ROLES * features + ROAD_FEATURES, hidden, layers, NUM_DECISIONS * PARAM_DIM)

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.mlp(self.encoder(s))).unflatten(-1, (NUM_DECISIONS, PARAM_DIM))


class Critic(nn.Module):
    def __init__(self, features: int, hidden: int, layers: int):
        super().__init__()
        self.encoder = Encoder(features)
        self.mlp = _mlp(NUM_ROLES * features + ROAD_FEATURES + NUM_DECISIONS * PARAM_DIM, hidden, layers,
                        NUM_DECISIONS)

    def forward(self, s: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """As pdqn.Critic: ``x`` [..., 3, 2], or [..., P, 3, 2] for P passes over one ``s`` (the encoder
        and the state's share of the first layer computed once per state, as JoinedDense does)."""
        h, x = self.encoder(s), x.flatten(-2)
        first = self.mlp[0]
        if x.dim() == h.dim():
            return self.mlp(torch.cat([h, x], -1))
        width = h.shape[-1]
        z = (h @ first.weight[:, :width].T)[..., None, :] + x @ first.weight[:, width:].T + first.bias
        return self.mlp[1:](z)


class TorchPDQN:
    """P-DQN, or MP-DQN with ``multipass``; ``low``/``high`` [3, 2] are Table 1, ``obs_scale`` [24]."""

    def __init__(self, cfg, low, high, obs_scale, multipass: bool):
        self.cfg, self.multipass = cfg, multipass
        self.low = torch.tensor(np.array(low), dtype=torch.float32)
        self.high = torch.tensor(np.array(high), dtype=torch.float32)
        self.bound = torch.maximum(self.low.abs(), self.high.abs()).amax(0)
        self.obs_scale = torch.tensor(np.array(obs_scale), dtype=torch.float32)
        self.eye = torch.eye(NUM_DECISIONS)[:, :, None]  # [pass, k, 1]
        shape = (cfg.conv_features, cfg.hidden_size, cfg.hidden_layers)
        self.actor, self.critic = Actor(*shape), Critic(*shape)
        self.actor_target, self.critic_target = Actor(*shape), Critic(*shape)
        self._sync_targets()
        # optax.adam's defaults are torch's (b1 0.9, b2 0.999, eps 1e-8); foreach: the fastest eager Adam here
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), cfg.actor_lr, foreach=True)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), cfg.critic_lr, foreach=True)
        self._actor_params, self._critic_params = list(self.actor.parameters()), list(self.critic.parameters())
        self._actor_target_params = list(self.actor_target.parameters())
        self._critic_target_params = list(self.critic_target.parameters())

    def _sync_targets(self) -> None:
        self.actor_target.load_state_dict(self.actor.state_dict())
        self.critic_target.load_state_dict(self.critic.state_dict())
        for p in (*self.actor_target.parameters(), *self.critic_target.parameters()):
            p.requires_grad_(False)

    # -- as PDQN.parameters / q_values / target ---------------------------------
    def parameters(self, actor: Actor, obs: torch.Tensor) -> torch.Tensor:
        u = actor(obs / self.obs_scale)
        return self.low + 0.5 * (u + 1.0) * (self.high - self.low)

    def q_values(self, critic: Critic, obs: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        s, x = obs / self.obs_scale, x / self.bound
        if not self.multipass:
            return critic(s, x)
        x_passes = x[:, None] * self.eye  # [B, pass, k, 2]: pass k sees only x_k
        return critic(s, x_passes).diagonal(dim1=-2, dim2=-1)  # Q_k of pass k

    def q_taken(self, critic: Critic, obs: torch.Tensor, x: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        """As PDQN.q_taken: Q of the taken k only; for MP-DQN the one pass that sees x_k."""
        if not self.multipass:
            q = self.q_values(critic, obs, x)
        else:
            x_pass = (x / self.bound) * nn.functional.one_hot(k, NUM_DECISIONS).to(x.dtype)[..., None]
            q = critic(obs / self.obs_scale, x_pass[:, None])[:, 0]
        return q.gather(1, k[:, None])[:, 0]

    def update(self, batch: dict) -> tuple[float, float]:
        """One update on ``batch`` (tensors: obs [B, 24], k [B], params [B, 3, 2], reward, next_obs, terminated)."""
        cfg = self.cfg
        with torch.no_grad():  # Eq. 28 from the target networks
            x_next = self.parameters(self.actor_target, batch["next_obs"])
            q_next = self.q_values(self.critic_target, batch["next_obs"], x_next).amax(-1)
            y = batch["reward"] + cfg.gamma * (1.0 - batch["terminated"]) * q_next
        q = self.q_taken(self.critic, batch["obs"], batch["params"], batch["k"])
        critic_loss = (q - y).square().mean()  # Eq. 26
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        if cfg.max_grad_norm > 0:
            nn.utils.clip_grad_norm_(self._critic_params, cfg.max_grad_norm, foreach=True)
        self.critic_opt.step()
        # Eq. 27 through the updated critic, frozen: gradients reach the actor only
        for p in self._critic_params:
            p.requires_grad_(False)
        x = self.parameters(self.actor, batch["obs"])
        actor_loss = -self.q_values(self.critic, batch["obs"], x).sum(-1).mean()
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        for p in self._critic_params:
            p.requires_grad_(True)
        if cfg.max_grad_norm > 0:
            nn.utils.clip_grad_norm_(self._actor_params, cfg.max_grad_norm, foreach=True)
        self.actor_opt.step()
        with torch.no_grad():  # Polyak: target <- target + rate (online - target)
            torch._foreach_lerp_(self._critic_target_params, self._critic_params, cfg.critic_target_rate)
            torch._foreach_lerp_(self._actor_target_params, self._actor_params, cfg.actor_target_rate)
        return critic_loss.detach(), actor_loss.detach()

    # -- the JAX agent's networks, for the update-for-update comparison --------
    def _pairs(self, state):
        """(torch parameter, the same JAX array in torch's layout) over the four networks."""
        for net, tree in ((self.actor, state.actor), (self.critic, state.critic),
                          (self.actor_target, state.actor_target), (self.critic_target, state.critic_target)):
            p = tree["params"]
            conv = p["Encoder_0"]["conv"]
            yield net.encoder.conv.weight, np.asarray(conv["kernel"])[0].T
            yield net.encoder.conv.bias, np.asarray(conv["bias"])
            for i, lin in enumerate(m for m in net.mlp if isinstance(m, nn.Linear)):
                yield lin.weight, np.asarray(p[f"Dense_{i}"]["kernel"]).T
                yield lin.bias, np.asarray(p[f"Dense_{i}"]["bias"])

    def load_jax(self, state) -> None:
        """Copy the four networks of a JAX ``TrainState`` (Flax layout) into these modules."""
        with torch.no_grad():
            for param, value in self._pairs(state):
                param.copy_(torch.from_numpy(np.array(value)))

    def max_difference(self, state) -> float:
        """Largest |torch - JAX| over every parameter of the four networks."""
        return max(float(np.abs(param.detach().numpy() - value).max()) for param, value in self._pairs(state))


def as_torch(batch: dict) -> dict:
    """A replay minibatch (numpy, one batch: no leading K axis) as tensors, without copying."""
    out = {key: torch.from_numpy(value) for key, value in batch.items()}
    out["k"] = out["k"].long()
    return out
