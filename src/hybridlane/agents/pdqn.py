"""P-DQN (Sec. 2.4, 3, Algorithm 1) and MP-DQN (Bester et al. 2019) in one file, in JAX.

Read top to bottom: the networks, the losses (Eq. 26-28), one update and K updates
in one compiled call, then acting (Algorithm 1, lines 4-7). Equation numbers count
the paper's ``equation`` environments (DECISIONS.md): Eq. 24 is the hybrid Bellman
equation, Eq. 25 the same with the actor in place of sup_x, Eq. 26 the critic loss,
Eq. 27 the actor loss and Eq. 28 the learning target.

The hybrid action is ``(k, x_k)`` with ``k`` in {0 left, 1 keep, 2 right} and
``x_k = (a_x, a_y)`` inside k's range of Table 1. The actor ``x(s; omega)`` gives
the parameters of *every* k at once, shape [..., 3, 2]; the critic ``Q(s, ., x; theta)``
gives the three values Q(s, k, x) at once, shape [..., 3].

P-DQN feeds all six parameters to one critic pass, so Q_k depends on x_j for j != k
and the actor loss pushes x_j through Q_k: the "false gradients" MP-DQN removes.
MP-DQN runs the critic three times, pass k seeing only x_k (the others zeroed), and
keeps Q_k of pass k, so dQ_k / dx_j = 0 for j != k.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from hybridlane.config import AgentConfig

NUM_DECISIONS = 3  # k in {0, 1, 2} (Table 1)
PARAM_DIM = 2  # (a_x lateral, a_y longitudinal)
NUM_ROLES, ROLE_FEATURES, ROAD_FEATURES = 4, 5, 4  # S1 = 4 x 5, S2 = 4 (Eq. 1-2, 6)
OBS_DIM = NUM_ROLES * ROLE_FEATURES + ROAD_FEATURES  # 24; more with observation.ego_speed / section_end (obs_dim)


# ---------------------------------------------------------------------------
# Networks
# ---------------------------------------------------------------------------
class Encoder(nn.Module):
    """The paper's "additional convolutional layer" (Sec. 3), as DECISIONS.md reads it.

    A 1-D convolution of kernel size 1 over the four neighbours: one encoder, shared by
    V1..V4, maps each neighbour's five features (S1) to ``features`` channels; the result is
    joined with the road state S2 (and the extras, where observed). Fig. 3 is missing from
    the source, so this is our reading.
    """

    features: int

    @nn.compact
    def __call__(self, s: jax.Array) -> jax.Array:
        batch = s.shape[:-1]
        s1 = s[..., : NUM_ROLES * ROLE_FEATURES].reshape(batch + (NUM_ROLES, ROLE_FEATURES))
        h = nn.relu(nn.Conv(self.features, kernel_size=(1,), name="conv")(s1))  # [..., 4, F]
        rest = s[..., NUM_ROLES * ROLE_FEATURES:]  # S2, then the extras (speeds, dp_e) where observed
        return jnp.concatenate([h.reshape(batch + (NUM_ROLES * self.features,)), rest], -1)


class Actor(nn.Module):
    """x(s; omega): the parameters of every k, in [-1, 1] (squashed into Table 1 by `to_ranges`)."""

    features: int
    hidden: int
    layers: int

    @nn.compact
    def __call__(self, s: jax.Array) -> jax.Array:
        h = Encoder(self.features)(s)
        for _ in range(self.layers):
            h = nn.relu(nn.Dense(self.hidden)(h))
        u = nn.Dense(NUM_DECISIONS * PARAM_DIM)(h)
        return jnp.tanh(u).reshape(s.shape[:-1] + (NUM_DECISIONS, PARAM_DIM))


class JoinedDense(nn.Module):
    """The critic's first dense layer on [encoded state, parameters], as ``nn.Dense`` (same parameters).

    With passes (``x`` [..., P, 6], MP-DQN) the state's share ``h W_h`` is computed once and
    added to each pass's ``x W_x``, rather than running the layer on P copies of the state."""

    features: int

    @nn.compact
    def __call__(self, h: jax.Array, x: jax.Array) -> jax.Array:
        width = h.shape[-1]
        kernel = self.param("kernel", nn.initializers.lecun_normal(), (width + x.shape[-1], self.features))
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,))
        if x.ndim == h.ndim:
            return jnp.concatenate([h, x], -1) @ kernel + bias
        return (h @ kernel[:width])[..., None, :] + x @ kernel[width:] + bias


