"""Table 4 and the report: the paper column is the paper's, intervals are right, every file is written."""

from __future__ import annotations

import csv
import math
import os
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from hybridlane.config import load_config, preset
from hybridlane.experiments import report
from hybridlane.experiments.paper_values import PAPER_TABLE4

# shared/ lies beside the repository (here and in CI's clone)
PAPER_TEX = Path(os.environ.get("HYBRIDLANE_PAPER_TEX",
                                Path(__file__).resolve().parents[2] / "shared" / "paper" / "pdqn-lane-change.tex"))
CONTROLLERS = ("mobil-idm", "pdqn-default", "pdqn-paper", "mpdqn-default")


def parse_paper_table4(tex: str) -> dict[str, dict[str, dict[int, float]]]:
    """Table 4 straight from the paper's LaTeX: {metric: {"mobil"|"pdqn": {scenario: value}}}."""
    body = tex[tex.index(r"\label{table:4}"):]
    body = body[: body.index(r"\end{tabular}")]
    out: dict[str, dict[str, dict[int, float]]] = {}
    metric = None
    for line in body.splitlines():
        cells = [c.strip() for c in line.replace(r"\\", "").split("&")]
        if len(cells) != 5:
            continue
        if cells[1] == "Scenario 1":
            metric = {"Comfort": "comfort", "Inverse-TTC": "max_inverse_ttc"}[cells[0]]
            continue
        family = {"MOBIL": "mobil", "P-DQN": "pdqn"}[cells[0]]
        out.setdefault(metric, {})[family] = {s: float(v) for s, v in zip((1, 2, 3, 4), cells[1:])}
    return out


def summary(comfort=1.0, ittc=0.1, lane_changes=1.0, speed=10.0, collisions=0, exits=0, episodes=101, spread=0.1):
    """A summary as contract 5 describes it."""
    def stat(m):
        return {"mean": m, "std": spread, "min": m - 2 * spread, "max": m + 2 * spread,
                "ci95_low": m - spread, "ci95_high": m + spread}
    return {"comfort": stat(comfort), "max_inverse_ttc": stat(ittc), "lane_changes": stat(lane_changes),
            "mean_speed": stat(speed), "collisions": collisions, "boundary_exits": exits, "episodes": episodes}


@pytest.fixture
def results():
    out = {}
    for s in (1, 2, 3, 4):
        out[("mobil-idm", s)] = summary(comfort=3.0, ittc=0.2, lane_changes=1.0, speed=11.0)
        out[("pdqn-default", s)] = [summary(comfort=c, ittc=0.05) for c in (0.5, 0.6, 0.7)]
        out[("pdqn-paper", s)] = summary(comfort=2.0, ittc=0.3, exits=80, lane_changes=0.0, speed=3.0)
        out[("mpdqn-default", s)] = summary(comfort=0.4, ittc=0.04)
    return out


@pytest.mark.skipif(not PAPER_TEX.exists(), reason=f"the paper's source is not at {PAPER_TEX}")
def test_paper_column_equals_the_papers_table4(results):
    paper = parse_paper_table4(PAPER_TEX.read_text())
    assert set(paper) == {"comfort", "max_inverse_ttc"} and paper["comfort"]["mobil"][1] == 3.712
    assert PAPER_TABLE4 == paper
    rows = report.table4_rows(results)
    assert len(rows) == 16
    for row in rows:
        family = {"mobil-idm": "mobil", "pdqn-default": "pdqn", "pdqn-paper": "pdqn"}.get(row["controller"])
        for metric in ("comfort", "max_inverse_ttc"):
            expected = None if family is None else paper[metric][family][row["scenario"]]
            assert row[f"{metric}_paper"] == expected, (row["controller"], row["scenario"], metric)


def test_rows_are_ordered_by_scenario_then_controller(results):
    rows = report.table4_rows(results)
    assert [(r["scenario"], r["controller"]) for r in rows[:4]] == [(1, c) for c in CONTROLLERS]
    assert [r["name"] for r in rows[:4]] == ["MOBIL+IDM", "P-DQN (default)", "P-DQN (paper)", "MP-DQN (default)"]


