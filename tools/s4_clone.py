"""Behaviour cloning of scenario 4's planned manoeuvres into the P-DQN networks, with DAgger relabelling.

    python tools/s4_clone.py demos   --episodes 300 --seed 7000 --out demos.npz
    python tools/s4_clone.py clone   --demos demos.npz [--relabels r.npz ...] --out clone.msgpack
    python tools/s4_clone.py relabel --policy clone.msgpack --episodes 60 --seed 7100 --out r.npz
    python tools/criteria.py clone.msgpack --scenario 4

An experiment (docs/research-log.md, session 12), not part of the presets: can the 24-value state carry the plans
of ``tools/s4_plan.py`` (all six criteria on the evaluation starts) into a policy? The plans are an oracle:
they know the traffic's future and, through it, when the episode ends (the leading vehicle reaching the end
of the section), which the state does not show.

- ``demos``: plans on perturbed training starts (other seeds than the evaluation's 1000), replayed through
  the simulation core, recorded per decision step as (s, k, (a_x, a_y)), with the step and the episode.
- ``clone``: from a start policy (default ``pretrained:s4``; since session 24 it observes the section's end
  too, so demonstrations of the 24 values need the earlier one,
  ``git show b8879da:src/hybridlane/pretrained/s4.msgpack``), the actor regresses on the demonstrated
  commands in its [-1, 1] output (a_y in every k's row, a_x in the demonstrated k's row), and the critic
  learns the demonstrated k by DQfD's large-margin loss (Hester et al. 2018):
  ``max_k [Q(s, k, x_k(s)) + l(k_E, k)] - Q(s, k_E, x_kE(s))``, l = ``--margin`` off k_E. ``--drop-last S``
  leaves out the demonstrations' a_y in their last S seconds (the plans ride the time-gap band's edges there).
  ``--fresh agent.hidden_size=256 ...`` fits new networks of the start's config so changed instead, and
  ``--decay`` lowers the learning rate to 0 along a cosine. ``--anchor`` also fits, at the relabelled states,
  the start's own k and a_x there, so that fitting a_y does not move the lateral control.
- ``relabel`` (DAgger, Ross et al. 2011): roll the policy out on training starts and label a_y at every
  ``--every``-th visited decision step with the first command of the programme solved from that state, along
  the policy's own lateral path. Tiers, kept in the file: 0 the plans' constraints (time-gap band ``--band``
  x tau), 1 and 2 the inverse-TTC cap x 1.5 and x 3, 3 the cap with no band and instead the soft term
  ``--soft`` x mean (d - d_s - tau v)^2 over the settled steps (the band is out of reach from there), 4 none.
  ``--track W`` adds that soft term to tiers 0-2 as well (labels that aim at tau, not at the band's edge), and
  ``--settled S`` makes the labels' settled window the last S seconds instead of criterion 5's 15, so that a
  policy that cannot see the episode's end learns to settle a little earlier; ``--settle-after S`` also
  holds the band from S seconds after the lane crossing on, a moment the state does show. ``--order
  0,3,1,2`` tries tier 3 before relaxing the cap (the inverse TTC before the band).
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import s4_plan  # noqa: E402  (tools/ is not a package)

from hybridlane.config import Config, preset  # noqa: E402
from hybridlane.experiments.criteria import SETTLED_S  # noqa: E402
from hybridlane.experiments.evaluate import episode_seeds  # noqa: E402
from hybridlane.experiments.record import record_batch  # noqa: E402

SCENARIO = s4_plan.SCENARIO
UNLABELLED = -1  # k of a relabelled row: a_y only
TIER_ORDER = (0, 1, 2, 3)  # relabel's tiers, in the order tried (the module's docstring)


class Recorder:
    """Wraps a batched controller and keeps what it saw and did: (obs [E, 24], k [E], (a_x, a_y) [E, 2]) per call."""

    def __init__(self, inner):
        self.inner, self.decision_steps, self.calls = inner, getattr(inner, "decision_steps", None), []

    def reset_batch(self, num_envs: int) -> None:
        self.inner.reset_batch(num_envs)

    def act_batch(self, obs, vehicles):
        k, a = self.inner.act_batch(obs, vehicles)
        self.calls.append((np.array(obs, np.float32), np.array(k), np.array(a, np.float64)))
        return k, a

    def per_episode(self, tables) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """The calls of each episode up to its end: the decision steps that its table records."""
        obs, k, a = (np.stack([c[i] for c in self.calls], 1) for i in range(3))
        out = []
        for j, table in enumerate(tables):
            steps = int(np.sum(~np.isnan(table["reward_total"])))
            out.append((obs[j, :steps], k[j, :steps], a[j, :steps]))
        return out


def traffic_arrays(table) -> tuple[np.ndarray, ...]:
    return tuple(table.pivot(name) for name in ("x", "y", "vx", "vy"))


def demonstrations(cfg: Config, episodes: int, seed: int, cap: float, jobs: int) -> dict[str, np.ndarray]:
    """Plan the perturbed starts of ``seed`` and record the plans' replay (starts with no plan are left out)."""
    from hybridlane.experiments.evaluate import evaluate, make_controller

    mobil = evaluate(make_controller("mobil-idm", SCENARIO, cfg), SCENARIO, episodes, seed, cfg, progress=False,
                     keep_tables=True)
    work = [(traffic_arrays(tb), cfg, cap) for tb in mobil.tables[1:]]
    with ProcessPoolExecutor(jobs) as pool:
        plans = list(pool.map(s4_plan.plan_episode, work, chunksize=2))
    kept = [i for i, p in enumerate(plans) if p is not None]
    seeds = episode_seeds(seed, episodes)[1:]
    recorder = Recorder(s4_plan.PlannedManoeuvre(cfg, [plans[i][4] for i in kept], [plans[i][3] for i in kept]))
    tables = record_batch(cfg, SCENARIO, recorder, [seeds[i] for i in kept], [True] * len(kept))
    rows = recorder.per_episode(tables)
    return {"obs": np.concatenate([r[0] for r in rows]), "k": np.concatenate([r[1] for r in rows]).astype(np.int32),
            "a": np.concatenate([r[2] for r in rows]).astype(np.float32),
            "step": np.concatenate([np.arange(len(r[1])) for r in rows]),
            "episode": np.concatenate([np.full(len(r[1]), kept[j]) for j, r in enumerate(rows)])}


