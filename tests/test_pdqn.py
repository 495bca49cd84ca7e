"""P-DQN / MP-DQN: the target (Eq. 28), the losses (Eq. 26-27), the ranges (Table 1), and learning."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hybridlane.agents import enable_compilation_cache
from hybridlane.agents.pdqn import PDQN
from hybridlane.agents.policy import build_agent
from hybridlane.config import AgentConfig, preset
from hybridlane.sim.actions import parameter_bounds

enable_compilation_cache()  # the compiled agent functions survive between test runs


@functools.lru_cache(maxsize=None)
def make(algo: str = "pdqn", **agent) -> PDQN:
    """One agent per algorithm for the whole module: its compiled functions are reused."""
    cfg = preset("default")
    if agent.get("demonstration_weight"):  # the cloning needs demonstrations to clone (a consistency rule)
        cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, baseline_share=0.5))
    cfg = dataclasses.replace(cfg, agent=dataclasses.replace(cfg.agent, algo=algo, **agent))
    return build_agent(cfg)


def random_batch(rng: np.random.Generator, n: int) -> dict:
    return {
        "obs": rng.normal(size=(n, 24)).astype(np.float32),
        "k": rng.integers(0, 3, n).astype(np.int32),
        "params": rng.uniform(-0.3, 0.3, size=(n, 3, 2)).astype(np.float32),
        "reward": rng.normal(size=n).astype(np.float32),
        "next_obs": rng.normal(size=(n, 24)).astype(np.float32),
        "terminated": (np.arange(n) % 2).astype(np.float32),
    }


@pytest.mark.parametrize("algo", ["pdqn", "mpdqn"])
def test_target_hand_built_batch(algo):
    """Eq. 28: y = r + gamma max_k' Q(s', k', x_k'(s')) for a non-terminal row, y = r for a terminal one."""
    agent = make(algo)
    gamma = agent.cfg.gamma
    state = agent.init(jax.random.key(0))
    rng = np.random.default_rng(1)
    batch = random_batch(rng, 2)
    batch["reward"] = np.array([0.5, -2.0], np.float32)
    batch["terminated"] = np.array([0.0, 1.0], np.float32)
    # The target networks, computed by hand: parameters of every k, then the best Q over k.
    x_next = jax.jit(agent.parameters)(state.actor_target, batch["next_obs"])
    q_next = np.asarray(jax.jit(agent.q_values)(state.critic_target, batch["next_obs"], x_next))
    y = np.asarray(jax.jit(agent.target)(state, batch))
    np.testing.assert_allclose(y[0], 0.5 + gamma * q_next[0].max(), rtol=1e-6)
    np.testing.assert_allclose(y[1], -2.0, rtol=1e-6)  # terminated: no bootstrap
    # A truncated row is stored with terminated = 0 and so bootstraps.
    assert abs(y[0] - 0.5) > 1e-6


def test_target_uses_target_networks():
    agent = make("pdqn")
    state = agent.init(jax.random.key(0))
    batch = random_batch(np.random.default_rng(2), 4)
    batch["terminated"][:] = 0.0
    moved = jax.tree.map(lambda p: p + 0.5, state.critic)
    target = jax.jit(agent.target)
    y_before = np.asarray(target(state, batch))
    y_online_moved = np.asarray(target(state._replace(critic=moved), batch))
    y_target_moved = np.asarray(target(state._replace(critic_target=moved), batch))
    np.testing.assert_allclose(y_before, y_online_moved)  # the online critic does not enter y
    assert not np.allclose(y_before, y_target_moved)


@pytest.mark.parametrize("algo", ["pdqn", "mpdqn"])
def test_actor_parameters_inside_each_range(algo):
    """x_k(s) lies in k's range of Table 1 for any input, even extreme ones, and so do explored actions."""
    agent = make(algo)
    state = agent.init(jax.random.key(3))
    # Large weights saturate the tanh: the squashing must still hold the bounds.
    state = state._replace(actor=jax.tree.map(lambda p: 50.0 * p, state.actor))
    low, high = parameter_bounds(preset("default").dynamics)
    obs = np.random.default_rng(4).normal(scale=100.0, size=(512, 24)).astype(np.float32)
    x = np.asarray(jax.jit(agent.parameters)(state.actor, obs))
    assert x.shape == (512, 3, 2)
    assert np.all(x >= low - 1e-6) and np.all(x <= high + 1e-6)
    assert np.all(x[:, 0, 0] < 0) and np.all(x[:, 2, 0] > 0)  # left moves left, right moves right
    for eps in (0.0, 1.0):
        k, xa = agent.act(state.actor, state.critic, obs, jax.random.key(5), np.float32(eps))
        xa = np.asarray(xa)
        assert np.all(xa >= low - 1e-6) and np.all(xa <= high + 1e-6)
        assert set(np.unique(np.asarray(k))) <= {0, 1, 2}


def test_exploration_is_uniform_over_k_and_parameters():
    agent = make("pdqn")
    state = agent.init(jax.random.key(0))
    obs = np.zeros((4000, 24), np.float32)
    k, x = agent.act(state.actor, state.critic, obs, jax.random.key(1), np.float32(1.0))
    counts = np.bincount(np.asarray(k), minlength=3) / 4000
    np.testing.assert_allclose(counts, 1 / 3, atol=0.03)
    a_y = np.asarray(x)[:, 1, 1]
    assert a_y.min() < -2.8 and a_y.max() > 2.8 and abs(a_y.mean()) < 0.15  # uniform over [-3, 3]
    k0, _ = agent.act(state.actor, state.critic, obs[:10], jax.random.key(1), np.float32(0.0))
    kg, _ = agent.greedy(state.actor, state.critic, obs[:10])
    np.testing.assert_array_equal(np.asarray(k0), np.asarray(kg))  # epsilon 0 is greedy


@pytest.mark.parametrize("algo", ["pdqn", "mpdqn"])
def test_actor_loss_gradient_only_into_actor(algo):
    agent = make(algo)
    state = agent.init(jax.random.key(6))
    one = random_batch(np.random.default_rng(7), 32)
    g_actor, g_critic = jax.jit(jax.grad(agent.actor_loss, argnums=(0, 1)))(state.actor, state.critic, one)
    assert all(float(jnp.abs(g).max()) == 0.0 for g in jax.tree.leaves(g_critic))
    assert any(float(jnp.abs(g).max()) > 0.0 for g in jax.tree.leaves(g_actor))
    # And in a whole update the critic moves by its own loss only: same critic with or without the actor step.
    batch = jax.tree.map(lambda v: v[None], random_batch(np.random.default_rng(8), 16))
    import optax

    @jax.jit
    def critic_only(state, one):
        g = jax.grad(agent.critic_loss)(state.critic, state, one)
        step, _ = agent.critic_tx.update(g, state.critic_opt, state.critic)
        return optax.apply_updates(state.critic, step)

    expected = critic_only(state, jax.tree.map(lambda v: v[0], batch))
    new, _ = agent.update_many(jax.tree.map(jnp.copy, state), batch)
    for a, b in zip(jax.tree.leaves(new.critic), jax.tree.leaves(expected)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("algo", ["pdqn", "mpdqn"])
def test_temporal_smoothness_adds_lambda_times_the_mean_step_change(algo):
    """CAPS's temporal term: lambda_T times the mean of ||u(s) - u(s')||^2 over the non-terminal rows only."""
    lam = 0.5
    agent, plain = make(algo, smoothness_temporal=lam), make(algo)
    state = agent.init(jax.random.key(20))
    batch = random_batch(np.random.default_rng(21), 8)  # rows 1, 3, 5, 7 terminal
    # By hand: u in [-1, 1] from the parameters in m/s^2 (the inverse of the squash into Table 1).
    to_unit = lambda x: 2.0 * (np.asarray(x) - np.asarray(agent.low)) / np.asarray(agent.high - agent.low) - 1.0
    u = to_unit(jax.jit(agent.parameters)(state.actor, batch["obs"]))
    u_next = to_unit(jax.jit(agent.parameters)(state.actor, batch["next_obs"]))
    change = ((u - u_next) ** 2).sum(axis=(1, 2))
    expected = float(jax.jit(plain.actor_loss)(state.actor, state.critic, batch)) + lam * change[::2].mean()
    got = float(jax.jit(agent.actor_loss)(state.actor, state.critic, batch))
    np.testing.assert_allclose(got, expected, rtol=1e-5)
    # s' = s costs nothing; the term's gradient still goes into the actor alone.
    same = dict(batch, next_obs=batch["obs"])
    np.testing.assert_allclose(float(jax.jit(agent.actor_loss)(state.actor, state.critic, same)),
                               float(jax.jit(plain.actor_loss)(state.actor, state.critic, same)), rtol=1e-6)
    g_critic = jax.jit(jax.grad(agent.actor_loss, argnums=1))(state.actor, state.critic, batch)
    assert all(float(jnp.abs(g).max()) == 0.0 for g in jax.tree.leaves(g_critic))


def test_temporal_smoothness_makes_the_actor_change_less_between_steps():
    """Trained on the same batches, an actor with lambda_T > 0 ends with smaller ||u(s) - u(s')|| than without."""
    def trained(lam: float):
        agent = make("mpdqn", smoothness_temporal=lam)
        state = agent.init(jax.random.key(30))
        rng = np.random.default_rng(31)
        batch = random_batch(rng, 64)
        batch["next_obs"] = batch["obs"] + 0.5 * rng.normal(size=(64, 24)).astype(np.float32)
        batch["terminated"] = np.zeros(64, np.float32)
        stacked = jax.tree.map(lambda v: np.stack([v] * 50), batch)
        for _ in range(4):
            state, _ = agent.update_many(state, stacked)
        x = np.asarray(jax.jit(agent.parameters)(state.actor, batch["obs"]))
        x_next = np.asarray(jax.jit(agent.parameters)(state.actor, batch["next_obs"]))
        return np.abs(x - x_next).mean()

    smooth, free = trained(10.0), trained(0.0)
    assert smooth < 0.5 * free, (smooth, free)


@pytest.mark.parametrize("algo,coupled", [("pdqn", True), ("mpdqn", False)])
def test_multipass_removes_cross_parameter_dependence(algo, coupled):
    """dQ_k / dx_j for j != k: zero for MP-DQN, non-zero for P-DQN."""
    agent = make(algo)
    state = agent.init(jax.random.key(9))
    obs = np.random.default_rng(10).normal(size=(24,)).astype(np.float32)
    x = jnp.asarray(np.random.default_rng(11).uniform(-0.3, 0.3, size=(3, 2)), jnp.float32)
    jac = np.asarray(jax.jit(jax.jacobian(lambda xx: agent.q_values(state.critic, obs, xx)))(x))  # [k, j, 2]
    off = np.abs(jac[~np.eye(3, dtype=bool)])
    diag = np.abs(jac[np.eye(3, dtype=bool)])
    assert diag.max() > 0
    if coupled:
        assert off.max() > 1e-6
    else:
        assert off.max() == 0.0


@pytest.mark.parametrize("algo", ["pdqn", "mpdqn"])
def test_q_taken_is_q_values_at_the_taken_k(algo):
    """The critic loss's Q of the taken k (MP-DQN: that one pass) equals Q of the three passes at k."""
    agent = make(algo)
    state = agent.init(jax.random.key(14))
    rng = np.random.default_rng(15)
    obs = jnp.asarray(rng.normal(size=(64, 24)) * 5, jnp.float32)
    x = jnp.asarray(rng.uniform(-0.3, 0.3, size=(64, 3, 2)), jnp.float32)
    k = jnp.asarray(rng.integers(0, 3, size=64), jnp.int32)
    all_k = np.asarray(agent.q_values(state.critic, obs, x))[np.arange(64), np.asarray(k)]
    np.testing.assert_allclose(np.asarray(agent.q_taken(state.critic, obs, x, k)), all_k, rtol=1e-5, atol=1e-5)


def test_multipass_critic_equals_one_full_pass_per_k():
    """MP-DQN's shared encoder and split first layer (JoinedDense) give what P-DQN's critic gives
    on each pass's masked parameters, three separate full passes."""
    agent = make("mpdqn")
    state = agent.init(jax.random.key(16))
    rng = np.random.default_rng(17)
    state = state._replace(critic=jax.tree.map(  # nonzero biases too (they start at 0)
        lambda p: p + 0.1 * jnp.asarray(rng.normal(size=p.shape), p.dtype), state.critic))
    obs = jnp.asarray(rng.normal(size=(32, 24)) * 5, jnp.float32)
    x = jnp.asarray(rng.uniform(-0.3, 0.3, size=(32, 3, 2)), jnp.float32)
    q = np.asarray(agent.q_values(state.critic, obs, x))
    s, scaled = obs / agent.obs_scale, x / agent.bound
    for k in range(3):
        masked = scaled * (jnp.arange(3) == k)[:, None]  # pass k: only x_k
        full = np.asarray(agent.critic_net.apply(state.critic, s, masked))[:, k]
        np.testing.assert_allclose(q[:, k], full, rtol=1e-5, atol=1e-5)


def test_update_many_equals_sequential_updates():
    agent = make("mpdqn")
    state = agent.init(jax.random.key(12))
    rng = np.random.default_rng(13)
    batches = [random_batch(rng, 16) for _ in range(3)]
    seq = state
    for b in batches:  # K = 1 calls of the compiled update, one after another
        seq, _ = agent.update_many(seq, jax.tree.map(lambda v: v[None], b))
    stacked = jax.tree.map(lambda *v: np.stack(v), *batches)
    fresh = agent.init(jax.random.key(12))
    many, metrics = agent.update_many(fresh, stacked)
    assert int(many.updates) == 3
    for a, b in zip(jax.tree.leaves(many.critic), jax.tree.leaves(seq.critic)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    assert np.isfinite(float(metrics["critic_loss"]))


# ---------------------------------------------------------------------------
# A short learning test: a hybrid-action contextual bandit (one-step episodes).
# ---------------------------------------------------------------------------
class HybridBandit:
    """Reward depends on k and on that k's parameter a_y: the best k and the best a_y both depend on s.

    s[0] = c in [-1, 1]. k = 1 pays 0.5 - (a_y - 2c)^2 (a_y in m/s^2), k = 0 pays c - 0.25 a_y^2 / 9,
    k = 2 pays -c - 0.25 a_y^2 / 9. The best policy earns about 0.5 + 0.5 E|c|... (k=1 when |c| < 0.5).
    """

    def __init__(self, seed: int):
        self.rng = np.random.default_rng(seed)

    def observe(self, n: int) -> np.ndarray:
        obs = np.zeros((n, 24), np.float32)
        obs[:, 0] = self.rng.uniform(-1, 1, n)
        return obs

    @staticmethod
    def reward(obs: np.ndarray, k: np.ndarray, a_y: np.ndarray) -> np.ndarray:
        c = obs[:, 0]
        return np.select([k == 1, k == 0], [0.5 - (a_y - 2 * c) ** 2, c - 0.25 * a_y**2 / 9], -c - 0.25 * a_y**2 / 9)


def test_learns_hybrid_bandit_better_than_random():
    from hybridlane.agents.replay import ReplayBuffer

    cfg = AgentConfig(actor_lr=1e-3, critic_lr=1e-3, gamma=0.0, batch_size=64, hidden_size=32, conv_features=4)
    low, high = parameter_bounds(preset("paper").dynamics)
    agent = PDQN(cfg, low, high)
    state = agent.init(jax.random.key(0))
    env, buf = HybridBandit(0), ReplayBuffer(20_000)
    rng = np.random.default_rng(0)
    for step in range(120):
        obs = env.observe(16)
        k, x = agent.act(state.actor, state.critic, obs, jax.random.key(step), np.float32(0.3))
        k, x = np.asarray(k), np.asarray(x)
        r = HybridBandit.reward(obs, k, x[np.arange(16), k, 1])
        buf.add(obs=obs, k=k, params=x, reward=r.astype(np.float32), next_obs=obs, terminated=np.ones(16, np.float32))
        state, _ = agent.update_many(state, buf.sample(rng, 64, 8))
    test = HybridBandit(99).observe(2000)
    k, x = agent.greedy(state.actor, state.critic, test)
    k, x = np.asarray(k), np.asarray(x)
    learned = HybridBandit.reward(test, k, x[np.arange(2000), k, 1]).mean()
    rk = rng.integers(0, 3, 2000)
    random = HybridBandit.reward(test, rk, rng.uniform(-3, 3, 2000)).mean()
    best = np.maximum(0.5, np.abs(test[:, 0])).mean()
    assert learned > random + 0.5 * (best - random), (learned, random, best)


def test_actor_delay_trains_the_critic_alone_for_its_updates():
    agent = make("mpdqn", actor_delay=3)
    rng = np.random.default_rng(7)
    state = agent.init(jax.random.PRNGKey(0))
    start = jax.tree.map(np.array, (state.actor, state.critic))
    for i in range(4):
        state, _ = agent.update(state, random_batch(rng, 32))
        actor_moved = any(not np.array_equal(a, b) for a, b in zip(jax.tree.leaves(start[0]), jax.tree.leaves(state.actor)))
        critic_moved = any(not np.array_equal(a, b) for a, b in zip(jax.tree.leaves(start[1]), jax.tree.leaves(state.critic)))
        assert critic_moved
        assert actor_moved == (i >= 3), f"update {i + 1}"  # updates 1-3 are the critic's alone
    # the actor's first step after the delay is Adam's first step: its moments waited too
    counts = [leaf for leaf in jax.tree.leaves(state.actor_opt) if np.ndim(leaf) == 0]
    assert [int(c) for c in counts] == [1]


def test_anchor_adds_td3_bc_and_dqfd_terms_to_the_losses():
    """lambda_A mean ||u - u_0||^2 on the actor loss, mu x DQfD's margin towards k_0 on the critic loss."""
    from hybridlane.agents.pdqn import Anchor

    lam, mu, m = 2.5, 0.7, 0.05
    agent, plain = make("mpdqn", anchor_weight=lam, anchor_k_weight=mu, anchor_k_margin=m), make("mpdqn")
    state = agent.init(jax.random.PRNGKey(1))
    start = agent.init(jax.random.PRNGKey(2))  # the anchor: other networks
    anchor = Anchor(start.actor, start.critic)
    batch = random_batch(np.random.default_rng(3), 64)
    obs = batch["obs"]
    u = np.asarray(agent.actor_net.apply(state.actor, obs / agent.obs_scale))
    u_0 = np.asarray(agent.actor_net.apply(start.actor, obs / agent.obs_scale))
    got = agent.actor_loss(state.actor, state.critic, batch, anchor) - plain.actor_loss(state.actor, state.critic, batch)
    assert float(got) == pytest.approx(lam * np.mean(np.sum((u - u_0) ** 2, axis=(1, 2))), rel=1e-4)
    k_0 = np.asarray(agent.greedy(start.actor, start.critic, obs)[0])
    q = np.asarray(agent.q_values(state.critic, obs, agent.parameters(state.actor, obs)))
    off = np.ones_like(q)
    off[np.arange(len(k_0)), k_0] = 0.0
    margin = np.max(q + m * off, axis=1) - q[np.arange(len(k_0)), k_0]
    got = agent.critic_loss(state.critic, state, batch, anchor) - plain.critic_loss(state.critic, state, batch)
    assert float(got) == pytest.approx(mu * margin.mean(), rel=1e-4)
    assert agent.actor_loss(state.actor, state.critic, batch, Anchor(state.actor, state.critic)) == pytest.approx(
        float(plain.actor_loss(state.actor, state.critic, batch)))  # held at itself: no behaviour cost


def test_anchor_holds_the_actor_near_its_start():
    from hybridlane.agents.pdqn import Anchor

    rng = np.random.default_rng(4)
    batches = [random_batch(rng, 64) for _ in range(60)]
    drift = {}
    for lam in (0.0, 50.0):
        agent = make("mpdqn", anchor_weight=lam, actor_lr=1e-3, critic_lr=1e-3)
        state = agent.init(jax.random.PRNGKey(5))
        anchor = Anchor(jax.tree.map(jnp.copy, state.actor), jax.tree.map(jnp.copy, state.critic))
        for batch in batches:
            state, _ = agent.update(state, batch, anchor)
        obs = batches[0]["obs"]
        moved = agent.actor_net.apply(state.actor, obs / agent.obs_scale) - agent.actor_net.apply(anchor.actor, obs / agent.obs_scale)
        drift[lam] = float(jnp.mean(moved ** 2))
    assert drift[50.0] < 0.25 * drift[0.0]


@pytest.mark.parametrize("algo", ["pdqn", "mpdqn"])
def test_demonstration_term_clones_the_demonstrated_rows_the_critic_rates_higher(algo):
    """lambda_D x Nair et al.'s Q-filtered behaviour cloning: over the rows marked ``demo`` where
    Q(s, k_D, x_D) > Q(s, k_D, x_kD(s)), the mean ||u_kD(s) - u_D||^2, u_D = x_D mapped into [-1, 1]."""
    lam = 3.0
    agent, plain = make(algo, demonstration_weight=lam), make(algo)
    state = agent.init(jax.random.PRNGKey(6))
    rng = np.random.default_rng(7)
    batch = random_batch(rng, 64)
    low, high = np.asarray(agent.low), np.asarray(agent.high)
    batch["params"] = rng.uniform(low, high, size=(64, 3, 2)).astype(np.float32)  # within each k's range
    batch["demo"] = (np.arange(64) < 40).astype(np.float32)
    obs, k, x_d = batch["obs"], batch["k"], batch["params"]
    u = np.asarray(agent.actor_net.apply(state.actor, obs / agent.obs_scale))
    rows = np.arange(64)
    x_own = x_d.copy()
    x_own[rows, k] = np.asarray(agent.to_ranges(u))[rows, k]
    better = np.asarray(agent.q_taken(state.critic, obs, x_d, k)) > np.asarray(agent.q_taken(state.critic, obs, x_own, k))
    mask = batch["demo"] * better
    assert 0 < mask.sum() < 40  # the filter keeps some demonstrated rows and drops others
    u_d = 2.0 * (x_d[rows, k] - low[k]) / (high[k] - low[k]) - 1.0
    expected = np.sum(mask * np.sum((u[rows, k] - u_d) ** 2, axis=1)) / mask.sum()
    got = agent.actor_loss(state.actor, state.critic, batch) - plain.actor_loss(state.actor, state.critic, batch)
    assert float(got) == pytest.approx(lam * expected, rel=1e-4)
    # no demonstrated rows, or demonstrations equal to the actor's own commands: nothing to clone
    assert float(agent.demonstration_loss(u, state.critic, {**batch, "demo": np.zeros(64, np.float32)})) == 0.0
    assert float(agent.demonstration_loss(u, state.critic, {**batch, "params": x_own})) == 0.0


def test_demonstration_term_moves_the_actor_towards_the_demonstrations():
    """With the critic at rest (learning rate 0), only Eq. 27 and the cloning move the actor: lambda_D > 0
    brings the demonstrated k's command nearer the demonstrations than Eq. 27 alone does."""
    rng = np.random.default_rng(8)
    batch = random_batch(rng, 64)
    batch["k"] = np.full(64, 2, np.int32)
    batch["params"] = np.tile(np.array([[-0.2, -2.0], [0.0, 0.5], [0.2, 2.5]], np.float32), (64, 1, 1))
    batch["demo"] = np.ones(64, np.float32)
    err = {}
    for lam in (0.0, 10.0):
        agent = make("mpdqn", demonstration_weight=lam, actor_lr=1e-3, critic_lr=0.0) if lam else make(
            "mpdqn", actor_lr=1e-3, critic_lr=0.0)
        state = agent.init(jax.random.PRNGKey(9))
        for _ in range(100):
            b = batch if lam else {key: v for key, v in batch.items() if key != "demo"}
            state, _ = agent.update(state, b)
        x = np.asarray(agent.parameters(state.actor, batch["obs"]))[:, 2]
        err[lam] = float(np.mean((x - batch["params"][:, 2]) ** 2))
    assert err[10.0] < 0.5 * err[0.0]


@pytest.mark.parametrize("algo", ["pdqn", "mpdqn"])
def test_ensemble_greedy_acts_on_the_members_mean_q_and_mean_parameters(algo):
    """train.exam_ensemble: k = argmax_k (1/M) sum_i Q_i(s, k, x_k^i(s)) and x = (1/M) sum_i x^i(s), each
    member's Q at its own parameters; one member is the greedy policy itself."""
    agent = make(algo)
    members = [agent.init(jax.random.key(seed)) for seed in (0, 1, 2)]
    obs = jnp.asarray(np.random.default_rng(3).normal(size=(64, 24)).astype(np.float32))
    stack = lambda trees: jax.tree.map(lambda *a: jnp.stack(a), *trees)  # noqa: E731
    k, x = agent.ensemble_greedy(stack([m.actor for m in members]), stack([m.critic for m in members]), obs)
    xs = [np.asarray(agent.parameters(m.actor, obs)) for m in members]
    qs = [np.asarray(agent.q_values(m.critic, obs, xi)) for m, xi in zip(members, xs)]
    np.testing.assert_allclose(np.asarray(x), np.mean(xs, axis=0), rtol=0, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(k), np.argmax(np.mean(qs, axis=0), axis=1))
    assert not np.array_equal(np.asarray(k), np.argmax(qs[0], axis=1))  # the others' Q change some decisions
    low, high = np.asarray(agent.low), np.asarray(agent.high)
    assert np.all((np.asarray(x) >= low - 1e-6) & (np.asarray(x) <= high + 1e-6))
    k1, x1 = agent.ensemble_greedy(stack([members[0].actor]), stack([members[0].critic]), obs)
    k0, x0 = agent.greedy(members[0].actor, members[0].critic, obs)
    np.testing.assert_array_equal(np.asarray(k1), np.asarray(k0))
    np.testing.assert_allclose(np.asarray(x1), np.asarray(x0), rtol=0, atol=1e-7)
