"""Scripted lower bounds for comfort C and max inverse TTC in scenario 1, passing V2 first or behind it.

    python tools/scripted_bound.py            # full search, a few minutes on one core
    python tools/scripted_bound.py --quick    # seconds

Question: can any controller pass V2 first (or merge behind it) and end centred in lane 2
with both C (Eq. 29) and the max inverse TTC (Eq. 30) below MOBIL+IDM's on the same
episode? Two families of parametrised, batched scripted controllers (``ScriptedPlan``):

- ``ahead``: pass V2 first. Phase 0: track v_V2 + dv (P gain kp, acceleration cap a1) until
  the ego is d_pass ahead of V2; phase 1: track v_V1 + dvB while the ego is within
  delta_1 = 2.8 m of V1's lateral position (the longitudinal inverse TTC to V1,
  (v - v_V1) / gap, counts only there); phase 2, once out of V1's band: track the free-flow
  speed with cap a2. Lateral: a creep toward lane 2 with v_x target g (dx - 1.85),
  dx = x_V2 - x (the lateral inverse TTC to V2 is v_x / dx, about g; the bodies never come
  within the 1.8 m width), then, once the ego is d_fast ahead of V2, a faster move (speed cap
  v_lat, acceleration cap a_lat, braking in time to stop on the lane-2 centre).
- ``behind``: merge behind V2. Phase 0: track v_V2 - dv (cap a1) until V2 is d_pass ahead;
  then track v_V2 again (cap a_r, from below, so the ego never closes on V2). Lateral as
  above, the fast move once V2 is d_fast ahead.

The longitudinal command is rate-limited (jerk, m/s^3); k follows the sign of a_x, so
Table 1's projection never alters a command. Episodes run in batches on the simulation core
(``record_batch``, the tables ``record_episode`` gives; the report re-runs the chosen plans
through ``LaneChangeEnv`` to show it) and are scored with experiments/metrics.py and
experiments/criteria.py.

*feasible*: no collision or exit, lane 2 entered once and ended within 0.3 m of its centre,
on the family's side of V2 and not alongside it (|dy| >= 5 m) at the crossing (criteria 1,
2 without its ideal-lane part, 4). *strict*: also the crossing by 15 s and the end speed
(``strict``). The report also counts criteria 1-4 exactly as criteria.py checks them.

Search: (1) nominal, on the unperturbed start: a scrambled Sobol sample of each family's
box, then rounds of Gaussian perturbation (in the unit box, shrinking) around the strict
and feasible Pareto fronts; (2) robust: the best nominal plans, and perturbations of them,
each on the unperturbed start and the perturbed starts seeds 1..N, scored by the means over
the perturbed ones (criterion 6's statistic) and kept only if strict on all; (3) the most
balanced robust plan of each family on new perturbed starts (seeds N+1..N+M) beside MOBIL+IDM.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from scipy.stats import qmc

from hybridlane.baselines import MobilIdmController
from hybridlane.config import Config, preset
from hybridlane.envs.lane_change import LaneChangeEnv
from hybridlane.experiments import metrics
from hybridlane.experiments.criteria import episode_checks
from hybridlane.experiments.metrics import _closing_rate, _ratio
from hybridlane.experiments.record import EpisodeTable, record_batch, record_episode

SCENARIO = 1
V1, V2 = 1, 2
LINGER_LIMIT_S = 15.0
FINAL_SPEED_MIN = 14.5  # m/s: "reached free flow", for the ahead family
CHUNK = 256  # episodes per record_batch call (memory)
MARGINS = (0.0, 1.0, 2.0, 3.0)  # s before the 15 s limit: the robust search starts from nominal plans with each margin

# each family's box: name -> (low, high)
BOXES = {
    "ahead": {
        "dv": (0.3, 4.0),       # m/s over v_V2 in phase 0
        "a1": (0.05, 1.5),      # m/s^2, acceleration cap of phases 0-1
        "kp": (0.1, 2.0),       # 1/s, speed gain
        "d_pass": (5.5, 25.0),  # m ahead of V2 that ends phase 0
        "dvB": (-1.0, 1.5),     # m/s over v_V1 in phase 1
        "g": (0.0, 0.15),       # 1/s, creep gain (lateral inverse TTC to V2 about g)
        "d_fast": (5.5, 20.0),  # m ahead of V2 that starts the fast lateral move
        "v_lat": (0.2, 1.0),    # m/s, lateral speed cap
        "a_lat": (0.03, 0.3),   # m/s^2, lateral acceleration cap
        "a2": (0.05, 1.5),      # m/s^2, acceleration cap of phase 2
        "jerk": (0.05, 2.0),    # m/s^3, rate limit of a_y
    },
    "behind": {
        "dv": (0.3, 4.0),       # m/s under v_V2 in phase 0
        "a1": (0.05, 2.0),      # m/s^2, deceleration cap of phase 0
        "kp": (0.1, 2.0),
        "d_pass": (5.5, 25.0),  # m behind V2 that ends phase 0
        "a_r": (0.01, 1.0),     # m/s^2, cap while coming back to v_V2
        "g": (0.0, 0.15),
        "d_fast": (5.5, 20.0),  # m behind V2 that starts the fast lateral move
        "v_lat": (0.2, 1.0),
        "a_lat": (0.03, 0.3),
        "jerk": (0.05, 2.0),
    },
}


class ScriptedPlan:
    """A batched scripted controller: ``params`` maps each name of the family's box to [E] values."""

    decision_steps = 1

    def __init__(self, cfg: Config, family: str, params: dict[str, np.ndarray]):
        if family not in BOXES:
            raise ValueError(f"family must be one of {sorted(BOXES)}, got {family!r}")
        self.cfg, self.family = cfg, family
        self.p = {k: np.atleast_1d(np.asarray(v, float)) for k, v in params.items()}
        self.reset_batch(len(next(iter(self.p.values()))))

    def reset(self) -> None:
        self.reset_batch(len(next(iter(self.p.values()))))

    def reset_batch(self, num_envs: int) -> None:
        if num_envs != len(next(iter(self.p.values()))):
            raise ValueError(f"{num_envs} environments for {len(next(iter(self.p.values())))} parameter sets")
        self.phase = np.zeros(num_envs, np.int64)
        self.fast = np.zeros(num_envs, bool)
        self.a_prev = np.zeros(num_envs)

    def act(self, obs, info):
        veh = info["vehicles"]
        cur = {"t": np.asarray(veh["t"], float).reshape(-1)[-1:]}
        for key in ("x", "y", "vx", "vy"):
            cur[key] = np.atleast_2d(np.asarray(veh[key]))[-1:]
        k, a = self.act_batch(None, cur)
        return int(k[0]), a[0]

    def act_batch(self, obs, vehicles):
        cfg, p = self.cfg, self.p
        dyn, road = cfg.dynamics, cfg.road
        x, y, vx, vy = (np.asarray(vehicles[k], float) for k in ("x", "y", "vx", "vy"))
        x0, y0, vx0, vy0 = x[:, 0], y[:, 0], vx[:, 0], vy[:, 0]
        dy2 = y0 - y[:, V2]  # > 0: ego ahead of V2
        dx2 = x[:, V2] - x0  # lateral distance to V2 (> 0 while the ego is to its left)
        x_target = 1.5 * road.lane_width
        side = 1.0 if self.family == "ahead" else -1.0
        # phases (monotone)
        self.phase = np.where((self.phase == 0) & (side * dy2 >= p["d_pass"]), 1, self.phase)
        if self.family == "ahead":
            out_of_v1 = np.abs(x0 - x[:, V1]) >= cfg.reward.delta_1
            self.phase = np.where((self.phase == 1) & out_of_v1, 2, self.phase)
            v_ref = np.select([self.phase == 0, self.phase == 1],
                              [vy[:, V2] + p["dv"], vy[:, V1] + p["dvB"]], road.free_flow_speed)
            cap = np.where(self.phase == 2, p["a2"], p["a1"])
        else:
            v_ref = np.where(self.phase == 0, vy[:, V2] - p["dv"], vy[:, V2])
            cap = np.where(self.phase == 0, p["a1"], p["a_r"])
        a_y = np.clip(p["kp"] * (v_ref - vy0), -cap, cap)
        step = p["jerk"] * dyn.dt
        a_y = np.clip(a_y, self.a_prev - step, self.a_prev + step)
        a_y = np.clip(a_y, -dyn.longitudinal_accel_bound, dyn.longitudinal_accel_bound)
        self.a_prev = a_y
        # lateral
        self.fast |= side * dy2 >= p["d_fast"]
        err = x_target - x0
        a_lat = p["a_lat"]
        brake = np.sqrt(2.0 * 0.7 * a_lat * np.abs(err))  # stop on the centre with 70% of the cap
        vx_fast = np.sign(err) * np.minimum(np.minimum(p["v_lat"], brake), 0.8 * np.abs(err))
        vx_creep = p["g"] * np.maximum(dx2 - 1.85, 0.0)
        vx_ref = np.where(self.fast, vx_fast, vx_creep)
        a_x = np.clip(3.0 * (vx_ref - vx0), -a_lat, a_lat)
        a_x = np.clip(a_x, -dyn.lateral_accel_bound, dyn.lateral_accel_bound)
        eps = dyn.keep_lane_tolerance
        k = np.where(a_x > eps, 2, np.where(a_x < -eps, 0, 1))
        return k.astype(np.int64), np.stack((a_x, a_y), axis=1)