def test_one_seed_keeps_the_evaluations_interval(results):
    row = report.table4_rows(results, scenarios=[2], controllers=["mobil-idm"])[0]
    assert row["seeds"] == 1 and row["ci_over"] == "episodes" and row["episodes"] == 101
    assert (row["comfort"], row["comfort_ci95_low"], row["comfort_ci95_high"]) == pytest.approx((3.0, 2.9, 3.1))


def test_several_seeds_mean_and_student_t_interval(results):
    row = report.table4_rows(results, scenarios=[1], controllers=["pdqn-default"])[0]
    assert row["seeds"] == 3 and row["ci_over"] == "seeds" and row["episodes"] == 303
    half = 4.303 * 0.1 / math.sqrt(3)  # t_{0.975,2} * sd(0.5, 0.6, 0.7) / sqrt(3)
    assert row["comfort"] == pytest.approx(0.6)
    assert row["comfort_ci95_low"] == pytest.approx(0.6 - half, abs=1e-9)
    assert row["comfort_ci95_high"] == pytest.approx(0.6 + half, abs=1e-9)
    assert report.mean_ci95([4.0]) == (4.0, 4.0, 4.0)
    assert report.t_quantile_975(100) == 1.96


def test_counts_are_summed_and_rates_turned_into_counts():
    seeds = [summary(collisions=2, exits=1), summary(collisions=0, exits=3)]
    row = report.table4_rows({("pdqn-default", 1): seeds})[0]
    assert (row["collisions"], row["boundary_exits"]) == (2, 4)
    as_rates = summary()
    del as_rates["collisions"], as_rates["boundary_exits"]
    as_rates["collision"] = {"mean": 0.0, "std": 0.0, "min": 0.0, "max": 0.0, "ci95_low": 0.0, "ci95_high": 0.0}
    as_rates["boundary_exit"] = {"mean": 10 / 101, "std": 0.3, "min": 0.0, "max": 1.0, "ci95_low": 0, "ci95_high": 1}
    row = report.table4_rows({("pdqn-paper", 1): as_rates})[0]
    assert (row["collisions"], row["boundary_exits"]) == (0, 10)


def test_evaluation_results_are_accepted_by_their_summary():
    class Result:
        summary = summary(comfort=1.5)
    assert report.table4_rows({("mobil-idm", 3): Result()})[0]["comfort"] == 1.5


def test_write_table4(tmp_path, results):
    rows = report.table4_rows(results)
    csv_path, md_path = report.write_table4(rows, tmp_path / "out")
    with csv_path.open() as fh:
        read = list(csv.DictReader(fh))
    assert len(read) == 16 and list(read[0]) == list(report.CSV_COLUMNS)
    assert float(read[0]["comfort_paper"]) == PAPER_TABLE4["comfort"]["mobil"][1]
    assert read[3]["comfort_paper"] == ""  # MP-DQN: not in the paper
    md = md_path.read_text()
    assert "| MOBIL+IDM | 3.000 (2.900–3.100) [3.712] |" in md
    assert "[0.075]" in md and "| 1 | P-DQN (paper) | 1 | 101 | 0 | 80 |" in md
    assert not list((tmp_path / "out").glob(".*tmp"))


def test_comparison_rows(results):
    rows = report.table4_rows(results)
    comp = report.comparison_rows(rows)
    assert [c["scenario"] for c in comp] == [1, 2, 3, 4]
    assert all(c["comfort_lower"] and c["comfort_separated"] and c["max_inverse_ttc_lower"] for c in comp)
    assert all(c["agent_safe"] for c in comp)
    worse = report.comparison_rows(rows, agent="pdqn-paper")
    assert not any(c["max_inverse_ttc_lower"] or c["agent_safe"] for c in worse)


def test_config_differences_of_the_default_preset():
    diffs = {k: (v, p) for k, v, p in report.config_differences(preset("default"))}
    assert diffs["dynamics.decision_steps"] == (5, 1)
    assert diffs["reward.terminal_penalty"] == (-1000.0, 0.0)
    assert report.config_differences(preset("paper")) == []


def _fake_png(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"\x89PNG\r\n\x1a\n")
    return path


