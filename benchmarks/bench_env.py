"""Speed of the environment: single env, native vector env, and highway-env side by side.

    .venv/bin/python benchmarks/bench_env.py                 # about a minute in all
    .venv/bin/python benchmarks/bench_env.py --seconds 1 --sizes 1 64
    .venv/bin/python benchmarks/bench_env.py --backends numba   # the compiled kernel only
    .venv/bin/python benchmarks/bench_env.py --profile 5000 --presets paper   # where the time goes
    .venv/bin/python benchmarks/bench_env.py --cpu-time      # per second of CPU time, on a loaded machine
    .venv/bin/python benchmarks/bench_env.py --set observation.ego_speed=true   # any config field, both presets

What it measures (scenario 2, random actions, episode resets included), with each
simulation backend (``--backends``): ``numba``, the compiled kernel of sim/fused.py (what
``backend="auto"`` picks), and ``numpy``, the reference NumPy kernels (bit-identical results):

- the single env made through ``gymnasium.make`` (so with Gymnasium's wrappers),
  with both presets: ``paper`` holds an action for 1 physics step, ``default``
  for 5 (``dynamics.decision_steps``), so one ``default`` step simulates 0.5 s;
- the native ``LaneChangeVectorEnv`` at 1, 64, 1024 and 4096 environments, the
  random actions of all environments sampled in one batch per step;
- where ``highway_env`` is importable (``pip install -e ".[bench]"``): highway-v0
  with 2 lanes, 4 vehicles, simulation and policy frequency 10 Hz (so one step is
  one 0.1 s physics step, like the ``paper`` preset), random actions, in the same
  run, and the ratio.

Each case runs for ``--seconds`` split into three repeats; the best repeat is
reported (the least disturbed by other processes on a shared machine). The
targets of issue 2 are printed beside the figures. This is a benchmark, not a
test: it always exits 0 unless it cannot run.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
import warnings

import numpy as np

SCENARIO = 2
TARGET_SINGLE = 30_000  # steps/s, single env
TARGET_RATIO = 150.0  # single env (paper preset) over highway-env
TARGET_VECTOR = 2_000_000  # env-steps/s at 4096 environments
TARGET_VECTOR_SIZE = 4096
ACTION_BLOCK = 8192  # random single-env actions drawn in advance and cycled


CLOCK = time.perf_counter  # --cpu-time: time.process_time (this process's CPU time, less disturbed by load)
OVERRIDES: list[str] = []  # --set KEY=VALUE, applied on top of each preset


def _config(preset: str):
    """The preset with ``--set``'s overrides."""
    from hybridlane.config import preset as get_preset
    from hybridlane.config import with_overrides

    return with_overrides(get_preset(preset), OVERRIDES)


def _best_rate(run_chunk, seconds: float, repeats: int = 3) -> float:
    """Best over ``repeats`` of (units done / wall time), each repeat lasting ~seconds/repeats.

    ``run_chunk()`` does some work and returns how many units (steps) it did.
    """
    best = 0.0
    per_repeat = seconds / repeats
    for _ in range(repeats):
        done, start = 0, CLOCK()
        while True:
            done += run_chunk()
            elapsed = CLOCK() - start
            if elapsed >= per_repeat:
                break
        best = max(best, done / elapsed)
    return best


def _single_env_rate(env, actions, seconds: float, chunk: int) -> float:
    """Steps/s of a Gymnasium env stepped with pre-drawn actions, resetting at episode ends."""
    env.reset(seed=0)
    state = {"i": 0}
    n_actions = len(actions)

    def run_chunk() -> int:
        i = state["i"]
        for _ in range(chunk):
            _, _, terminated, truncated, _ = env.step(actions[i % n_actions])
            i += 1
            if terminated or truncated:
                env.reset()
        state["i"] = i
        return chunk

    run_chunk()  # warm-up
    return _best_rate(run_chunk, seconds)


def bench_single(preset: str, seconds: float, backend: str = "auto") -> float:
    import gymnasium as gym

    import hybridlane

    env = gym.make(hybridlane.ENV_ID, scenario=SCENARIO, config=_config(preset), backend=backend)
    rng = np.random.default_rng(0)
    box = env.action_space[1]
    ks = rng.integers(0, env.action_space[0].n, ACTION_BLOCK)
    params = rng.uniform(box.low, box.high, (ACTION_BLOCK, 2))
    actions = [(int(k), p) for k, p in zip(ks, params)]
    return _single_env_rate(env, actions, seconds, chunk=200)