# ---- evaluation -------------------------------------------------------------------------

def ittc_parts(table: EpisodeTable, cfg: Config):
    """(longitudinal, lateral) inverse TTC [steps, N-1], as metrics.inverse_ttc_per_vehicle (centre gaps)."""
    x, y, vx, vy = (table.pivot(k) for k in ("x", "y", "vx", "vy"))
    dx, dy = x[:, :1] - x[:, 1:], y[:, :1] - y[:, 1:]
    adx, ady = np.abs(dx), np.abs(dy)
    lon = np.where(adx < cfg.reward.delta_1, _ratio(_closing_rate(dy, vy[:, :1] - vy[:, 1:]), ady), 0.0)
    lat = np.where((ady < cfg.reward.delta_2) & (adx >= cfg.road.vehicle_width),
                   _ratio(_closing_rate(dx, vx[:, :1] - vx[:, 1:]), adx), 0.0)
    return lon, lat


def summarise(table: EpisodeTable, cfg: Config) -> dict:
    ch = episode_checks(table, SCENARIO, cfg)
    per = metrics.inverse_ttc_per_vehicle(table, cfg)
    t = table.pivot("time")[:, 0]
    filled = np.where(np.isnan(per), -np.inf, per)
    step, veh = np.unravel_index(np.argmax(filled), per.shape)
    lon, lat = ittc_parts(table, cfg)
    case = "lon" if np.nan_to_num(lon[step, veh]) >= np.nan_to_num(lat[step, veh]) else "lat"
    ittc = metrics.max_inverse_ttc(table, cfg)
    vy = table.pivot("vy")[:, 0]
    lane = table.pivot("lane")[:, 0]
    centred = bool(ch["lanes_entered"] == (2,) and lane[-1] == 2
                   and abs(table.pivot("x")[-1, 0] - 1.5 * cfg.road.lane_width) <= cfg.train.success_offset)
    return {
        "C": metrics.comfort(table), "ittc": ittc,
        "peak": f"V{veh + 1} {case} t={t[step]:.1f}s" if ittc > 0 else "none (0)",
        "safe": ch["safe"], "centred": centred, "lanes": ch["lanes"], "relation": ch["v2_relation"],
        "alongside": ch["alongside"], "v2_dy": ch["v2_dy"],
        "t_cross": ch["change_times"][0] if ch["change_times"] else float("nan"),
        "linger_ok": ch["no_lingering"], "crit14": bool(ch["safe"] and ch["lanes"] and ch["no_lingering"] and ch["v2"]),
        "v_end": float(vy[-1]), "v2_end": float(table.pivot("vy")[-1, V2]), "duration": float(t[-1]),
    }


