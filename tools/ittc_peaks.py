"""Where each episode's maximum inverse TTC (Eq. 30, Table 4's figure) comes from.

    python tools/ittc_peaks.py POLICY --scenario N [--episodes 50] [--seed 1000]

POLICY is anything ``hybridlane evaluate --policy`` takes, or ``mobil-idm``. Over the unperturbed
episode and N perturbed ones it finds each episode's peak (experiments/metrics.py's per-vehicle
series) and prints its vehicle, case (``lon``: closing along the road while |dx| < delta_1; ``lat``:
closing sideways while |dy| < delta_2), time, the centre distances and speeds there, then a count
of (vehicle, case) and the mean peak. docs/research-log.md ("The edges of Eq. 30 and R4's hurry") used it:
the agent's peaks sat just inside delta_1 and delta_2.
"""

from __future__ import annotations

import argparse
import collections
import sys

import numpy as np

from hybridlane.config import Config, preset
from hybridlane.experiments.evaluate import evaluate, make_controller, trained_config
from hybridlane.experiments.metrics import inverse_ttc_per_vehicle


def peak(table, cfg: Config) -> dict:
    """The episode's largest inverse TTC and where it is: vehicle, case, step values."""
    per = np.nan_to_num(inverse_ttc_per_vehicle(table, cfg), nan=np.inf)
    step, other = np.unravel_index(np.argmax(per), per.shape)
    x, y, vx, vy, t = (table.pivot(k)[step] for k in ("x", "y", "vx", "vy", "time"))
    dx, dy = x[0] - x[other + 1], y[0] - y[other + 1]
    lateral = (abs(dy) < cfg.reward.delta_2 and abs(dx) >= cfg.road.vehicle_width
               and np.isclose(per[step, other], -np.sign(dx) * (vx[0] - vx[other + 1]) / abs(dx)))
    return {"value": float(per[step, other]), "vehicle": f"V{other + 1}", "case": "lat" if lateral else "lon",
            "time": float(t[0]), "dx": float(dx), "dy": float(dy), "ego_vx": float(vx[0]),
            "dvy": float(vy[0] - vy[other + 1])}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("policy", metavar="POLICY", help="run directory, checkpoint, pretrained:sN or mobil-idm")
    parser.add_argument("--scenario", type=int, required=True, choices=(1, 2, 3, 4))
    parser.add_argument("--episodes", type=int, default=50, help="perturbed episodes (default 50)")
    parser.add_argument("--seed", type=int, default=1000, help="seed of the episodes' starts (default 1000)")
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.seed < 0:
        parser.error("--episodes must be at least 1 and --seed non-negative")
    controller = make_controller(args.policy, args.scenario, preset("default"))
    cfg = trained_config(controller, preset("default"))
    result = evaluate(controller, args.scenario, args.episodes, args.seed, cfg, progress=False, keep_tables=True)
    peaks = [peak(table, result.config) for table in result.tables]
    print("| episode | peak (1/s) | vehicle | case | t (s) | dx (m) | dy (m) | ego v_x (m/s) | dv_y (m/s) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for i, p in enumerate(peaks):
        print(f"| {i} | {p['value']:.3f} | {p['vehicle']} | {p['case']} | {p['time']:.1f} | {p['dx']:.2f} | "
              f"{p['dy']:.1f} | {p['ego_vx']:.2f} | {p['dvy']:.2f} |")
    counts = collections.Counter((p["vehicle"], p["case"]) for p in peaks)
    print(f"\nmean peak over the perturbed episodes {np.mean([p['value'] for p in peaks[1:]]):.3f} 1/s; "
          + ", ".join(f"{v} {c}: {n}" for (v, c), n in counts.most_common()))
    return 0


if __name__ == "__main__":
    from hybridlane.cli import run_tool

    sys.exit(run_tool(main, "ittc_peaks.py"))
