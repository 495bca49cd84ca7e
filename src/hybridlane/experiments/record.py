"""Recorded episodes as a tidy table: one row per vehicle per physics step.

``EpisodeTable.columns`` maps each column name to a NumPy array, all of one length,
rows ordered by (episode, step, vehicle). Columns:

- ``episode``, ``step`` (physics step, 0 = the initial state), ``vehicle`` (0 = ego),
  ``lane`` (Eq. 5): integers;
- ``time`` (s), ``x``, ``y`` (m), ``vx``, ``vy`` (m/s), ``ax``, ``ay`` (m/s^2, applied:
  after Table 1's projection and the speed bounds of the integrator; 0 at step 0);
- ego-only, NaN on other vehicles' rows: ``k``, ``action_ax``, ``action_ay`` (the action
  in force during the step that led to this row, after Table 1's projection; NaN at
  step 0), ``ideal_lane`` (n_0*, Eq. 7, at this row's state), ``reward_<term>`` for each
  of R1..R5 (unweighted) and ``reward_total`` (weighted, with the terminal penalty, raw
  units): the decision step's values, on the row of that decision's last physics step,
  NaN elsewhere.

``record_episode`` runs one episode of a ``LaneChangeEnv`` with a controller (contract 1);
``record_batch`` runs many episodes of a batched controller on the simulation core in
one pass, drawing each episode's start exactly as ``LaneChangeEnv.reset(seed=...)`` does,
so that both give the same tables (tests/test_record.py checks it).
"""

from __future__ import annotations

import csv
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hybridlane.config import Config
from hybridlane.sim.rewards import TERM_NAMES

VEHICLE_KEYS = ("x", "y", "vx", "vy", "ax", "ay")
INT_COLUMNS = ("episode", "step", "vehicle", "lane")
REWARD_COLUMNS = tuple(f"reward_{name}" for name in TERM_NAMES) + ("reward_total",)
EGO_COLUMNS = ("k", "action_ax", "action_ay", "ideal_lane") + REWARD_COLUMNS
COLUMNS = ("episode", "step", "time", "vehicle", "lane") + VEHICLE_KEYS + EGO_COLUMNS