def feasible(s: dict, family: str) -> bool:
    """No collision or exit, lane 2 entered once and ended within 0.3 m of its centre, on ``family``'s side of V2."""
    return bool(s["safe"] and s["centred"] and not s["alongside"] and s["relation"] == family)


def strict(s: dict, family: str) -> bool:
    """``feasible``, the crossing by 15 s (criterion 3 whenever lane 2 is the ideal lane from the start,
    as it is in the unperturbed scenario 1 for an ego that does not fall behind V2), and the speed
    at the end: >= 14.5 m/s (free flow) for ``ahead``, within 0.5 m/s of V2's for ``behind``."""
    if not (feasible(s, family) and s["t_cross"] <= LINGER_LIMIT_S):
        return False
    if family == "ahead":
        return s["v_end"] >= FINAL_SPEED_MIN
    return abs(s["v_end"] - s["v2_end"]) <= 0.5


class Family:
    """A family's box, and runs of its plans (rows of a unit-box matrix U) on given starts."""

    def __init__(self, cfg: Config, name: str):
        self.cfg, self.name = cfg, name
        self.keys = list(BOXES[name])
        self.lo = np.array([BOXES[name][k][0] for k in self.keys])
        self.hi = np.array([BOXES[name][k][1] for k in self.keys])

    def params(self, U: np.ndarray) -> dict[str, np.ndarray]:
        P = self.lo + np.clip(np.atleast_2d(U), 0, 1) * (self.hi - self.lo)
        return {k: P[:, i] for i, k in enumerate(self.keys)}

    def describe(self, u: np.ndarray) -> str:
        P = self.params(u)
        return ", ".join(f"{k}={P[k][0]:.3g}" for k in self.keys)

    def run(self, U: np.ndarray, seeds: list[int], perturb: list[bool]) -> list[dict]:
        """Episode summaries of plans U [n, d] on starts (seeds[i], perturb[i]), one episode per row."""
        U = np.atleast_2d(U)
        out: list[dict] = []
        for a in range(0, len(U), CHUNK):
            ctrl = ScriptedPlan(self.cfg, self.name, self.params(U[a:a + CHUNK]))
            tables = record_batch(self.cfg, SCENARIO, ctrl, seeds[a:a + CHUNK], perturb[a:a + CHUNK])
            out += [summarise(tb, self.cfg) for tb in tables]
        return out