def test_write_report_writes_every_file(tmp_path, results):
    out = tmp_path / "results"
    rows = report.table4_rows(results)
    figures = {f"fig{n}": _fake_png(out / "figures" / f"fig{n}.png") for n in (5, 6, 7, 8, 9)}
    gifs = {"scenario 1, MOBIL+IDM": _fake_png(out / "gifs" / "s1-mobil-idm.gif")}
    configs = {"default": preset("default"), "paper": preset("paper")}
    paths = report.write_report(
        out, rows=rows, figures=figures, animations=gifs, configs=configs, seeds=[0, 1, 2],
        wall_times={"train": 125.0, "evaluate": 30.5}, quick=True, command="hybridlane reproduce --quick")
    assert paths == [out / "report.md", out / "report.html"]
    md = (out / "report.md").read_text()
    assert "**Quick run.**" in md and report.PLACEHOLDER in md
    for line in md.splitlines():  # every linked file exists, relative to the report
        for target in re.findall(r"\]\(([^)]+)\)", line):
            assert (out / target).exists(), target
    assert md.count("![") == 6  # five figures and the GIF
    assert "| **total** | **2:36 min** |" in md
    assert f"| cpu_count | {os.cpu_count()} |" in md
    # the exact configs read back
    blocks = re.findall(r"```toml\n(.*?)```", md, flags=re.S)
    assert len(blocks) == 2
    assert load_config(tomllib.loads(blocks[0])) == preset("default")
    assert load_config(tomllib.loads(blocks[1])) == preset("paper")
    html = (out / "report.html").read_text()
    assert html.startswith("<!DOCTYPE html>") and html.count("<img ") == 6 and "<table>" in html
    assert not list(out.glob(".*tmp"))


def test_report_carries_the_confirmation_and_no_banner_when_full(tmp_path, results):
    rows = report.table4_rows(results)
    report.write_report(tmp_path, rows=rows, quick=False, html_too=False,
                        paper_preset_confirmation="Our paper-preset runs left the road in 80 of 101 episodes.")
    md = (tmp_path / "report.md").read_text()
    assert "Quick run" not in md and report.PLACEHOLDER not in md
    assert "left the road in 80 of 101 episodes" in md
    assert "P-DQN (paper): 0 collisions and 80 boundary exits in 101 episodes" in md
    assert "- `dynamics.decision_steps` = 5 (paper: 1)" in md  # the default preset's departures, from Config
    assert not (tmp_path / "report.html").exists()


def test_report_lists_the_agent_criteria(tmp_path, results):
    rows = report.table4_rows(results)
    counts = {"passed": 21, "of": 21, "holds": True}
    crit = {"safe": counts, "lanes": {"passed": 19, "of": 21, "holds": False}, "no_lingering": counts,
            "v2": counts | {"ahead": 20, "behind": 1, "alongside": 0}, "time_gap": {"passed": None, "of": 21, "holds": None},
            "comparison": {"passed": None, "of": None, "holds": False, "comfort": 0.6, "baseline_comfort": 0.1,
                           "max_inverse_ttc": 0.4, "baseline_max_inverse_ttc": 0.1}}
    md = report.report_markdown(tmp_path, rows=rows, criteria=[{"controller": "mpdqn-default", "seed": 0,
                                                                "scenario": 2, "criteria": crit}])
    assert ("| mpdqn-default (seed 0) | 2 | 21/21 | **19/21** | 21/21 | 21/21 (20 ahead, 1 behind, 0 alongside) "
            "| – | **no** (C 0.6 vs 0.1, ITTC 0.4 vs 0.1) |") in md
    assert "## Agent criteria (issue 4)" not in report.report_markdown(tmp_path, rows=rows)


def test_markdown_to_html_subset():
    text = ("# T\n\npara **b** `x<y`\n\n| a | b |\n|---|---|\n| 1 | 2 |\n\n- one\n- two\n\n"
            "```\n<raw>\n```\n\n> quote\n\n![cap](f.png)\n")
    html = report.markdown_to_html(text, title="t")
    assert "<h1>T</h1>" in html and "<strong>b</strong>" in html and "<code>x&lt;y</code>" in html
    assert "<tr><th>a</th><th>b</th></tr><tr><td>1</td><td>2</td></tr>" in html
    assert "<ul><li>one</li><li>two</li></ul>" in html and "&lt;raw&gt;" in html
    assert "<blockquote>" in html and '<img alt="cap" src="f.png">' in html


