"""Speed of the P-DQN / MP-DQN agent: compiled updates/s at batch 128 on one core, and training steps/s.

    .venv/bin/python benchmarks/bench_agent.py                 # updates/s (K = 1, 8, 32 per call) + end to end
    .venv/bin/python benchmarks/bench_agent.py --quick         # shorter timings
    .venv/bin/python benchmarks/bench_agent.py --set agent.hidden_size=64

Update: one compiled call runs K updates (lax.scan) on minibatches sampled from a
filled replay buffer; updates/s counts the sampling and the host-to-device copy too.
PyTorch eager (``torch_pdqn.py``, if ``torch`` imports: the ``bench`` extra): the same
P-DQN and MP-DQN update, one minibatch per call from the same buffer, one thread; it is
first checked against the JAX update (same weights, same batches), then timed, and
the ratio JAX / torch is printed. Every timing is the best of ``--repeats`` windows,
taken in turn (JAX and torch interleaved), so a burst of load from other work hurts
neither side alone.
End to end: ``train`` on scenario 1 of the chosen preset for a few episodes,
steps/s = stored transitions / wall time (env + act + store + update).
Pins XLA and torch to one thread (``--threads`` to change) before either is imported.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import sys
import tempfile
import time


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="default")
    ap.add_argument("--set", action="append", default=[], metavar="a.b=v")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeats", type=int, default=0,
                    help="timed windows per measurement, the best kept (default 5; 3 with --quick)")
    ap.add_argument("--episodes", type=int, default=120, help="episodes of the end-to-end run")
    ap.add_argument("--skip-train", action="store_true")
    args = ap.parse_args()
    if args.threads == 1:
        from hybridlane.experiments.train import ONE_XLA_THREAD  # imports no JAX

        os.environ.setdefault("XLA_FLAGS", ONE_XLA_THREAD)
        os.environ.setdefault("OMP_NUM_THREADS", "1")

    import dataclasses

    import jax
    import numpy as np

    from hybridlane.agents.policy import build_agent
    from hybridlane.agents.replay import ReplayBuffer
    from hybridlane.config import preset, with_overrides

    base = with_overrides(preset(args.preset), args.set)
    window = 0.5 if args.quick else 1.0
    repeats = args.repeats or (3 if args.quick else 5)
    results: dict[str, float] = {}
    rng = np.random.default_rng(0)
    buf = ReplayBuffer(20_000)
    n = 20_000
    buf.add(obs=rng.normal(size=(n, 24)).astype(np.float32), k=rng.integers(0, 3, n),
            params=(0.1 * rng.normal(size=(n, 3, 2))).astype(np.float32), reward=rng.normal(size=n).astype(np.float32),
            next_obs=rng.normal(size=(n, 24)).astype(np.float32), terminated=(rng.random(n) < 0.05).astype(np.float32))
    batch_size = base.agent.batch_size
    runners = {}  # name -> (one timed window: updates/s)
    agents = {}
    for algo in ("pdqn", "mpdqn"):
        cfg = dataclasses.replace(base, agent=dataclasses.replace(base.agent, algo=algo))
        agent = agents[algo] = build_agent(cfg)
        for k in (1, 8, 32):
            cell = [agent.init(jax.random.key(0))]
            cell[0], _ = agent.update_many(cell[0], buf.sample(rng, batch_size, k))  # compile
            jax.block_until_ready(cell[0])
            runners[f"{algo}_updates_per_s_K{k}"] = functools.partial(_time_jax, agent, cell, buf, rng, k, window)

    torch_pdqn = _import_torch_pdqn(args.threads)
    if torch_pdqn is None:
        print("torch not importable (pip install -e '.[bench]'): no PyTorch eager comparison", flush=True)
    else:
        for algo, agent in agents.items():
            diff = _check_torch_against_jax(torch_pdqn, agent, buf, rng)
            results[f"torch_{algo}_max_param_diff"] = diff
            print(f"torch {algo} update vs JAX, same weights and batches, 5 updates: max |parameter difference| "
                  f"{diff:.1e}", flush=True)
            net = torch_pdqn.TorchPDQN(agent.cfg, agent.low, agent.high, agent.obs_scale, agent.multipass)
            runners[f"torch_{algo}_updates_per_s"] = functools.partial(_time_torch, torch_pdqn, net, buf, rng,
                                                                       batch_size, window)
    for run in runners.values():  # warm-up, untimed: torch's first calls allocate
        run()
    for _ in range(repeats):
        for name, run in runners.items():
            results[name] = max(results.get(name, 0.0), run())
    print(f"updates/s, batch {batch_size}, best of {repeats} x {window:g} s windows, {args.threads} thread(s):")
    for algo in ("pdqn", "mpdqn"):
        jax_rates = {k: results[f"{algo}_updates_per_s_K{k}"] for k in (1, 8, 32)}
        line = f"  {algo:6s} JAX " + "  ".join(f"K={k:<2d} {r:6.0f}" for k, r in jax_rates.items())
        torch_rate = results.get(f"torch_{algo}_updates_per_s")
        if torch_rate:
            ratios = "  ".join(f"K={k}: {r / torch_rate:.2f}x" for k, r in jax_rates.items())
            line += f"   torch eager {torch_rate:6.0f}   JAX / torch {ratios}"
            for k, r in jax_rates.items():
                results[f"{algo}_jax_over_torch_K{k}"] = r / torch_rate
        print(line, flush=True)

    if not args.skip_train:
        from hybridlane.experiments.train import train

        for algo in ("pdqn", "mpdqn"):
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                run = train(base, 1, algo, 0, os.path.join(tmp, "run"), episodes=args.episodes, progress=False)
                wall = time.perf_counter() - t0
                import csv

                with open(run / "scalars.csv") as fh:
                    rows = list(csv.DictReader(fh))
                steps = sum(int(r["length"]) for r in rows)
                results[f"{algo}_train_steps_per_s"] = steps / wall
                # Steady state: from the first round with updates to the end (no compile, no warm-up).
                first = next((r for r in rows if float(r["updates"]) > 0), rows[-1])
                d_steps = float(rows[-1]["transitions"]) - float(first["transitions"])
                d_wall = float(rows[-1]["wall_s"]) - float(first["wall_s"])
                steady = d_steps / d_wall if d_wall > 0 else float("nan")
                results[f"{algo}_train_steps_per_s_steady"] = steady
                print(f"{algo:6s} train scenario 1, {args.episodes} episodes: {steps} steps in {wall:.1f} s "
                      f"= {steps / wall:.0f} steps/s incl. compile and warm-up; {steady:.0f} steps/s while updating "
                      f"({cfg.agent.updates_per_transition:g} update per step)", flush=True)
    print(json.dumps({k: round(v, 1) if abs(v) >= 1 else float(f"{v:.2g}") for k, v in results.items()}))
    return 0


def _time_jax(agent, cell: list, buf, rng, k: int, seconds: float) -> float:
    """Updates/s of ``agent.update_many`` (K per call) over one window; ``cell`` holds the state."""
    import jax

    done, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        cell[0], _ = agent.update_many(cell[0], buf.sample(rng, agent.cfg.batch_size, k))
        done += k
    jax.block_until_ready(cell[0])
    return done / (time.perf_counter() - t0)


def _import_torch_pdqn(threads: int):
    """benchmarks/torch_pdqn.py with torch pinned to ``threads``, or None without torch."""
    try:
        import torch
    except ImportError:
        return None
    torch.set_num_threads(threads)
    torch.set_num_interop_threads(threads)
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import torch_pdqn

    return torch_pdqn


def _check_torch_against_jax(torch_pdqn, agent, buf, rng, updates: int = 5) -> float:
    """Both updates from the same weights on the same minibatches: the largest parameter difference after."""
    import jax

    state = agent.init(jax.random.key(1))
    net = torch_pdqn.TorchPDQN(agent.cfg, agent.low, agent.high, agent.obs_scale, agent.multipass)
    net.load_jax(state)
    for _ in range(updates):
        batch = buf.sample(rng, agent.cfg.batch_size, 1)
        state, _ = agent.update_many(state, batch)
        net.update(torch_pdqn.as_torch({key: value[0] for key, value in batch.items()}))
    return net.max_difference(state)


def _time_torch(torch_pdqn, net, buf, rng, batch_size: int, seconds: float) -> float:
    """Updates/s of the eager update over one window, sampling each minibatch from ``buf`` as JAX's does."""
    done, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        net.update(torch_pdqn.as_torch({key: value[0] for key, value in buf.sample(rng, batch_size, 1).items()}))
        done += 1
    return done / (time.perf_counter() - t0)


if __name__ == "__main__":
    sys.exit(main())