class Archive:
    """Every plan evaluated on one set of starts: the unperturbed start (seed 0) and, if
    ``perturbed`` > 0, the perturbed starts seeds 1..perturbed. A plan's (C, ITTC) are its
    unperturbed episode's without perturbed starts, else the means over the perturbed ones."""

    def __init__(self, fam: Family, perturbed: int = 0):
        self.fam, self.n = fam, perturbed
        self.seeds = [0] + list(range(1, perturbed + 1))
        self.perturb = [False] + [True] * perturbed
        self.U: list[np.ndarray] = []
        self.R: list[dict] = []

    def evaluate(self, U: np.ndarray) -> None:
        U = np.clip(np.atleast_2d(U), 0, 1)
        m = len(self.seeds)
        eps = self.fam.run(np.repeat(U, m, axis=0), self.seeds * len(U), self.perturb * len(U))
        name = self.fam.name
        for j, u in enumerate(U):
            e = eps[j * m:(j + 1) * m]
            stat = e[1:] if self.n else e
            self.U.append(u)
            self.R.append({
                "C": float(np.mean([x["C"] for x in stat])), "ittc": float(np.mean([x["ittc"] for x in stat])),
                "worst_ittc": max(x["ittc"] for x in stat), "ep0": e[0], "episodes": e,
                "feasible": all(feasible(x, name) for x in e), "strict": all(strict(x, name) for x in e),
                "n_strict": sum(strict(x, name) for x in e[1:]), "n_crit14": sum(x["crit14"] for x in e[1:]),
            })

    def front(self, key: str = "strict") -> list[int]:
        ok = [i for i, r in enumerate(self.R) if r[key]]
        return pareto([(self.R[i]["C"], self.R[i]["ittc"]) for i in ok], ok)

    def layers(self, limit: int, margin: float = 0.0) -> list[int]:
        """Strict plans whose unperturbed crossing is at least ``margin`` s before the 15 s limit,
        by successive Pareto layers, at most ``limit``."""
        left = [i for i, r in enumerate(self.R) if r["strict"] and r["ep0"]["t_cross"] <= LINGER_LIMIT_S - margin]
        out: list[int] = []
        while left and len(out) < limit:
            f = pareto([(self.R[i]["C"], self.R[i]["ittc"]) for i in left], left)
            out += f
            taken = set(f)
            left = [i for i in left if i not in taken]
        return out[:limit]


def pareto(points, ids) -> list[int]:
    """The ``ids`` of the non-dominated (C, ITTC) points, by increasing C."""
    order = sorted(range(len(points)), key=lambda j: (points[j][0], points[j][1]))
    out, best = [], np.inf
    for j in order:
        if points[j][1] < best - 1e-12:
            out.append(ids[j])
            best = points[j][1]
    return out