def bench_vector(preset: str, num_envs: int, seconds: float, backend: str = "auto") -> float:
    """Env-steps/s of the native vector env (autoreset included)."""
    import gymnasium as gym

    import hybridlane

    vec = gym.make_vec(hybridlane.ENV_ID, num_envs=num_envs, vectorization_mode="vector_entry_point",
                       scenario=SCENARIO, config=_config(preset), backend=backend)
    vec.reset(seed=0)
    rng = np.random.default_rng(0)
    box = vec.unwrapped.single_action_space[1]
    low, high = box.low.astype(np.float64), box.high.astype(np.float64)
    chunk = max(1, 2048 // num_envs)

    def run_chunk() -> int:
        for _ in range(chunk):
            k = rng.integers(0, 3, num_envs)  # one batched draw for all environments
            a = rng.uniform(low, high, (num_envs, 2))
            vec.step((k, a))
        return chunk * num_envs

    run_chunk()  # warm-up
    return _best_rate(run_chunk, seconds)


def bench_highway(seconds: float) -> float | None:
    """Steps/s of highway-v0 (2 lanes, 4 vehicles, 10 Hz simulation and policy); None if not installed."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            import highway_env  # noqa: F401  (registers highway-v0)
    except ImportError:
        return None
    import gymnasium as gym

    config = {"lanes_count": 2, "vehicles_count": 4, "simulation_frequency": 10, "policy_frequency": 10}
    env = gym.make("highway-v0", config=config)
    rng = np.random.default_rng(0)
    actions = [int(a) for a in rng.integers(0, env.action_space.n, ACTION_BLOCK)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return _single_env_rate(env, actions, seconds, chunk=20)


def profile_single(preset: str, steps: int, top: int = 20, backend: str = "auto") -> None:
    """cProfile of ``steps`` single-env steps (gymnasium.make, random actions): where the time goes."""
    import cProfile
    import pstats

    import gymnasium as gym

    import hybridlane

    env = gym.make(hybridlane.ENV_ID, scenario=SCENARIO, config=_config(preset), backend=backend)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    box = env.action_space[1]
    ks = rng.integers(0, env.action_space[0].n, steps)
    params = rng.uniform(box.low, box.high, (steps, 2))
    profiler = cProfile.Profile()
    profiler.enable()
    for k, p in zip(ks, params):
        _, _, terminated, truncated, _ = env.step((int(k), p))
        if terminated or truncated:
            env.reset()
    profiler.disable()
    stats = pstats.Stats(profiler)
    print(f"cProfile of {steps} single-env steps, preset {preset}, backend {backend} "
          f"({stats.total_calls / steps:.0f} Python-level calls per step; times inflated by the profiler)")
    stats.sort_stats("tottime").print_stats(top)


def _verdict(value: float, target: float) -> str:
    return "met" if value >= target else f"MISSED ({value / target:.0%} of target)"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="wall time per case (default 2)")
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 64, 1024, 4096], help="vector env sizes")
    parser.add_argument("--presets", nargs="+", default=["paper", "default"], choices=["paper", "default"])
    parser.add_argument("--backends", nargs="+", default=["numba", "numpy"], choices=["numba", "numpy"],
                        help="simulation backends (default both; the numba kernel is the default backend)")
    parser.add_argument("--no-highway", action="store_true", help="skip highway-env even if installed")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                        help="a config field on top of each preset (repeatable), e.g. observation.ego_speed=true")
    parser.add_argument("--cpu-time", action="store_true",
                        help="rate per second of this process's CPU time rather than wall time (a loaded machine)")
    parser.add_argument("--profile", type=int, metavar="STEPS", default=0,
                        help="instead of timing, cProfile STEPS single-env steps of each preset")
    args = parser.parse_args(argv)
    if args.seconds <= 0 or any(n < 1 for n in args.sizes):
        parser.error("--seconds and --sizes must be positive")

    from hybridlane.config import ConfigError
    from hybridlane.config import preset as get_preset

    global CLOCK
    OVERRIDES[:] = args.overrides
    try:
        _config("default")
    except ConfigError as err:  # a bad --set: one line, exit 2
        parser.error(str(err))
    if args.cpu_time:
        CLOCK = time.process_time

    if args.profile:
        for backend in args.backends:
            for name in args.presets:
                profile_single(name, args.profile, backend=backend)
        return 0

    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    print(f"hybridlane environment benchmark: scenario {SCENARIO}, random actions, resets included, "
          f"best of 3 repeats of {args.seconds / 3:.2f} s of {'CPU' if args.cpu_time else 'wall'} time")
    if OVERRIDES:
        print(f"config overrides on each preset: {' '.join(OVERRIDES)}")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} (figures are lower under load); "
          f"Python {platform.python_version()}, NumPy {np.__version__}")
    print()

    single: dict[tuple[str, str], float] = {}
    print("single env through gymnasium.make (steps/s)")
    for backend in args.backends:
        for name in args.presets:
            sub = get_preset(name).dynamics.decision_steps
            rate = bench_single(name, args.seconds, backend)
            single[backend, name] = rate
            print(f"  {backend:5s} preset {name:8s} ({sub} physics step{'s' if sub > 1 else ''}/step): {rate:12,.0f} "
                  f"steps/s = {rate * sub:12,.0f} physics steps/s   target >= {TARGET_SINGLE:,}: "
                  f"{_verdict(rate, TARGET_SINGLE)}", flush=True)
    for name in args.presets:
        if ("numba", name) in single and ("numpy", name) in single:
            print(f"  numba / numpy, preset {name}: {single['numba', name] / single['numpy', name]:.1f}x")

    highway = None if args.no_highway else bench_highway(args.seconds)
    if highway is None:
        print("  highway-v0: not measured (highway_env not importable; pip install -e \".[bench]\")"
              if not args.no_highway else "  highway-v0: skipped (--no-highway)")
    else:
        print(f"  highway-v0 (2 lanes, 4 vehicles, 10 Hz sim/policy): {highway:12,.0f} steps/s")
        for (backend, name), rate in single.items():
            ratio = rate / highway
            like = " (like for like: 1 physics step of 0.1 s per step)" if name == "paper" else ""
            print(f"  ratio hybridlane[{backend}, {name}] / highway-env: {ratio:8.1f}x   target >= {TARGET_RATIO:.0f}x: "
                  f"{_verdict(ratio, TARGET_RATIO)}{like}")
    print()

    print("native vector env (env-steps/s; actions sampled in one batch per step)")
    for backend in args.backends:
        for name in args.presets:
            sub = get_preset(name).dynamics.decision_steps
            for n in args.sizes:
                rate = bench_vector(name, n, args.seconds, backend)
                line = (f"  {backend:5s} preset {name:8s} num_envs {n:5d}: {rate:14,.0f} env-steps/s = "
                        f"{rate * sub:14,.0f} physics steps/s")
                if n == TARGET_VECTOR_SIZE:
                    line += f"   target >= {TARGET_VECTOR:,}: {_verdict(rate, TARGET_VECTOR)}"
                print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