class Critic(nn.Module):
    """Q(s, k, x; theta) for k = 0, 1, 2, given the parameters of every k scaled to [-1, 1]."""

    features: int
    hidden: int
    layers: int

    @nn.compact
    def __call__(self, s: jax.Array, x: jax.Array) -> jax.Array:
        """``x`` [..., 3, 2]; or [..., P, 3, 2] for P passes over one ``s`` (MP-DQN), giving [..., P, 3].

        The passes differ only in the parameters, which join after the encoder: the encoder
        and the state's share of the first layer run once per state, not once per pass."""
        x = x.reshape(x.shape[:-2] + (NUM_DECISIONS * PARAM_DIM,))
        h = nn.relu(JoinedDense(self.hidden, name="Dense_0")(Encoder(self.features)(s), x))
        for i in range(1, self.layers):
            h = nn.relu(nn.Dense(self.hidden, name=f"Dense_{i}")(h))
        return nn.Dense(NUM_DECISIONS, name=f"Dense_{self.layers}")(h)


class Anchor(NamedTuple):
    """The networks a fine-tuning run is held near (``agent.anchor_weight``, ``anchor_k_weight``): its start."""

    actor: Any
    critic: Any


class TrainState(NamedTuple):
    """Everything an update changes: online and target networks, both optimiser states."""

    actor: Any
    critic: Any
    actor_target: Any
    critic_target: Any
    actor_opt: Any
    critic_opt: Any
    updates: jax.Array  # int32 scalar, updates made