def refine(arc: Archive, rounds: int, per_round: int, sigma0: float, keys: tuple[str, ...],
           rng: np.random.Generator, log) -> None:
    """Rounds of Gaussian perturbations (unit box, sigma shrinking by 0.6 a round) around the fronts ``keys``."""
    d = len(arc.fam.keys)
    for r in range(rounds):
        sigma = sigma0 * 0.6 ** r
        parents = list(dict.fromkeys(i for key in keys for i in arc.front(key))) or list(range(len(arc.R)))
        pick = rng.choice(parents, size=per_round)
        arc.evaluate(np.array([arc.U[i] for i in pick]) + rng.normal(0.0, sigma, (per_round, d)))
        f = arc.front()
        log(f"  {arc.fam.name} ({'robust' if arc.n else 'nominal'}): round {r + 1}/{rounds}, {len(arc.R)} plans, "
            f"strict front {len(f)}, min C {min((arc.R[i]['C'] for i in f), default=np.nan):.4f}, "
            f"min ITTC {min((arc.R[i]['ittc'] for i in f), default=np.nan):.4f}")


# ---- report -----------------------------------------------------------------------------

HEAD = ("| C (m²/s⁴) | max ITTC (1/s) | ITTC peak (vehicle, case, time) | crossing (s) | "
        "y_ego - y_V2 at crossing (m) | final v (m/s) | duration (s) |\n|---|---|---|---|---|---|---|")


def row(s: dict) -> str:
    return (f"| {s['C']:.4f} | {s['ittc']:.4f} | {s['peak']} | {s['t_cross']:.1f} | {s['v2_dy']:+.1f} | "
            f"{s['v_end']:.1f} | {s['duration']:.1f} |")


def thin(front: list[int], n: int) -> list[int]:
    if len(front) <= n:
        return front
    pick = np.unique(np.round(np.linspace(0, len(front) - 1, n)).astype(int))
    return [front[j] for j in pick]


def balanced(points: list[tuple[float, float]], C_ref: float, I_ref: float) -> int | None:
    """Index of the point whose smaller relative margin below (C_ref, I_ref) is largest; None if none is below both."""
    marg = [min(1 - c / C_ref, 1 - i / I_ref) for c, i in points]
    if not marg:
        return None
    j = int(np.argmax(marg))
    return j if marg[j] > 0 else None


def pct(v: float, ref: float) -> str:
    return f"{100 * (1 - v / ref):.0f}%"