def test_environment_info_names_versions_and_hardware():
    info = report.environment_info()
    assert info["numpy"] == np.__version__
    assert int(info["cpu_count"]) == os.cpu_count()
    assert info["cpu_model"]


def test_rows_from_the_evaluations_own_summary():
    """evaluate.summarise's format (as in summary.json): metrics under "metrics", counts under "counts"."""
    evaluate = pytest.importorskip("hybridlane.experiments.evaluate")
    from hybridlane.experiments.metrics import METRIC_NAMES

    def episode(i, comfort, ittc, collision=0.0, exit_=0.0):
        row = {name: 0.0 for name in METRIC_NAMES}
        row.update(episode=i, seed=i, perturbed=i > 0, comfort=comfort, max_inverse_ttc=ittc, collision=collision,
                   boundary_exit=exit_, lane_changes=1.0, mean_speed=10.0 + i, lane_change_times=[5.0])
        return row

    per = [episode(0, 9.0, 0.9, collision=1.0), episode(1, 1.0, 0.1), episode(2, 2.0, 0.2, exit_=1.0),
           episode(3, 3.0, 0.3, exit_=1.0)]
    summary = evaluate.summarise(per, "mobil-idm", 1, 3, 0, preset("paper"))
    row = report.table4_rows({("mobil-idm", 1): summary})[0]
    half = 4.303 * 1.0 / math.sqrt(3)  # perturbed comfort 1, 2, 3: sd 1
    assert row["comfort"] == pytest.approx(2.0)
    assert (row["comfort_ci95_low"], row["comfort_ci95_high"]) == pytest.approx((2.0 - half, 2.0 + half), abs=1e-3)
    assert row["mean_speed"] == pytest.approx(12.0)
    assert row["episodes"] == 4  # 3 perturbed + the unperturbed one
    assert (row["collisions"], row["boundary_exits"]) == (1, 2)  # the unperturbed collision counts too
    assert (row["comfort_unperturbed"], row["max_inverse_ttc_unperturbed"]) == (9.0, 0.9)
    # the same through JSON (NaN -> null), as a reproduce run would read summary.json back
    import json
    again = json.loads(json.dumps(evaluate._json_safe(summary)))
    assert report.table4_rows({("mobil-idm", 1): again})[0]["comfort"] == pytest.approx(2.0)


def test_read_evaluation_round_trip(tmp_path):
    """What evaluate.write_evaluation writes reads back into Table 4 rows and figures' inputs."""
    evaluate = pytest.importorskip("hybridlane.experiments.evaluate")
    from hybridlane.experiments import UsageError

    cfg = preset("paper")
    result = evaluate.evaluate(evaluate.make_controller("mobil-idm", 1, cfg), 1, 2, 0, cfg, progress=False)
    out = evaluate.write_evaluation(result, tmp_path / "eval")
    stored = report.read_evaluation(out)
    assert len(stored.per_episode) == 3 and stored.per_episode[0]["perturbed"] is False
    assert [e["max_inverse_ttc"] for e in stored.per_episode] == pytest.approx(
        [e["max_inverse_ttc"] for e in result.per_episode])
    np.testing.assert_array_equal(stored.tables[0].columns["y"], result.tables[0].columns["y"])
    live, back = report.table4_rows({("mobil-idm", 1): result})[0], report.table4_rows({("mobil-idm", 1): stored})[0]
    numeric = [k for k in report.CSV_COLUMNS if isinstance(live[k], (int, float))]
    assert "comfort" in numeric and "collisions" in numeric
    for k in numeric:
        assert back[k] == pytest.approx(live[k]), k
    (out / "summary.json").write_text("{not json")
    with pytest.raises(UsageError, match="summary.json"):
        report.read_evaluation(out)
    with pytest.raises(UsageError, match="missing"):
        report.read_evaluation(tmp_path / "nowhere")