@dataclass(frozen=True)
class Labeller:
    """How ``relabel`` labels a visited state (the module's docstring has the tiers)."""

    cap: float = 0.09  # 1/s, the programme's inverse-TTC cap (tier 0's)
    band: float = s4_plan.TIME_GAP_TOLERANCE - s4_plan.EDGE  # the time-gap band, +- this share of tau
    soft: float = 0.1  # per m^2, tier 3's time-gap tracking weight
    margins: tuple[float, float] = (0.0, 0.0)  # m, Eq. 30's delta_1 and delta_2 cases widened
    track: float = 0.0  # per m^2, the soft term in tiers 0-2 too (labels that aim at tau inside the band)
    settled_s: float = SETTLED_S  # s, the labels' settled window: the episode's last settled_s seconds ...
    settle_after: float | None = None  # s, ... and every step this long after the lane crossing (None: none)
    order: tuple[int, ...] = TIER_ORDER  # the tiers tried, in turn

    def settled_steps(self, t: np.ndarray, cross: int | None) -> np.ndarray:
        """The steps [n + 1] where the labels hold the band, for times ``t`` and the crossing's step."""
        settled = t >= t[-1] - self.settled_s
        if self.settle_after is not None and cross is not None:
            settled |= t >= t[cross] + self.settle_after
        return settled