def nominal_section(arc: Archive, C_ref: float, I_ref: float) -> list[str]:
    name = arc.fam.name
    out = [f"## `{name}` ({'pass V2 first' if name == 'ahead' else 'merge behind V2'}), unperturbed start\n",
           f"{len(arc.R)} plans: {sum(r['feasible'] for r in arc.R)} feasible, {sum(r['strict'] for r in arc.R)} strict.\n"]
    for key in ("strict", "feasible"):
        front = arc.front(key)
        out.append(f"### Pareto front, {key}: {len(front)} points{' (8 shown)' if len(front) > 8 else ''}\n")
        if not front:
            out.append("none\n")
            continue
        out += [HEAD] + [row(arc.R[i]["ep0"]) for i in thin(front, 8)] + [""]
        b = balanced([(arc.R[i]["C"], arc.R[i]["ittc"]) for i in front], C_ref, I_ref)
        n_below = sum(arc.R[i]["C"] < C_ref and arc.R[i]["ittc"] < I_ref for i in front)
        if b is None:
            out.append("**Below MOBIL+IDM on both C and max ITTC: no.**\n")
            continue
        i, lc, li = front[b], front[0], front[-1]
        s = arc.R[i]["ep0"]
        out.append(f"**Below MOBIL+IDM on both: yes** ({n_below} of {len(front)} front points). Most balanced: "
                   f"C {s['C']:.4f} ({pct(s['C'], C_ref)} below), ITTC {s['ittc']:.4f} ({pct(s['ittc'], I_ref)} below), "
                   f"peak {s['peak']}; {arc.fam.describe(arc.U[i])}.  ")
        out.append(f"Lowest C {arc.R[lc]['C']:.4f} (ITTC {arc.R[lc]['ittc']:.4f}): {arc.fam.describe(arc.U[lc])}.  ")
        out.append(f"Lowest ITTC {arc.R[li]['ittc']:.4f} (C {arc.R[li]['C']:.4f}): {arc.fam.describe(arc.U[li])}.\n")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a small search (seconds instead of minutes)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the search's sampling (default 0)")
    ap.add_argument("--perturbed", type=int, default=20, help="perturbed starts of the robust search (seeds 1..N, default 20)")
    ap.add_argument("--validate", type=int, default=30, help="new perturbed starts for the chosen plans (default 30)")
    args = ap.parse_args(argv)
    if args.quick:
        n_sobol, rounds, per_round, n_seed, r_rounds, r_per = 256, 3, 128, 24, 2, 16
    else:
        n_sobol, rounds, per_round, n_seed, r_rounds, r_per = 2048, 10, 512, 160, 6, 96
    rng = np.random.default_rng(args.seed)
    cfg = preset("paper")
    t0 = time.time()

    def log(message: str) -> None:
        print(message, file=sys.stderr, flush=True)

    env = LaneChangeEnv(SCENARIO, cfg)
    ref = summarise(record_episode(env, MobilIdmController(cfg), seed=0, perturb=False), cfg)
    C_ref, I_ref = ref["C"], ref["ittc"]
    fams = {name: Family(cfg, name) for name in BOXES}

    # (1) nominal search
    nominal = {}
    for name, fam in fams.items():
        arc = nominal[name] = Archive(fam)
        arc.evaluate(qmc.Sobol(len(fam.keys), scramble=True, seed=rng).random(n_sobol))
        refine(arc, rounds, per_round, 0.15, ("strict", "feasible"), rng, log)
    n_nom = sum(len(a.R) for a in nominal.values())
    out = ["# Scripted plans in scenario 1 (paper preset)\n",
           (f"Nominal search ({'quick' if args.quick else 'full'}, seed {args.seed}): {n_nom} plans on the unperturbed "
           "start. *feasible*: no collision or exit, lane 2 entered once and ended within 0.3 m of its centre, on the "
           "family's side of V2, not alongside it at the crossing. *strict*: also the crossing by 15 s and the end "
           f"speed (ahead >= {FINAL_SPEED_MIN} m/s, behind within 0.5 m/s of V2's).\n"),
           "## MOBIL+IDM, unperturbed start\n", HEAD, row(ref), ""]
    for arc in nominal.values():
        out += nominal_section(arc, C_ref, I_ref)

    # (2) robust search on the perturbed starts 1..N
    n, m = args.perturbed, args.validate
    chosen = {}
    if n > 0:
        sel = list(range(1, n + 1))
        mob = [summarise(tb, cfg) for tb in record_batch(cfg, SCENARIO, MobilIdmController(cfg), sel, [True] * n)]
        mC, mI = float(np.mean([x["C"] for x in mob])), float(np.mean([x["ittc"] for x in mob]))
        out.append(f"## Robust plans: strict on the unperturbed start and on perturbed seeds 1..{n}\n")
        out.append(f"Seeded with up to {n_seed} nominal strict plans (Pareto layers of those crossing at least "
                   f"{', '.join(f'{m:g}' for m in MARGINS)} s before the limit), then {r_rounds} rounds of "
                   f"{r_per} perturbations; (C, ITTC) are means over the {n} perturbed starts. MOBIL+IDM on the same "
                   f"starts: C {mC:.4f}, ITTC {mI:.4f} (worst {max(x['ittc'] for x in mob):.4f}).\n")
        for name, fam in fams.items():
            arc = Archive(fam, n)
            start = list(dict.fromkeys(i for margin in MARGINS for i in nominal[name].layers(n_seed // len(MARGINS), margin)))
            arc.evaluate(np.array([nominal[name].U[i] for i in start]).reshape(-1, len(fam.keys)))
            refine(arc, r_rounds, r_per, 0.05, ("strict",), rng, log)
            front = arc.front()
            out.append(f"### `{name}`: {len(arc.R)} plans, {sum(r['strict'] for r in arc.R)} robust\n")
            if not front:
                best = max(arc.R, key=lambda r: r["n_strict"], default=None)
                why: dict[str, int] = {}
                for r in arc.R:
                    for x in r["episodes"]:
                        if not strict(x, name):
                            k = ("unsafe" if not x["safe"] else "not centred in lane 2" if not x["centred"] else
                                 f"{x['relation']}{' alongside' if x['alongside'] else ''} of V2"
                                 if x["relation"] != name or x["alongside"] else
                                 "crossing after 15 s" if not x["t_cross"] <= LINGER_LIMIT_S else "end speed")
                            why[k] = why.get(k, 0) + 1
                if best is not None:
                    out.append(f"None. Most: strict on {best['n_strict']}/{n} perturbed starts. Failures: " +
                               ", ".join(f"{k} {v}" for k, v in sorted(why.items(), key=lambda kv: -kv[1])) + ".\n")
                continue
            out.append("| mean C | mean max ITTC | worst max ITTC | criteria 1-4 of criteria.py | parameters |\n"
                       "|---|---|---|---|---|")
            for i in thin(front, 6):
                r = arc.R[i]
                out.append(f"| {r['C']:.4f} | {r['ittc']:.4f} | {r['worst_ittc']:.4f} | {r['n_crit14']}/{n} | "
                           f"{fam.describe(arc.U[i])} |")
            out.append("")
            b = balanced([(arc.R[i]["C"], arc.R[i]["ittc"]) for i in front], mC, mI)
            if b is None:
                out.append("None below MOBIL+IDM's means on both.\n")
            else:
                chosen[name] = (arc.U[front[b]], arc.R[front[b]])

    # (3) validation on new perturbed starts, and the record_episode path
    if chosen and m > 0:
        val = list(range(n + 1, n + 1 + m))
        mob = [summarise(tb, cfg) for tb in record_batch(cfg, SCENARIO, MobilIdmController(cfg), val, [True] * m)]
        vC, vI = float(np.mean([x["C"] for x in mob])), float(np.mean([x["ittc"] for x in mob]))
        out.append(f"## Most balanced robust plans on new perturbed starts (seeds {n + 1}..{n + m})\n")
        out.append("| controller | mean C | mean max ITTC | worst max ITTC | strict | criteria 1-4 of criteria.py | "
                   "C and ITTC below MOBIL's on the same start | worst-ITTC episode |\n|---|---|---|---|---|---|---|---|")
        out.append(f"| MOBIL+IDM | {vC:.4f} | {vI:.4f} | {max(x['ittc'] for x in mob):.4f} | "
                   f"{sum(strict(x, 'ahead') for x in mob)}/{m} (as ahead) | {sum(x['crit14'] for x in mob)}/{m} | - | - |")
        verdict = []
        for name, (u, _) in chosen.items():
            res = fams[name].run(np.repeat(u[None], m, axis=0), val, [True] * m)
            pC, pI = float(np.mean([x["C"] for x in res])), float(np.mean([x["ittc"] for x in res]))
            both = sum(x["C"] < y["C"] and x["ittc"] < y["ittc"] for x, y in zip(res, mob))
            w = max(res, key=lambda x: x["ittc"])
            out.append(f"| {name} | {pC:.4f} | {pI:.4f} | {w['ittc']:.4f} | {sum(strict(x, name) for x in res)}/{m} | "
                       f"{sum(x['crit14'] for x in res)}/{m} | {both}/{m} | {w['peak']}, crossing {w['t_cross']:.1f} s, "
                       f"dy {w['v2_dy']:+.1f} m |")
            verdict.append(f"- `{name}` ({fams[name].describe(u)}): criterion 6 on these starts "
                           f"{'holds' if pC < vC and pI < vI else 'fails'}: C {pct(pC, vC)}, ITTC {pct(pI, vI)} below "
                           "MOBIL+IDM's means.")
        out += [""] + verdict + [""]
    if chosen:
        out.append("## The chosen plans through LaneChangeEnv + record_episode (unperturbed start)\n")
        for name, (u, r) in chosen.items():
            s = summarise(record_episode(env, ScriptedPlan(cfg, name, fams[name].params(u)), 0, False), cfg)
            same = s["C"] == r["ep0"]["C"] and s["ittc"] == r["ep0"]["ittc"]
            out.append(f"- `{name}`: C {s['C']:.4f}, ITTC {s['ittc']:.4f}, peak {s['peak']}, crossing "
                       f"{s['t_cross']:.1f} s at dy {s['v2_dy']:+.1f} m, strict {strict(s, name)}, criteria 1-4 "
                       f"{s['crit14']} ({'identical to' if same else 'differs from'} record_batch)")
    out.append(f"\nTotal {time.time() - t0:.0f} s wall.")
    print("\n".join(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
