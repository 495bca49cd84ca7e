"""Planned reference manoeuvres for scenario 4: how low can C go while the time gap and the inverse TTC hold?

    python tools/s4_plan.py [--episodes 40] [--seed 1000] [--cap 0.09] [--jobs 2] [--reward CONFIG.toml ...]

Question (issue 4's criteria 5 and 6 together): in scenario 4 MOBIL+IDM never catches V4 (its settled time
gap fails in most episodes), and the agent that keeps the time gap has a higher comfort C (Eq. 29) than
MOBIL+IDM. Is there any manoeuvre that passes V2, changes to lane 2, settles behind V4 within
tau +-25% (criterion 5) and stays below MOBIL+IDM on both C and the max inverse TTC (Eq. 30)?

The other vehicles do not react to the ego (sim/traffic.py: constant speed, and V3/V4 on the shared
profile), so each start's leaders' trajectories are known in advance. Per start, this script plans the
ego with that knowledge (an oracle, not a controller anyone could deploy):

- lateral: a minimum-jerk move of the lane width from lane 1's centre, starting at ``t_c`` and lasting
  ``T`` (grids below; T >= 8.5 s keeps its peak |a_x| under Table 1's 0.3 m/s^2), held constant over
  each decision step as the agent's actions are;
- longitudinal: one acceleration per decision step (|a_y| <= 3 m/s^2, Table 1), the convex quadratic
  programme min sum(a_x^2 + a_y^2) (Eq. 29 up to the step count) subject to, at every physics step,
  the settled time gap (dy - d_s) / v within tau +-25% to V4 over the last 15 s (linear in y and v
  once multiplied by v), the longitudinal inverse TTC at most ``cap`` wherever |dx| < delta_1 (for a
  vehicle ahead, v - v_j <= cap (y_j - y)), the lateral case only where |dy| >= delta_2 whenever the
  lateral plan's closing ratio exceeds ``cap``, a body length of gap where the bodies overlap sideways,
  and at least a body length ahead of V2 at the crossing (criterion 4: not alongside).

Each plan's (t_c, T) is the best of the grid, and the plans are then replayed through the simulation
core as a batched controller (``record_batch``, decision step 0.5 s), so every number printed is
measured by experiments/metrics.py and experiments/criteria.py on the same starts as ``tools/criteria.py``
(the unperturbed start is left out of the means, as criterion 6's statistic leaves it out). A plan is an
upper bound on the best C at that cap: the lateral shape and the grid are choices, not optima.

``--reward CONFIG.toml`` (repeatable; a run's ``config.toml``, e.g. a refine stage's) then prints, per
reward, each weighted term's mean sum and the return of the plans, MOBIL+IDM and the policy on the same
perturbed starts (as tools/reward_terms.py): whether that reward ranks the planned manoeuvre first.
With ``--rank-against SPEC`` (repeatable: policies, checkpoints, ``mobil-idm``) it also solves, per reward,
the linear programme over the weights of R3, R4, the comfort term and the inverse-TTC term and the
terminal penalty (within ``WEIGHT_BOUNDS`` and ``PENALTY_BOUNDS``; every other weight and R3's floor as in
that reward) that maximises the smallest return margin of the plans over the policy and every SPEC. The terms are linear
in their weights, so this is exact for these controllers on these starts; a positive margin says that
such a reward ranks the plan first among them, not that training would find it.
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor

import numpy as np
from scipy.optimize import linprog, minimize

from hybridlane.config import Config, ConfigError, load_config, preset
from hybridlane.experiments.criteria import (LINGER_LIMIT_S, SETTLED_S, TIME_GAP_TOLERANCE, check_criteria,
                                             details_table)
from hybridlane.experiments.evaluate import evaluate, make_controller
from hybridlane.experiments.checks import V2_INDEX as V2
from hybridlane.sim.rewards import TERM_NAMES, weight_vector

SCENARIO = 4
LEADER = 4  # V4, the leader in lane 2 the ego settles behind
EDGE = 0.01  # kept off the criteria's bounds, so that float rounding does not fail them
GAP_BAND = (1 - TIME_GAP_TOLERANCE + EDGE, 1 + TIME_GAP_TOLERANCE - EDGE)  # times tau (criterion 5)
DURATIONS = (8.5, 10.0, 12.0)  # s, lateral move T
START_STEP = 1.0  # s, grid of t_c
CROSS_BY = LINGER_LIMIT_S - 0.5  # s, the crossing (t_c + T / 2) no later than this (criterion 3)
# --rank-against: the weights the linear programme may choose, (low, high); default preset 0.5, 3, 0.3, 0,
# and reward.terminal_penalty (raw units, once per collision or exit; default -1000)
WEIGHT_BOUNDS = {"car_following": (0.1, 5.0), "lane_keeping": (0.3, 3.0), "comfort": (0.0, 30.0),
                 "inverse_ttc": (0.0, 600.0)}
PENALTY_BOUNDS = (-20000.0, -1000.0)


def lateral_plan(x0: float, width: float, tc: float, duration: float, n_steps: int, cfg: Config):
    """Per physics step lateral accelerations [n] (held per decision step) and the positions [n + 1]."""
    dt, ds = cfg.dynamics.dt, cfg.dynamics.decision_steps
    t_mid = (np.arange(n_steps) // ds * ds + ds / 2) * dt  # the decision step's midpoint
    s = (t_mid - tc) / duration
    inside = (s > 0) & (s < 1)
    acc = np.where(inside, width / duration**2 * (60 * s - 180 * s**2 + 120 * s**3), 0.0)
    vx, x = np.zeros(n_steps + 1), np.full(n_steps + 1, x0)
    for k in range(n_steps):  # Eq. 3-4
        x[k + 1] = x[k] + vx[k] * dt + 0.5 * acc[k] * dt * dt
        vx[k + 1] = vx[k] + acc[k] * dt
    return acc, x, vx


def horizon_maps(n: int, cfg: Config) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For n physics steps and one command per decision step u [m]: ``hold`` [n, m] (a = hold @ u), and
    the maps [n + 1, m] from u to v_k - v_0 and to y_k - y_0 - v_0 t_k (Eq. 3-4)."""
    dt, ds = cfg.dynamics.dt, cfg.dynamics.decision_steps
    m = -(-n // ds)
    hold = np.kron(np.eye(m), np.ones((ds, 1)))[:n]  # a_k = u_(k // ds)
    lv = np.vstack([np.zeros((1, n)), dt * np.tril(np.ones((n, n)))])  # v_k - v_0 over a_0..a_(n-1)
    ly = np.vstack([np.zeros((1, n)), np.tril(np.ones((n, n)))]) @ (lv[:-1] * dt + 0.5 * dt * dt * np.eye(n))
    return hold, lv @ hold, ly @ hold


def time_gap_rows(traffic, maps, cfg: Config, share: float) -> tuple[np.ndarray, np.ndarray]:
    """(G [n + 1, m], g [n + 1]) with share tau v - (dy - d_s) = G u + g at every step: linear in the commands u
    (the time gap to V4 is share tau where this is 0)."""
    _, vu, yu = maps
    Y, VY = traffic[1], traffic[3]
    t = np.arange(Y.shape[0]) * cfg.dynamics.dt
    v0, y0 = VY[0, 0], Y[0, 0]
    gap_to = Y[:, LEADER] - cfg.reward.standstill_distance
    target = share * cfg.reward.tau
    return yu + target * vu, y0 + v0 * t + target * v0 - gap_to


def longitudinal_constraints(traffic, x: np.ndarray, vx: np.ndarray, settled: np.ndarray, cfg: Config, cap: float,
                             band: tuple[float, float] | None = GAP_BAND, passes_v2: bool = True,
                             crossing: int | None = None, margins: tuple[float, float] = (0.0, 0.0),
                             maps: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
                             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The programme's constraints ``a_mat @ u + b_vec >= 0`` from the first row of ``traffic`` (X, Y, VX, VY
    [n + 1, N], the ego's column 0 giving its start) over the rest, the ego's lateral path ``x``, ``vx``
    [n + 1] and the settled steps ``settled`` [n + 1]. ``band`` (times tau; None: no time-gap constraint),
    ``passes_v2`` (V2 is passed, else it stays ahead) and ``crossing`` (the step whose ego must be a body
    length ahead of V2; None: none). ``margins`` (m) widen Eq. 30's cases: the longitudinal one counts to
    delta_1 + margins[0], the lateral one is kept beyond delta_2 + margins[1] (as the refine stages'
    ``reward.inverse_ttc_delta_*_margin``), so that a controller a little off the plan meets no edge.
    ``maps``: ``horizon_maps`` for this n, if already made (they depend on n alone). Returns (a_mat, b_vec, hold)."""
    X, Y, VX, VY = traffic
    rc, road = cfg.reward, cfg.road
    n = Y.shape[0] - 1
    t = np.arange(n + 1) * cfg.dynamics.dt
    maps = horizon_maps(n, cfg) if maps is None else maps
    hold, vu, yu = maps
    v0, y0 = VY[0, 0], Y[0, 0]
    vb, yb = np.full_like(t, v0), y0 + v0 * t
    rows, rhs = [], []

    def need(a, b, mask):  # a @ u + b >= 0 where mask
        rows.append(a[mask])
        rhs.append(b[mask])

    if band is not None:
        g_lo, g0_lo = time_gap_rows(traffic, maps, cfg, band[0])
        g_hi, g0_hi = time_gap_rows(traffic, maps, cfg, band[1])
        need(-g_lo, -g0_lo, settled)  # (dy - d_s) >= lo tau v
        need(g_hi, g0_hi, settled)  # (dy - d_s) <= hi tau v
    for j in range(1, Y.shape[1]):
        adx = np.abs(x - X[:, j])
        lon_band, overlap = adx < rc.delta_1 + margins[0], adx < road.vehicle_width
        closing_x = -np.sign(x - X[:, j]) * (vx - VX[:, j])
        lat_hot = (closing_x > cap * np.maximum(adx, 1e-9)) & (adx >= road.vehicle_width)
        if j == V2 and passes_v2:  # the ego passes V2 first: ahead of it wherever they interact
            need(cap * yu + vu, cap * (yb - Y[:, j]) + vb - VY[:, j], lon_band)  # v_j - v <= cap (y - y_j)
            need(yu, yb - Y[:, j] - road.vehicle_length, overlap)
            need(yu, yb - Y[:, j] - rc.delta_2 - margins[1] - EDGE, lat_hot)
        else:  # V1, V3, V4 (and an unpassed V2) stay ahead
            need(-(cap * yu + vu), cap * (Y[:, j] - yb) - vb + VY[:, j], lon_band)
            need(-yu, Y[:, j] - yb - road.vehicle_length, overlap)
            need(-yu, Y[:, j] - yb - rc.delta_2 - margins[1] - EDGE, lat_hot)
    if crossing is not None:
        need(yu[crossing : crossing + 1], np.atleast_1d(yb[crossing] - Y[crossing, V2] - road.vehicle_length - 0.5),
             np.ones(1, bool))
    return np.vstack(rows), np.concatenate(rhs), hold


def solve_longitudinal(a_mat: np.ndarray, b_vec: np.ndarray, hold: np.ndarray, lat_cost: float, cfg: Config,
                       warm: np.ndarray | None = None, tracking: tuple[np.ndarray, np.ndarray, float] | None = None):
    """min (sum (hold @ u)^2 + lat_cost) / n [+ w mean (G u + g)^2] s.t. a_mat @ u + b_vec >= 0, |u| <= Table 1's
    bound; ``tracking`` = (G, g, w) adds the soft term. Returns (cost, u), or None when infeasible (an LP
    feasibility check first: HiGHS is much faster than SLSQP at saying no)."""
    n, m = hold.shape
    limit = cfg.dynamics.longitudinal_accel_bound
    if len(b_vec) and linprog(np.zeros(m), A_ub=-a_mat, b_ub=b_vec, bounds=(-limit, limit), method="highs").status != 0:
        return None
    g_mat, g_vec, w = tracking if tracking is not None else (np.zeros((0, m)), np.zeros(0), 0.0)
    ns = max(len(g_vec), 1)
    res = minimize(lambda u: (np.sum((hold @ u) ** 2) + lat_cost) / n + w * np.sum((g_mat @ u + g_vec) ** 2) / ns,
                   np.zeros(m) if warm is None else warm,
                   jac=lambda u: 2 * hold.T @ (hold @ u) / n + 2 * w * g_mat.T @ (g_mat @ u + g_vec) / ns,
                   method="SLSQP", bounds=[(-limit, limit)] * m,
                   constraints=[{"type": "ineq", "fun": lambda u: a_mat @ u + b_vec, "jac": lambda u: a_mat}],
                   options={"maxiter": 400, "ftol": 1e-10})
    if not res.success or (len(b_vec) and (a_mat @ res.x + b_vec).min() <= -1e-6):
        return None
    return float(res.fun), res.x.copy()


def plan_episode(args) -> tuple[float, float, float, np.ndarray, np.ndarray] | None:
    """The best (cost, t_c, T, a_y per decision, a_x per physics step) over the grid, or None if none is feasible."""
    table_arrays, cfg, cap = args
    X = table_arrays[0]
    n = X.shape[0] - 1
    t = np.arange(n + 1) * cfg.dynamics.dt
    settled = t >= t[-1] - SETTLED_S
    maps = horizon_maps(n, cfg)  # the same for every lateral move
    best = None
    for duration in DURATIONS:
        for tc in np.arange(0.0, CROSS_BY - duration / 2 + 1e-9, START_STEP):
            ax, x, vx = lateral_plan(X[0, 0], cfg.road.lane_width, tc, duration, n, cfg)
            crossing = int(np.argmax(x >= cfg.road.lane_width))
            a_mat, b_vec, hold = longitudinal_constraints(table_arrays, x, vx, settled, cfg, cap, crossing=crossing,
                                                          maps=maps)
            found = solve_longitudinal(a_mat, b_vec, hold, float(ax @ ax), cfg)
            if found is not None and (best is None or found[0] < best[0]):
                best = (found[0], float(tc), float(duration), found[1], ax)
    return best


class PlannedManoeuvre:
    """Replays one plan per episode: (a_x, a_y) per physics step, held per decision step by construction."""

    def __init__(self, cfg: Config, lateral: list[np.ndarray], longitudinal: list[np.ndarray]):
        self.decision_steps = cfg.dynamics.decision_steps
        self.dt, self.eps = cfg.dynamics.dt, cfg.dynamics.keep_lane_tolerance
        self.lateral, self.longitudinal = lateral, longitudinal

    def reset_batch(self, num_envs: int) -> None:
        if num_envs != len(self.lateral):
            raise ValueError(f"{num_envs} environments for {len(self.lateral)} plans")

    def act_batch(self, obs, vehicles):
        step = np.rint(np.asarray(vehicles["t"], float).reshape(-1) / self.dt).astype(int)
        a_x = np.array([lat[min(s, lat.size - 1)] for lat, s in zip(self.lateral, step)])
        a_y = np.array([lon[min(s // self.decision_steps, lon.size - 1)] for lon, s in zip(self.longitudinal, step)])
        k = np.where(a_x > self.eps, 2, np.where(a_x < -self.eps, 0, 1))  # Table 1 never alters a command
        return k.astype(np.int64), np.stack((a_x, a_y), axis=1)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=40, help="perturbed starts (default 40)")
    parser.add_argument("--seed", type=int, default=1000, help="seed of the starts (default 1000, as criteria.py)")
    parser.add_argument("--cap", type=float, default=0.09, help="the plans' inverse-TTC cap, 1/s (default 0.09)")
    parser.add_argument("--jobs", type=int, default=2, help="processes planning the starts (default 2)")
    parser.add_argument("--policy", default="pretrained:s4", help="a policy shown beside them (default pretrained:s4)")
    parser.add_argument("--reward", action="append", default=[], metavar="CONFIG.toml",
                        help="a config whose reward the three controllers are scored under (repeatable)")
    parser.add_argument("--rank-against", action="append", default=[], metavar="SPEC",
                        help="with --reward: the weights that rank the plans first against these too (repeatable)")
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.seed < 0 or args.cap <= 0 or args.jobs < 1:
        parser.error("--episodes and --jobs must be at least 1, --seed non-negative and --cap positive")
    cfg = preset("default")
    try:  # a bad file fails here, before the planning
        rewards = {path: load_config(path) for path in args.reward}
    except ConfigError as exc:
        parser.error(str(exc))
    mobil = evaluate(make_controller("mobil-idm", SCENARIO, cfg), SCENARIO, args.episodes, args.seed, cfg,
                     progress=False, keep_tables=True, name="mobil-idm")
    work = [((tb.pivot("x"), tb.pivot("y"), tb.pivot("vx"), tb.pivot("vy")), cfg, args.cap) for tb in mobil.tables]
    with ProcessPoolExecutor(args.jobs) as pool:
        plans = list(pool.map(plan_episode, work))
    missing = [i for i, p in enumerate(plans) if p is None]
    if missing:
        print(f"no feasible plan on episodes {missing}: they keep a zero command (and will fail)")
    steps = [tb.pivot("y").shape[0] - 1 for tb in mobil.tables]
    lateral = [p[4] if p else np.zeros(s) for p, s in zip(plans, steps)]
    longitudinal = [p[3] if p else np.zeros(s) for p, s in zip(plans, steps)]
    planned = evaluate(PlannedManoeuvre(cfg, lateral, longitudinal), SCENARIO, args.episodes, args.seed, cfg,
                       progress=False, keep_tables=True, name="plan")
    result = check_criteria(planned, mobil, SCENARIO, planned.config)
    chosen = [(p[1], p[2]) for p in plans if p]
    print(f"Scenario 4, planned manoeuvres (inverse-TTC cap {args.cap:g} 1/s) on the unperturbed start and "
          f"{args.episodes} perturbed (seed {args.seed}); lateral move start t_c {min(c[0] for c in chosen):g}-"
          f"{max(c[0] for c in chosen):g} s, duration {sorted({c[1] for c in chosen})} s\n")
    print(details_table(result))
    policy = make_controller(args.policy, SCENARIO, cfg)
    theirs = evaluate(policy, SCENARIO, args.episodes, args.seed, getattr(policy, "config", cfg), progress=False,
                      name=args.policy)
    print("\nMeans over the perturbed starts: C (Eq. 29) and max inverse TTC (Eq. 30)\n")
    print("| controller | C | max inverse TTC |\n|---|---|---|")
    for name, res in (("plan", planned), ("mobil-idm", mobil), (args.policy, theirs)):
        met = res.summary["metrics"]
        print(f"| {name} | {met['comfort']['mean']:.3f} | {met['max_inverse_ttc']['mean']:.3f} |")
    for path, reward in rewards.items():
        print(f"\nUnder the reward of {path}: each weighted term's mean sum over the perturbed starts, "
              "and the return\n")
        print("| controller | " + " | ".join(TERM_NAMES) + " | return |\n|---|" + "---|" * (len(TERM_NAMES) + 1))
        raw = {}  # controller -> (unweighted term sums [terms], episodes ending in a collision or an exit: fraction)
        others = [("mobil-idm", make_controller("mobil-idm", SCENARIO, reward)), (args.policy, policy)]
        others += [(spec, make_controller(spec, SCENARIO, reward)) for spec in args.rank_against]
        weights = weight_vector(reward)
        for name, controller in [("plan", PlannedManoeuvre(reward, lateral, longitudinal))] + others:
            res = evaluate(controller, SCENARIO, args.episodes, args.seed, reward, progress=False, keep_tables=True)
            terms = np.mean([[np.nansum(tb.pivot(f"reward_{term}")[1:, 0]) for term in TERM_NAMES]
                             for tb in res.tables[1:]], axis=0)
            ret = np.mean([row["return"] for row in res.per_episode[1:]])
            raw[name] = (terms, np.mean([max(row["collision"], row["boundary_exit"]) for row in res.per_episode[1:]]))
            print(f"| {name} | " + " | ".join(f"{v:.0f}" for v in terms * weights) + f" | {ret:.0f} |")
        if args.rank_against:
            print(rank_weights(raw, weights))
    return 0


def rank_weights(raw: dict[str, tuple[np.ndarray, float]], weights: np.ndarray) -> str:
    """The LP of ``--rank-against``: the weights in WEIGHT_BOUNDS and the terminal penalty in PENALTY_BOUNDS
    maximising the smallest margin of the plans' mean return over each other controller's."""
    free = [TERM_NAMES.index(name) for name in WEIGHT_BOUNDS]
    fixed = np.array(weights, float)
    fixed[free] = 0.0
    plan_terms, plan_failed = raw["plan"]
    rows, rhs = [], []
    for name, (terms, failed) in raw.items():
        if name == "plan":
            continue
        diff = plan_terms - terms  # margin = diff[free] @ w + (plan_failed - failed) p + diff @ fixed >= m
        rows.append(np.concatenate([-diff[free], [failed - plan_failed, 1.0]]))
        rhs.append(diff @ fixed)
    res = linprog(np.append(np.zeros(len(free) + 1), -1.0), A_ub=np.array(rows), b_ub=np.array(rhs),
                  bounds=list(WEIGHT_BOUNDS.values()) + [PENALTY_BOUNDS, (None, None)], method="highs")
    chosen = ", ".join(f"{name} {w:.3g}" for name, w in zip(list(WEIGHT_BOUNDS) + ["terminal_penalty"], res.x[:-1]))
    verdict = "ranks the plans first" if res.x[-1] > 0 else "cannot rank the plans first"
    return (f"\nWeights within {WEIGHT_BOUNDS}, terminal penalty within {PENALTY_BOUNDS}, that maximise the plans' "
            f"smallest return margin over the others: {chosen}; margin {res.x[-1]:.0f} (that reward {verdict})")


if __name__ == "__main__":
    from hybridlane.cli import run_tool

    sys.exit(run_tool(main, "s4_plan.py"))