def relabel_state(traffic, s0: int, cfg: Config, labeller: Labeller, warm: np.ndarray | None = None,
                  ) -> tuple[np.ndarray | None, int]:
    """The programme from physics step ``s0`` of an episode's ``traffic`` (X, Y, VX, VY [n + 1, N]; the ego's
    realised lateral path is kept): its commands from there and the tier that was feasible."""
    X, Y = traffic[0], traffic[1]
    lane_width, lab = cfg.road.lane_width, labeller
    t = np.arange(X.shape[0]) * cfg.dynamics.dt
    tail = tuple(arr[s0:] for arr in traffic)
    crossed = np.flatnonzero(X[:, 0] >= lane_width)
    cross = int(crossed[0]) if crossed.size else None
    settled = lab.settled_steps(t, cross)[s0:]
    passes_v2 = cross is not None and Y[cross, 0] > Y[cross, s4_plan.V2]
    crossing = cross - s0 if passes_v2 and cross > s0 else None
    gap_band = (1 - lab.band, 1 + lab.band)
    tiers = ((lab.cap, gap_band), (1.5 * lab.cap, gap_band), (3 * lab.cap, gap_band), (lab.cap, None))
    maps = s4_plan.horizon_maps(tail[0].shape[0] - 1, cfg)  # shared by the tiers
    for tier in lab.order:
        c, bnd = tiers[tier]
        a_mat, b_vec, hold = s4_plan.longitudinal_constraints(tail, tail[0][:, 0], tail[2][:, 0], settled, cfg, c,
                                                              band=bnd, passes_v2=passes_v2, crossing=crossing,
                                                              margins=lab.margins, maps=maps)
        weight, tracking = (lab.soft if bnd is None else lab.track), None
        if weight > 0:  # tau v - (d - d_s) on the settled steps, squared
            g_mat, g_vec = s4_plan.time_gap_rows(tail, maps, cfg, 1.0)
            tracking = (g_mat[settled], g_vec[settled], weight)
        start = warm if warm is not None and len(warm) == hold.shape[1] else None
        found = s4_plan.solve_longitudinal(a_mat, b_vec, hold, 0.0, cfg, warm=start, tracking=tracking)
        if found is not None:
            return found[1], tier
    return None, len(tiers)