class PDQN:
    """P-DQN, or MP-DQN when ``cfg.algo == "mpdqn"``, for parameter ranges ``low``/``high`` [3, 2].

    ``obs_scale`` [obs_dim] divides the observation inside every network (None = raw inputs); ``obs_dim``
    is 24, plus the ego's speeds (``observation.ego_speed``) and its distance to the section's end
    (``observation.section_end``) where observed.
    The methods are pure JAX functions of a ``TrainState``; ``act`` and ``update_many``
    are compiled once per input shape.
    """

    def __init__(self, cfg: AgentConfig, low: np.ndarray, high: np.ndarray, obs_scale: np.ndarray | None = None,
                 obs_dim: int = OBS_DIM):
        self.cfg = cfg
        self.obs_dim = obs_dim if obs_scale is None else len(obs_scale)
        self.multipass = cfg.algo == "mpdqn"
        self.low = jnp.asarray(low, jnp.float32)  # [3, 2]
        self.high = jnp.asarray(high, jnp.float32)
        self.bound = jnp.maximum(jnp.abs(self.low), jnp.abs(self.high)).max(axis=0)  # (a_x^b, a_y^b)
        ones = np.ones(self.obs_dim)
        self.obs_scale = jnp.asarray(ones if obs_scale is None else obs_scale, jnp.float32)
        self.actor_net = Actor(cfg.conv_features, cfg.hidden_size, cfg.hidden_layers)
        self.critic_net = Critic(cfg.conv_features, cfg.hidden_size, cfg.hidden_layers)

        def optimiser(lr: float) -> optax.GradientTransformation:
            clip = [optax.clip_by_global_norm(cfg.max_grad_norm)] if cfg.max_grad_norm > 0 else []
            return optax.chain(*clip, optax.adam(lr))

        self.actor_tx = optimiser(cfg.actor_lr)  # alpha (Algorithm 1, line 14)
        self.critic_tx = optimiser(cfg.critic_lr)  # beta
        self.init = jax.jit(self._init)  # eager Flax init dispatches op by op: seconds
        self.act = jax.jit(self._act)
        self.greedy = jax.jit(self._greedy)
        self.ensemble_greedy = jax.jit(self._ensemble_greedy)
        self.update_many = jax.jit(self._update_many, donate_argnums=0)

    # -- initialisation -------------------------------------------------------
    def _init(self, key: jax.Array) -> TrainState:
        k_actor, k_critic = jax.random.split(key)
        s = jnp.zeros((1, self.obs_dim), jnp.float32)
        actor = self.actor_net.init(k_actor, s)
        critic = self.critic_net.init(k_critic, s, jnp.zeros((1, NUM_DECISIONS, PARAM_DIM), jnp.float32))
        copy = lambda tree: jax.tree.map(jnp.copy, tree)  # targets start equal, in their own buffers
        return TrainState(actor, critic, copy(actor), copy(critic), self.actor_tx.init(actor),
                          self.critic_tx.init(critic), jnp.zeros((), jnp.int32))

    # -- the two networks as functions of (params, raw observation) -----------
    def parameters(self, actor_params, obs: jax.Array) -> jax.Array:
        """x_k(s; omega) for every k, inside k's range of Table 1: [..., 3, 2] in m/s^2."""
        return self.to_ranges(self.actor_net.apply(actor_params, obs / self.obs_scale))

    def to_ranges(self, u: jax.Array) -> jax.Array:
        """The actor's output u in [-1, 1] mapped onto each k's range of Table 1 (m/s^2)."""
        return self.low + 0.5 * (u + 1.0) * (self.high - self.low)

    def q_values(self, critic_params, obs: jax.Array, x: jax.Array) -> jax.Array:
        """Q(s, k, x_k; theta) for k = 0, 1, 2: [..., 3]. ``x`` [..., 3, 2] in m/s^2."""
        s = obs / self.obs_scale
        x = x / self.bound  # each parameter in [-1, 1] at the critic's input
        if not self.multipass:  # P-DQN: one pass, every Q_k sees all six parameters
            return self.critic_net.apply(critic_params, s, x)
        # MP-DQN: pass k sees only x_k (rows of the identity mask the others), keep Q_k of pass k.
        eye = jnp.eye(NUM_DECISIONS, dtype=x.dtype)
        x_passes = x[..., None, :, :] * eye[:, :, None]  # [..., pass, k, 2]
        q_passes = self.critic_net.apply(critic_params, s, x_passes)  # [..., pass, k]
        return jnp.diagonal(q_passes, axis1=-2, axis2=-1)

    def q_taken(self, critic_params, obs: jax.Array, x: jax.Array, k: jax.Array) -> jax.Array:
        """Q(s, k, x_k; theta) of the taken ``k`` [...] only: for MP-DQN the one pass that sees x_k."""
        if not self.multipass:
            q = self.q_values(critic_params, obs, x)
        else:  # the pass of k alone: the other passes' Q would be thrown away
            x_pass = (x / self.bound) * jax.nn.one_hot(k, NUM_DECISIONS, dtype=x.dtype)[..., :, None]
            q = self.critic_net.apply(critic_params, obs / self.obs_scale, x_pass[..., None, :, :])[..., 0, :]
        return jnp.take_along_axis(q, k[..., None], axis=-1)[..., 0]

    # -- losses ----------------------------------------------------------------
    def target(self, state: TrainState, batch: dict) -> jax.Array:
        """Eq. 28 with Algorithm 1's terminal case: y = r + gamma max_k' Q(s', k', x_k'(s')); y = r if terminal.

        Target networks give x(s') and Q (rate 1.0 makes them the online networks, Eq. 28 literally).
        A truncated transition (time limit, or end of section when that is a truncation) bootstraps.
        """
        x_next = self.parameters(state.actor_target, batch["next_obs"])
        q_next = self.q_values(state.critic_target, batch["next_obs"], x_next).max(axis=-1)
        return batch["reward"] + self.cfg.gamma * (1.0 - batch["terminated"]) * q_next

    def critic_loss(self, critic_params, state: TrainState, batch: dict, anchor: Anchor | None = None) -> jax.Array:
        """Eq. 26: L(theta) = (Q(s, k, x; theta) - y)^2, averaged over the batch.

        With an ``anchor`` and ``anchor_k_weight`` = mu > 0, DQfD's large-margin loss (Hester et al.
        2018) towards the anchor's greedy k_0(s) at the batch's states is added:
        mu x mean [max_k (Q(s, k, x_k(s)) + m [k != k_0]) - Q(s, k_0, x_k0(s))], x the actor's, m = anchor_k_margin.
        """
        y = jax.lax.stop_gradient(self.target(state, batch))
        q_taken = self.q_taken(critic_params, batch["obs"], batch["params"], batch["k"])  # [B]
        loss = jnp.mean((q_taken - y) ** 2)
        if anchor is not None and self.cfg.anchor_k_weight > 0:  # a Python branch: none compiles Eq. 26 alone
            obs = batch["obs"]
            k_0, _ = self._greedy(anchor.actor, anchor.critic, obs)
            q = self.q_values(critic_params, obs, jax.lax.stop_gradient(self.parameters(state.actor, obs)))
            off = 1.0 - jax.nn.one_hot(k_0, NUM_DECISIONS, dtype=q.dtype)
            margin = jnp.max(q + self.cfg.anchor_k_margin * off, axis=-1) - jnp.take_along_axis(q, k_0[:, None], -1)[:, 0]
            loss = loss + self.cfg.anchor_k_weight * jnp.mean(margin)
        return loss

    def actor_loss(self, actor_params, critic_params, batch: dict, anchor: Anchor | None = None) -> jax.Array:
        """Eq. 27: L(omega) = -sum_k Q(s, k, x_k(s; omega); theta), averaged over the batch.

        theta is held fixed (stop_gradient): this loss moves only the actor. With
        ``smoothness_temporal`` = lambda_T > 0, CAPS's temporal term (Mysore et al. 2021) is added:
        lambda_T ||u(s) - u(s')||^2 over the non-terminal transitions, u the actor's [-1, 1] output.
        With an ``anchor`` and ``anchor_weight`` = lambda_A > 0, TD3+BC's behaviour term (Fujimoto and Gu
        2021) towards the anchor's actor u_0 is added: lambda_A x mean ||u(s) - u_0(s)||^2 (every k's row).
        """
        obs = batch["obs"]
        u = self.actor_net.apply(actor_params, obs / self.obs_scale)  # [B, 3, 2] in [-1, 1]
        x = self.to_ranges(u)  # = self.parameters(actor_params, obs), u kept for the smoothness term
        q = self.q_values(jax.lax.stop_gradient(critic_params), obs, x)
        loss = -jnp.mean(jnp.sum(q, axis=-1))
        if self.cfg.smoothness_temporal > 0:  # a Python branch: lambda_T = 0 compiles Eq. 27 alone
            u_next = self.actor_net.apply(actor_params, batch["next_obs"] / self.obs_scale)
            step_change = jnp.sum((u - u_next) ** 2, axis=(-2, -1))  # [B]
            live = 1.0 - batch["terminated"]  # s' of a terminal transition is never acted in
            loss = loss + self.cfg.smoothness_temporal * jnp.sum(live * step_change) / jnp.maximum(jnp.sum(live), 1.0)
        if anchor is not None and self.cfg.anchor_weight > 0:
            u_0 = self.actor_net.apply(anchor.actor, obs / self.obs_scale)
            loss = loss + self.cfg.anchor_weight * jnp.mean(jnp.sum((u - u_0) ** 2, axis=(-2, -1)))
        if self.cfg.demonstration_weight > 0:  # a Python branch: lambda_D = 0 compiles Eq. 27 alone
            loss = loss + self.cfg.demonstration_weight * self.demonstration_loss(u, critic_params, batch)
        return loss

    def demonstration_loss(self, u: jax.Array, critic_params, batch: dict) -> jax.Array:
        """Nair et al. 2018's behaviour cloning with its Q-filter, on the batch's demonstrated rows (``demo``):
        mean over the rows where Q(s, k_D, x_D) > Q(s, k_D, x_kD(s)) of ||u_kD(s) - u_D||^2, with k_D and x_D
        the stored k and its parameters, u the actor's [-1, 1] output and u_D = x_D in that scale."""
        k, x_d = jnp.asarray(batch["k"]), jnp.asarray(batch["params"])
        taken = jax.nn.one_hot(k, NUM_DECISIONS, dtype=u.dtype)[:, :, None]  # [B, 3, 1]: the demonstrated k's row
        rows = jnp.sum(taken * u, axis=1)  # u_kD(s) [B, 2]
        u_d = jnp.sum(taken * (2.0 * (x_d - self.low) / (self.high - self.low) - 1.0), axis=1)  # to_ranges inverted
        critic = jax.lax.stop_gradient(critic_params)
        x_own = jnp.where(taken > 0, self.to_ranges(jax.lax.stop_gradient(u)), x_d)  # the actor's x_kD(s) in row k_D
        better = self.q_taken(critic, batch["obs"], x_d, k) > self.q_taken(critic, batch["obs"], x_own, k)
        weight = batch["demo"] * better
        return jnp.sum(weight * jnp.sum((rows - u_d) ** 2, axis=-1)) / jnp.maximum(jnp.sum(weight), 1.0)

    # -- one update (Algorithm 1, lines 10-14), then K of them in one call ----
    def update(self, state: TrainState, batch: dict, anchor: Anchor | None = None) -> tuple[TrainState, dict]:
        critic_loss, g_critic = jax.value_and_grad(self.critic_loss)(state.critic, state, batch, anchor)
        step, critic_opt = self.critic_tx.update(g_critic, state.critic_opt, state.critic)
        critic = optax.apply_updates(state.critic, step)
        # The actor climbs the updated critic (as Bester et al. 2019 do).
        actor_loss, g_actor = jax.value_and_grad(self.actor_loss)(state.actor, critic, batch, anchor)
        step, actor_opt = self.actor_tx.update(g_actor, state.actor_opt, state.actor)
        actor = optax.apply_updates(state.actor, step)
        if self.cfg.actor_delay > 0:  # the critic's warm-up: the actor and its moments wait (a Python branch)
            learns = state.updates >= self.cfg.actor_delay
            actor, actor_opt = jax.tree.map(lambda new, old: jnp.where(learns, new, old),
                                            (actor, actor_opt), (state.actor, state.actor_opt))
        critic_target = optax.incremental_update(critic, state.critic_target, self.cfg.critic_target_rate)
        actor_target = optax.incremental_update(actor, state.actor_target, self.cfg.actor_target_rate)
        new = TrainState(actor, critic, actor_target, critic_target, actor_opt, critic_opt, state.updates + 1)
        return new, {"critic_loss": critic_loss, "actor_loss": actor_loss}

    def _update_many(self, state: TrainState, batches: dict, anchor: Anchor | None = None) -> tuple[TrainState, dict]:
        """``update`` over the leading axis of ``batches`` ([K, B, ...]) in one lax.scan; mean losses."""
        state, metrics = jax.lax.scan(lambda st, batch: self.update(st, batch, anchor), state, batches)
        return state, jax.tree.map(jnp.mean, metrics)

    # -- acting (Algorithm 1, lines 4-7) --------------------------------------
    def _greedy(self, actor_params, critic_params, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        """k = argmax_k Q(s, k, x_k(s)) and x(s) for every k: ([...], [..., 3, 2])."""
        x = self.parameters(actor_params, obs)
        return jnp.argmax(self.q_values(critic_params, obs, x), axis=-1), x

    def _ensemble_greedy(self, actor_stack, critic_stack, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        """``_greedy`` of an ensemble of M policies, their networks stacked on a leading axis (``train.exam_ensemble``):
        k = argmax_k (1/M) sum_i Q_i(s, k, x_k^i(s)), each member's Q at its own parameters (the mean of Q,
        as Averaged-DQN's, Anschel et al. 2017), and x_k(s) = (1/M) sum_i x_k^i(s), inside each k's range as
        every member's is. One member is ``_greedy``."""
        x = jax.vmap(self.parameters, in_axes=(0, None))(actor_stack, obs)  # [M, ..., 3, 2]
        q = jax.vmap(self.q_values, in_axes=(0, None, 0))(critic_stack, obs, x)  # [M, ..., 3]
        return jnp.argmax(q.mean(axis=0), axis=-1), x.mean(axis=0)

    def _act(self, actor_params, critic_params, obs: jax.Array, key: jax.Array, epsilon: jax.Array,
             step: jax.Array | int = 0):
        """Epsilon-greedy (Algorithm 1, line 6): with probability epsilon a uniform k and parameters
        drawn uniformly from every k's range (the distribution varepsilon), else the greedy action.
        The draws use ``fold_in(key, step)`` (folded in here: in Python it costs ~1 ms a call).
        Returns k [E] and the parameters of every k [E, 3, 2] (the critic's input is all of them)."""
        k_greedy, x = self._greedy(actor_params, critic_params, obs)
        k_explore, k_k, k_x, k_noise = jax.random.split(jax.random.fold_in(key, step), 4)
        e = obs.shape[0]
        explore = jax.random.uniform(k_explore, (e,)) < epsilon
        if self.cfg.parameter_noise > 0:
            noise = self.cfg.parameter_noise * (self.high - self.low) * jax.random.normal(k_noise, x.shape)
            x = jnp.clip(x + noise, self.low, self.high)
        x_random = jax.random.uniform(k_x, x.shape, minval=self.low, maxval=self.high)
        k = jnp.where(explore, jax.random.randint(k_k, (e,), 0, NUM_DECISIONS), k_greedy)
        return k, jnp.where(explore[:, None, None], x_random, x)