class EpisodeTable:
    """A tidy table of one or more recorded episodes (a dict of equal-length NumPy columns)."""

    def __init__(self, columns: dict[str, np.ndarray]):
        lengths = {name: len(np.asarray(col)) for name, col in columns.items()}
        if len(set(lengths.values())) > 1:
            raise ValueError(f"columns differ in length: {lengths}")
        missing = [c for c in COLUMNS if c not in columns]
        if missing:
            raise ValueError(f"missing columns: {', '.join(missing)}")
        self.columns = {
            name: np.asarray(col, np.int64 if name in INT_COLUMNS else float) for name, col in columns.items()
        }

    def __len__(self) -> int:
        return len(self.columns["step"])

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def __repr__(self) -> str:
        return f"EpisodeTable({len(self)} rows, episodes {self.episodes().tolist()})"

    # -- building --------------------------------------------------------------------------
    @classmethod
    def from_arrays(
        cls, episode: int, time: np.ndarray, vehicles: dict[str, np.ndarray], ego: dict[str, np.ndarray],
    ) -> EpisodeTable:
        """One episode from step-major arrays: ``time`` [S], ``vehicles[key]`` [S, N] (x..ay, lane),
        ``ego[name]`` [S] for the ego-only columns (missing ones are NaN)."""
        steps, n = np.asarray(vehicles["x"]).shape
        cols: dict[str, np.ndarray] = {
            "episode": np.full(steps * n, episode),
            "step": np.repeat(np.arange(steps), n),
            "time": np.repeat(np.asarray(time, float), n),
            "vehicle": np.tile(np.arange(n), steps),
            "lane": np.asarray(vehicles["lane"]).reshape(-1),
        }
        for key in VEHICLE_KEYS:
            cols[key] = np.asarray(vehicles[key], float).reshape(-1)
        is_ego = cols["vehicle"] == 0
        for name in EGO_COLUMNS:
            col = np.full(steps * n, np.nan)
            if name in ego:
                col[is_ego] = ego[name]
            cols[name] = col
        return cls(cols)

    @classmethod
    def concat(cls, tables: Iterable[EpisodeTable]) -> EpisodeTable:
        tables = list(tables)
        if not tables:
            raise ValueError("no tables to concatenate")
        names = list(tables[0].columns)
        return cls({name: np.concatenate([t.columns[name] for t in tables]) for name in names})

    # -- access ----------------------------------------------------------------------------
    def episodes(self) -> np.ndarray:
        return np.unique(self.columns["episode"])

    def episode(self, number: int) -> EpisodeTable:
        keep = self.columns["episode"] == number
        if not keep.any():
            raise KeyError(f"no episode {number} in this table")
        return EpisodeTable({name: col[keep] for name, col in self.columns.items()})

    @property
    def num_vehicles(self) -> int:
        return int(self.columns["vehicle"].max()) + 1

    def pivot(self, name: str) -> np.ndarray:
        """Column ``name`` of a one-episode table as [steps, vehicles]."""
        if len(self.episodes()) != 1:
            raise ValueError("pivot needs a table of exactly one episode (use .episode(n))")
        step, vehicle = self.columns["step"], self.columns["vehicle"]
        n = self.num_vehicles
        if len(step) % n or not (np.array_equal(vehicle, np.tile(np.arange(n), len(step) // n))
                                 and np.all(np.diff(step[::n]) == 1)):
            order = np.lexsort((vehicle, step))
            step, vehicle = step[order], vehicle[order]
            values = self.columns[name][order]
            if len(step) % n or not np.array_equal(vehicle, np.tile(np.arange(n), len(step) // n)):
                raise ValueError("the table is not one row per vehicle per step")
            return values.reshape(-1, n)
        return self.columns[name].reshape(-1, n)

    # -- files -----------------------------------------------------------------------------
    def to_csv(self, path: str | Path) -> None:
        """Write as CSV (header row; floats with 17 significant digits, so values read back exactly)."""
        names = list(self.columns)
        fmt = ["%d" if name in INT_COLUMNS else "%.17g" for name in names]
        data = np.column_stack([self.columns[name].astype(float) for name in names]) if len(self) else None
        with open(path, "w", newline="") as fh:
            fh.write(",".join(names) + "\n")
            if data is not None:
                np.savetxt(fh, data, fmt=fmt, delimiter=",")

    @classmethod
    def from_csv(cls, path: str | Path) -> EpisodeTable:
        """Read a table written by ``to_csv``; a malformed file raises ValueError with one line."""
        path = Path(path)
        try:
            with path.open() as fh:
                header = fh.readline().strip().split(",")
                data = np.loadtxt(fh, delimiter=",", ndmin=2)
        except FileNotFoundError:
            raise ValueError(f"{path}: no such file") from None
        except ValueError as err:
            raise ValueError(f"{path}: not an episode table ({err})") from None
        if data.size == 0:
            data = np.zeros((0, len(header)))
        if data.shape[1] != len(header):
            raise ValueError(f"{path}: {data.shape[1]} values per row but {len(header)} column names")
        try:
            return cls({name: data[:, i] for i, name in enumerate(header)})
        except ValueError as err:
            raise ValueError(f"{path}: not an episode table ({err})") from None


def _check_decision_steps(controller: Any, cfg: Config) -> None:
    wanted = getattr(controller, "decision_steps", None)
    if wanted is not None and wanted != cfg.dynamics.decision_steps:
        raise ValueError(
            f"the controller acts every {wanted} physics step(s) but the environment's "
            f"dynamics.decision_steps is {cfg.dynamics.decision_steps}"
        )


def record_episode(env, controller, seed: int | None, perturb: bool, episode: int = 0) -> EpisodeTable:
    """Run one episode of a ``LaneChangeEnv`` (or a wrapper of one) with ``controller`` and record it.

    The controller gets ``reset()`` and then ``act(obs, info)`` with the info of the
    previous ``reset``/``step`` until the episode terminates or is truncated.
    """
    base = getattr(env, "unwrapped", env)
    cfg = base.cfg
    _check_decision_steps(controller, cfg)
    obs, info = env.reset(seed=seed, options={"perturb": perturb})
    controller.reset()
    chunks = [info["vehicles"]]
    n_act: list[int] = []
    actions: list[tuple[int, np.ndarray]] = []
    rewards: list[list[float]] = []
    done = False
    while not done:
        k, params = controller.act(obs, info)
        obs, _, terminated, truncated, info = env.step((k, params))
        done = terminated or truncated
        chunks.append(info["vehicles"])
        n_act.append(len(np.asarray(info["vehicles"]["t"]).reshape(-1)))
        actions.append((int(k), np.asarray(info["applied_action"], float)))
        rewards.append([info["reward_terms"][name] for name in TERM_NAMES] + [info["reward_total"]])
    time = np.concatenate([np.asarray(c["t"], float).reshape(-1) for c in chunks])
    vehicles = {key: np.concatenate([np.atleast_2d(c[key]) for c in chunks]) for key in VEHICLE_KEYS + ("lane",)}
    steps = len(time)
    ego = {name: np.full(steps, np.nan) for name in EGO_COLUMNS}
    ends = np.cumsum(n_act)  # row of each decision's last physics step
    starts = ends - np.asarray(n_act) + 1
    for j, (k, applied) in enumerate(actions):
        rows = slice(starts[j], ends[j] + 1)
        ego["k"][rows], ego["action_ax"][rows], ego["action_ay"][rows] = k, applied[0], applied[1]
    if rewards:
        table = np.asarray(rewards)
        for i, name in enumerate(REWARD_COLUMNS):
            ego[name][ends] = table[:, i]
    ego["ideal_lane"] = np.concatenate([np.asarray(c["ideal_lane"], float).reshape(-1) for c in chunks])
    return EpisodeTable.from_arrays(episode, time, vehicles, ego)


def reset_uniforms(seed: int, size: int) -> np.ndarray:
    """The uniforms ``LaneChangeEnv.reset(seed=seed)`` draws for its start (sim/seeding.py)."""
    from hybridlane.sim.seeding import episode_uniforms

    return episode_uniforms(int(seed), 0, size)[0]


def vehicle_state(sim) -> dict[str, np.ndarray]:
    """What a batched controller's ``act_batch(obs, vehicles)`` reads of a ``Simulation``: the current ``t`` [E]
    and ``x, y, vx, vy, ay, lane`` [E, N] (views, not copies)."""
    s = sim.state
    return {"t": s.t, "x": s.x, "y": s.y, "vx": s.vx, "vy": s.vy, "ay": s.ay, "lane": sim.lanes}


def record_batch(
    cfg: Config, scenario: int, controller, seeds: Sequence[int], perturb: Sequence[bool],
    episodes: Sequence[int] | None = None, on_done: Callable[[int], None] | None = None,
) -> list[EpisodeTable]:
    """Run ``len(seeds)`` episodes at once on the simulation core with a batched controller.

    ``controller`` provides ``reset_batch(E)`` and ``act_batch(obs, vehicles) -> (k [E], params [E, 2])``
    with ``obs`` the observations [E, 24] and ``vehicles`` the current ``t`` [E] and
    ``x, y, vx, vy, ay, lane`` [E, N] (the batched ``act(obs, info)``). Episode i starts
    as ``LaneChangeEnv(scenario, cfg).reset(seed=seeds[i], options={"perturb": perturb[i]})``
    would, and runs until it terminates or is truncated. ``on_done(count)`` is called as
    episodes finish (for a progress bar).
    """
    from hybridlane.sim import Simulation
    from hybridlane.sim.scenarios import get_scenario

    _check_decision_steps(controller, cfg)
    e = len(seeds)
    episodes = list(range(e)) if episodes is None else list(episodes)
    sim = Simulation(cfg, get_scenario(scenario), num_envs=e)
    uniforms = np.stack([reset_uniforms(s, sim.noise_size) for s in seeds])
    obs = sim.reset(uniforms, np.asarray(perturb, bool))
    controller.reset_batch(e)
    s = sim.state
    hist = [(s.t.copy()[None], s.kinematics.copy()[None], s.accel.copy()[None], sim.lanes.copy()[None],
             sim.ideal_lanes.copy()[None])]
    valid = [np.ones((1, e), bool)]
    act_hist, reward_hist, last_rows = [], [], []
    alive = np.ones(e, bool)
    while alive.any():
        k, params = controller.act_batch(obs, vehicle_state(sim))
        r = sim.step(np.asarray(k, np.int64), np.asarray(params, float), record=True)
        obs = r.obs
        tr = r.trajectory
        n_sub = tr["t"].shape[0]
        kin = np.stack((tr["x"], tr["y"], tr["vx"], tr["vy"]), axis=-1)
        acc = np.stack((tr["ax"], tr["ay"]), axis=-1)
        hist.append((tr["t"], kin, acc, tr["lane"], tr["ideal_lane"]))
        ok = (np.arange(n_sub)[:, None] < r.substeps[None, :]) & alive[None, :]
        valid.append(ok)
        act_hist.append(np.repeat(np.column_stack((k, r.applied))[None], n_sub, axis=0))
        last = np.zeros((n_sub, e), bool)
        last[np.maximum(r.substeps - 1, 0), np.arange(e)] = alive
        last_rows.append(last)
        reward_hist.append(np.repeat(np.column_stack((r.terms, r.total))[None], n_sub, axis=0))
        done = alive & (r.terminated | r.truncated)
        alive &= ~done
        if on_done is not None and done.any():
            on_done(int(done.sum()))
    t_all = np.concatenate([h[0] for h in hist])  # [S, E]
    kin_all = np.concatenate([h[1] for h in hist])  # [S, E, N, 4]
    acc_all = np.concatenate([h[2] for h in hist])
    lane_all = np.concatenate([h[3] for h in hist])
    ideal_all = np.concatenate([h[4] for h in hist])  # [S, E]
    valid_all = np.concatenate(valid)  # [S, E]
    nan_row = np.full((1, e, 3), np.nan)
    act_all = np.concatenate([nan_row] + act_hist)  # [S, E, 3]
    last_all = np.concatenate([np.zeros((1, e), bool)] + last_rows)
    rew_all = np.concatenate([np.full((1, e, len(REWARD_COLUMNS)), np.nan)] + reward_hist)
    tables = []
    for i in range(e):
        rows = valid_all[:, i]
        vehicles = {"lane": lane_all[rows, i]}
        for j, key in enumerate(("x", "y", "vx", "vy")):
            vehicles[key] = kin_all[rows, i, :, j]
        vehicles["ax"], vehicles["ay"] = acc_all[rows, i, :, 0], acc_all[rows, i, :, 1]
        ego = {"k": act_all[rows, i, 0], "action_ax": act_all[rows, i, 1], "action_ay": act_all[rows, i, 2]}
        rew = np.where(last_all[rows, i][:, None], rew_all[rows, i], np.nan)
        for j, name in enumerate(REWARD_COLUMNS):
            ego[name] = rew[:, j]
        ego["ideal_lane"] = ideal_all[rows, i].astype(float)
        tables.append(EpisodeTable.from_arrays(episodes[i], t_all[rows, i], vehicles, ego))
    return tables


def supports_batch(controller) -> bool:
    """Whether ``record_batch`` can run this controller: it has ``reset_batch`` and ``act_batch``
    (with the signature ``act_batch(obs, vehicles)``)."""
    return callable(getattr(controller, "act_batch", None)) and callable(getattr(controller, "reset_batch", None))


def write_csv_rows(path: str | Path, rows: list[dict[str, Any]]) -> None:
    """A list of flat dicts as CSV (the union of their keys, in first-seen order)."""
    names: list[str] = []
    for row in rows:
        names.extend(k for k in row if k not in names)
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=names)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _csv_value(v) for k, v in row.items()})


def _csv_value(value: Any) -> Any:
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, (list, tuple)):
        return " ".join(repr(float(v)) for v in value)
    return value


__all__ = [
    "COLUMNS", "EGO_COLUMNS", "EpisodeTable", "REWARD_COLUMNS",
    "record_batch", "record_episode", "reset_uniforms", "supports_batch", "write_csv_rows",
]