def relabel_episode(args) -> list[tuple[int, float, int]]:
    """(decision step, a_y label, tier) at every ``every``-th decision step of one rolled-out episode."""
    traffic, cfg, labeller, every = args
    ds = cfg.dynamics.decision_steps
    steps = -(-(traffic[0].shape[0] - 1) // ds)
    labels, warm = [], None
    for i in range(0, steps, every):
        u, tier = relabel_state(traffic, i * ds, cfg, labeller, warm)
        if u is not None:
            labels.append((i, float(u[0]), tier))
            warm = u[every:] if len(u) > every else None
    return labels


def relabels(policy, cfg: Config, episodes: int, seed: int, labeller: Labeller, every: int, jobs: int
             ) -> dict[str, np.ndarray]:
    recorder = Recorder(policy)
    seeds = episode_seeds(seed, episodes)[1:]
    tables = record_batch(policy.config, SCENARIO, recorder, seeds, [True] * episodes)
    rows = recorder.per_episode(tables)
    work = [(traffic_arrays(tb), cfg, labeller, every) for tb in tables]
    with ProcessPoolExecutor(jobs) as pool:
        labelled = list(pool.map(relabel_episode, work))
    obs = [rows[j][0][i] for j, labels in enumerate(labelled) for i, _, _ in labels]
    return {"obs": np.array(obs, np.float32).reshape(-1, rows[0][0].shape[1]),
            "a_y": np.array([a for labels in labelled for _, a, _ in labels], np.float32),
            "tier": np.array([t for labels in labelled for _, _, t in labels], np.int32)}


def fresh_policy(start, overrides: list[str], seed: int):
    """A policy with ``start``'s config changed by ``overrides`` (``agent.hidden_size=256``, ...) and new
    networks drawn from ``seed``: a fit that need not keep the start's architecture."""
    import jax

    from hybridlane.agents.policy import Policy, build_agent
    from hybridlane.config import with_overrides

    cfg = with_overrides(start.config, overrides)
    agent = build_agent(cfg)
    networks = agent.init(jax.random.key(seed))
    return Policy(cfg, networks.actor, networks.critic, scenario=SCENARIO, agent=agent)


def clone(policy, demos: list[dict], relabelled: list[dict], steps: int, lr: float, margin: float,
          drop_last_s: float, keep_tiers: tuple[int, ...], seed: int, batch: int = 256, log=print,
          decay: bool = False, anchor: bool = False):
    """Fit ``policy``'s actor and critic to the demonstrations (and the relabelled a_y); returns the policy.
    ``decay``: the learning rate falls to 0 along a cosine over the steps (a finer fit at the end).
    ``anchor``: at the relabelled states, also fit ``policy``'s own k and a_x there (before the fit)."""
    import jax
    import jax.numpy as jnp
    import optax

    agent = policy.agent
    low, high = np.asarray(agent.low), np.asarray(agent.high)
    obs, k, u, mask = [], [], [], []
    for d in demos:
        n = len(d["k"])
        m = np.zeros((n, 3, 2), np.float32)
        m[:, :, 1] = 1.0  # a_y in every k's row: the longitudinal command does not depend on k
        m[np.arange(n), d["k"], 0] = 1.0  # a_x in the demonstrated k's row
        if drop_last_s > 0:
            length = {e: int(np.sum(d["episode"] == e)) for e in np.unique(d["episode"])}
            left = (np.array([length[e] for e in d["episode"]]) - d["step"]) * policy.config.dynamics.dt \
                * policy.config.dynamics.decision_steps
            m[left < drop_last_s, :, 1] = 0.0
        obs.append(d["obs"])
        k.append(d["k"])
        mask.append(m)
        u.append(2 * (d["a"][:, None, :] - low) / (high - low) - 1)
    for r in relabelled:
        keep = np.isin(r["tier"], keep_tiers)
        n = int(keep.sum())
        m = np.zeros((n, 3, 2), np.float32)
        m[:, :, 1] = 1.0
        a = np.zeros((n, 3, 2), np.float32)
        a[:, :, 1] = r["a_y"][keep, None]
        k_row = np.full(n, UNLABELLED, np.int32)
        if anchor:  # the start's own lane decision and a_x there: the fit of a_y leaves the lateral part alone
            k_row, own = policy.act_batch(r["obs"][keep])
            k_row = np.asarray(k_row, np.int32)
            m[np.arange(n), k_row, 0] = 1.0
            a[np.arange(n), k_row, 0] = own[:, 0]
        obs.append(r["obs"][keep])
        k.append(k_row)
        mask.append(m)
        u.append(2 * (a - low) / (high - low) - 1)
    obs, k, mask = np.concatenate(obs).astype(np.float32), np.concatenate(k), np.concatenate(mask)
    u = np.clip(np.concatenate(u), -0.995, 0.995).astype(np.float32)  # tanh's range, open
    tx = optax.adam(optax.cosine_decay_schedule(lr, steps) if decay else lr)
    params = (policy.actor_params, policy.critic_params)
    opt = tx.init(params)

    def loss_fn(params, b):
        actor, critic = params
        out = agent.actor_net.apply(actor, b["obs"] / agent.obs_scale)
        regression = jnp.sum(b["mask"] * (out - b["u"]) ** 2) / b["obs"].shape[0]
        q = agent.q_values(critic, b["obs"], jax.lax.stop_gradient(agent.to_ranges(out)))
        labelled = (b["k"] >= 0).astype(q.dtype)
        onehot = jax.nn.one_hot(jnp.maximum(b["k"], 0), 3)
        large_margin = jnp.max(q + margin * (1 - onehot), -1) - jnp.sum(q * onehot, -1)
        large_margin = jnp.sum(labelled * large_margin) / jnp.maximum(labelled.sum(), 1.0)
        return regression + large_margin, (regression, large_margin)

    @jax.jit
    def step(params, opt, b):
        (_, parts), g = jax.value_and_grad(loss_fn, has_aux=True)(params, b)
        update, opt = tx.update(g, opt, params)
        return optax.apply_updates(params, update), opt, parts

    rng = np.random.default_rng(seed)
    for i in range(steps):
        idx = rng.integers(0, len(k), batch)
        params, opt, parts = step(params, opt, {"obs": obs[idx], "k": k[idx], "u": u[idx], "mask": mask[idx]})
        if log and (i % 1000 == 0 or i == steps - 1):
            log(f"step {i}: regression {float(parts[0]):.4f}, large margin {float(parts[1]):.5f}")
    policy.actor_params, policy.critic_params = params
    return policy


def tier_order(text: str) -> tuple[int, ...]:
    """``--order``, ``--keep-tiers``: comma-separated tiers among TIER_ORDER's."""
    try:
        order = tuple(int(t) for t in text.split(","))
    except ValueError:
        order = ()
    if not order or not set(order) <= set(TIER_ORDER):
        raise argparse.ArgumentTypeError(f"tiers among {','.join(map(str, TIER_ORDER))}, comma-separated: {text!r}")
    return order


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demos", help="plan and record demonstrations")
    r = sub.add_parser("relabel", help="DAgger labels along a policy's rollouts")
    c = sub.add_parser("clone", help="fit a policy to demonstrations and labels")
    for p, episodes, seed in ((d, 300, 7000), (r, 60, 7100)):
        p.add_argument("--episodes", type=int, default=episodes, help=f"perturbed training starts (default {episodes})")
        p.add_argument("--seed", type=int, default=seed, help=f"seed of the starts (default {seed}; not 1000's)")
        p.add_argument("--cap", type=float, default=Labeller.cap,
                       help=f"the programme's inverse-TTC cap, 1/s (default {Labeller.cap:g})")
        p.add_argument("--jobs", type=int, default=2, help="processes (default 2)")
    r.add_argument("--policy", required=True, help="the policy rolled out (a clone)")
    r.add_argument("--band", type=float, default=Labeller.band,
                   help="tier 0-2's time-gap band, +- this share of tau (default the plans')")
    r.add_argument("--soft", type=float, default=Labeller.soft,
                   help=f"tier 3's time-gap tracking weight, per m^2 (default {Labeller.soft:g})")
    r.add_argument("--track", type=float, default=Labeller.track,
                   help="the soft term's weight in tiers 0-2 too, per m^2 (default 0: none)")
    r.add_argument("--settled", type=float, default=Labeller.settled_s,
                   help=f"the labels' settled window, s (default {SETTLED_S:g}, criterion 5's)")
    r.add_argument("--settle-after", type=float, default=None, metavar="S",
                   help="the labels also hold the band from S seconds after the lane crossing on (default: no)")
    r.add_argument("--order", type=tier_order, default=TIER_ORDER,
                   help="the tiers tried, in turn (default 0,1,2,3; 0,3,1,2 keeps the cap before the band)")
    r.add_argument("--every", type=int, default=2, help="label every N-th decision step (default 2)")
    r.add_argument("--margins", type=float, nargs=2, default=(0.0, 0.0), metavar=("D1", "D2"),
                   help="widen Eq. 30's delta_1 and delta_2 cases by these (m) in the labels (default 0 0)")
    c.add_argument("--demos", nargs="+", required=True, help="files from 'demos'")
    c.add_argument("--relabels", nargs="*", default=[], help="files from 'relabel'")
    c.add_argument("--start", default="pretrained:s4", help="the policy the fit starts from (default pretrained:s4)")
    c.add_argument("--steps", type=int, default=8000, help="Adam steps, batch 256 (default 8000)")
    c.add_argument("--lr", type=float, default=1e-3, help="learning rate (default 1e-3)")
    c.add_argument("--margin", type=float, default=0.05, help="the large-margin loss's margin (default 0.05)")
    c.add_argument("--drop-last", type=float, default=0.0, help="seconds at the demonstrations' end without a_y")
    c.add_argument("--keep-tiers", type=tier_order, default=TIER_ORDER, help="the relabels' tiers used (default 0,1,2,3)")
    c.add_argument("--seed", type=int, default=0, help="seed of the minibatches (and of --fresh networks; default 0)")
    c.add_argument("--fresh", nargs="*", default=None, metavar="SECTION.FIELD=VALUE",
                   help="start from new networks of the start's config with these changes (e.g. agent.hidden_size=256)")
    c.add_argument("--decay", action="store_true", help="cosine decay of the learning rate to 0")
    c.add_argument("--anchor", action="store_true",
                   help="at the relabelled states, fit the start's own k and a_x too (keeps its lateral control)")
    for p in (d, r, c):
        p.add_argument("--out", required=True, help="the file written (.npz; clone: a policy .msgpack)")
    args = parser.parse_args(argv)
    cfg = preset("default")
    t0 = time.time()
    if args.command == "demos":
        data = demonstrations(cfg, args.episodes, args.seed, args.cap, args.jobs)
        np.savez(args.out, **data)
        print(f"{args.out}: {len(data['k'])} decision steps of {len(np.unique(data['episode']))} planned starts "
              f"({args.episodes} tried), {time.time() - t0:.0f} s")
        return 0
    from hybridlane.agents.checkpoint import POLICY_FORMAT, write_msgpack
    from hybridlane.agents.policy import load_policy, policy_payload

    if args.command == "relabel":
        labeller = Labeller(cap=args.cap, band=args.band, soft=args.soft, margins=tuple(args.margins),
                            track=args.track, settled_s=args.settled, settle_after=args.settle_after,
                            order=args.order)
        data = relabels(load_policy(args.policy), cfg, args.episodes, args.seed, labeller, args.every, args.jobs)
        np.savez(args.out, **data)
        print(f"{args.out}: {len(data['a_y'])} labels, tiers {np.bincount(data['tier'], minlength=5).tolist()}, "
              f"{time.time() - t0:.0f} s")
        return 0
    from hybridlane.experiments import UsageError
    from hybridlane.sim.observation import observation_size

    start = load_policy(args.start)
    if args.fresh is not None:  # a bad override is a ConfigError: one line (hybridlane.cli.run_tool)
        start = fresh_policy(start, args.fresh, args.seed)
    demos, relabelled = [dict(np.load(f)) for f in args.demos], [dict(np.load(f)) for f in args.relabels]
    width = observation_size(start.config)
    for name, d in zip(args.demos + args.relabels, demos + relabelled):
        if d["obs"].shape[1] != width:
            raise UsageError(f"{name}: its states have {d['obs'].shape[1]} values, the start {args.start} observes "
                             f"{width} (pretrained:s4 observes the section's end since session 24; the earlier one: "
                             "git show b8879da:src/hybridlane/pretrained/s4.msgpack > s4-start.msgpack)")
    policy = clone(start, demos, relabelled, args.steps, args.lr, args.margin, args.drop_last,
                   args.keep_tiers, args.seed, decay=args.decay, anchor=args.anchor)
    networks = SimpleNamespace(actor=policy.actor_params, critic=policy.critic_params)  # what policy_payload reads
    write_msgpack(Path(args.out), POLICY_FORMAT, policy_payload(policy.config, networks, SCENARIO, 0))
    print(f"{args.out}: cloned from {args.start} in {time.time() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    from hybridlane.cli import run_tool

    sys.exit(run_tool(main, "s4_clone.py"))
