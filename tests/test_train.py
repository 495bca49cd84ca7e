"""Training runs (contract 6): files, determinism, resume, Ctrl-C, errors, the greedy success check, the CLI."""

from __future__ import annotations

import csv

import jax
import numpy as np
import pytest

from hybridlane.agents import enable_compilation_cache, load_policy
from hybridlane.config import ConfigError, load_config, preset, to_dict, with_overrides
from hybridlane.experiments import UsageError
from hybridlane.experiments import train as train_module
from hybridlane.experiments.checks import EXAM_NAME, EXPECTED_LANES, episode_success, greedy_episode
from hybridlane.experiments.train import train

# A tiny, quick configuration: a short section (episodes of ~15 decisions), small networks.
TINY = [
    "road.section_length=120", "train.num_envs=4", "agent.learning_starts=32", "agent.batch_size=16",
    "agent.hidden_size=16", "agent.conv_features=4", "train.updates_per_call=4", "train.eval_every=4",
    "train.checkpoint_every=4", "agent.replay_size=4000",
    "train.exam_episodes=0",  # the default's exam would make policy.msgpack its winner; the exam's own tests set it
]
VOLATILE = {"wall_s", "updates_per_s"}

enable_compilation_cache()  # the compiled agent functions survive between test runs


@pytest.fixture(scope="module")
def tiny():
    return with_overrides(preset("default"), TINY)


def scalars(run_dir):
    with open(run_dir / "scalars.csv", newline="") as fh:
        return [{k: v for k, v in r.items() if k not in VOLATILE} for r in csv.DictReader(fh)]


def leaves(tree):
    return [np.asarray(a) for a in jax.tree.leaves(tree)]


def test_run_directory_and_determinism(tiny, tmp_path):
    a = train(tiny, 1, "mpdqn", 3, tmp_path / "a", episodes=8, progress=False)
    b = train(tiny, 1, "mpdqn", 3, tmp_path / "b", episodes=8, progress=False)
    for name in ("config.toml", "run.json", "scalars.csv", "checkpoint.msgpack", "policy.msgpack"):
        assert (a / name).is_file(), name
    # The exact config is recorded (algo included) and reads back equal.
    stored = load_config(a / "config.toml")
    assert stored.agent.algo == "mpdqn" and to_dict(stored) == to_dict(tiny) | {"agent": to_dict(stored)["agent"]}
    rows = scalars(a)
    assert [int(r["episode"]) for r in rows] == list(range(1, 9))
    assert {"return", "term_lane_keeping", "length", "collision", "boundary_exit", "epsilon", "critic_loss",
            "actor_loss", "greedy_success"} <= set(rows[0])
    assert rows[3]["greedy_success"] in ("0", "1") and rows[0]["greedy_success"] == ""
    assert float(rows[-1]["updates"]) > 0  # it learned something
    assert rows == scalars(b)  # same seed, same episodes
    for x, y in zip(leaves(load_policy(a).actor_params), leaves(load_policy(b).actor_params)):
        np.testing.assert_array_equal(x, y)
    c = train(tiny, 1, "mpdqn", 4, tmp_path / "c", episodes=4, progress=False)
    assert scalars(c)[0]["return"] != rows[0]["return"] or scalars(c)[3]["critic_loss"] != rows[3]["critic_loss"]


def test_draw_seed_trains_anew_on_the_runs_check_and_exam_starts(tiny, tmp_path):
    """train.draw_seed: the networks, exploration, replay and the training episodes' starts come from it, the
    checks' and the exam's starts from the run's seed; at the run's own seed it is the default run."""
    cfg = with_overrides(tiny, ["train.check_episodes=2", "train.check_success=lanes", "train.exam_episodes=2",
                                "train.failed_start_share=0.5"])  # scalars.csv then names each episode's start

    def run(name, seed, extra=()):
        return train(with_overrides(cfg, list(extra)), 1, "pdqn", seed, tmp_path / name, episodes=8, progress=False)

    base, same, drawn, seed_5 = run("base", 0), run("same", 0, ["train.draw_seed=0"]), \
        run("drawn", 0, ["train.draw_seed=5"]), run("seed-5", 5)
    assert scalars(same) == scalars(base)

    def training(r):  # what the training episodes did, not the checks
        return [(row["start_seed"], row["return"], row["critic_loss"]) for row in scalars(r)]

    assert training(drawn) == training(seed_5) and training(drawn) != training(base)
    exam_starts = [json_load(r / EXAM_NAME)["seeds"] for r in (base, drawn, seed_5)]
    assert exam_starts[1] == exam_starts[0] != exam_starts[2]
    with pytest.raises(ConfigError, match="draw_seed"):
        with_overrides(cfg, ["train.draw_seed=-2"])


EXAM_OF_THE_MEAN = ["train.check_episodes=2", "train.check_success=lanes", "train.exam_episodes=2",
                    "train.exam_average_from=0.3"]  # the mean of the checks from episode 4 on, in 8 or 12 episodes


@pytest.mark.parametrize("extra", [[], ["train.policy_average_rate=0.05"], EXAM_OF_THE_MEAN,
                                   ["train.failed_start_share=0.5"], ["train.baseline_share=0.25"]],
                         ids=["online", "averaged", "exam-of-the-mean", "failed-starts", "baseline-episodes"])
def test_resume_repeats_the_uninterrupted_run(tiny, tmp_path, extra):
    cfg = with_overrides(tiny, extra)  # averaged, exam of the mean: the checkpoint carries the average or the sum
    full = train(cfg, 1, "pdqn", 0, tmp_path / "full", episodes=12, progress=False)
    part = train(cfg, 1, "pdqn", 0, tmp_path / "part", episodes=8, progress=False)
    part = train(cfg, 1, "pdqn", 0, part, episodes=12, resume=True, progress=False)
    assert scalars(part) == scalars(full)
    p_full, p_part = load_policy(full), load_policy(part)
    for x, y in zip(leaves((p_full.actor_params, p_full.critic_params)), leaves((p_part.actor_params, p_part.critic_params))):
        np.testing.assert_array_equal(x, y)
    obs = np.random.default_rng(0).normal(size=(6, 24)).astype(np.float32)
    for x, y in zip(p_full.act_batch(obs), p_part.act_batch(obs)):
        np.testing.assert_array_equal(x, y)
    if extra == EXAM_OF_THE_MEAN:  # the mean's sum went through the checkpoint
        assert json_load(part / EXAM_NAME)["candidates"][-1]["average_of"] == [4, 8, 12]
        m_full, m_part = (load_policy(r / "candidates" / "average.msgpack") for r in (full, part))
        for x, y in zip(leaves(m_full.actor_params), leaves(m_part.actor_params)):
            np.testing.assert_array_equal(x, y)


def test_ctrl_c_checkpoints_and_resumes(tiny, tmp_path, monkeypatch):
    class StopAfterFirstRound(train_module._Stop):
        def __enter__(self):
            self.requested = True  # as if Ctrl-C came during the first round
            return self

    monkeypatch.setattr(train_module, "_Stop", StopAfterFirstRound)
    with pytest.raises(KeyboardInterrupt):
        train(tiny, 1, "pdqn", 1, tmp_path / "r", episodes=8, progress=False)
    assert len(scalars(tmp_path / "r")) == 4  # one round of num_envs = 4 episodes, then the checkpoint
    assert load_policy(tmp_path / "r").episode == 4
    monkeypatch.undo()
    train(tiny, 1, "pdqn", 1, tmp_path / "r", episodes=8, resume=True, progress=False)
    assert len(scalars(tmp_path / "r")) == 8


def test_signal_handler_first_asks_then_interrupts():
    stop = train_module._Stop()
    stop._handle(2, None)
    assert stop.requested
    with pytest.raises(KeyboardInterrupt):
        stop._handle(2, None)


def test_run_errors_are_usage_errors(tiny, tmp_path):
    run = train(tiny, 1, "pdqn", 0, tmp_path / "r", episodes=4, progress=False)
    with pytest.raises(UsageError, match="already holds a run"):
        train(tiny, 1, "pdqn", 0, run, episodes=4, progress=False)
    with pytest.raises(UsageError, match=r"config differs .* agent.gamma \([0-9.]+, not 0.5\)"):  # stored, asked
        train(with_overrides(tiny, ["agent.gamma=0.5"]), 1, "pdqn", 0, run, episodes=8, resume=True, progress=False)
    with pytest.raises(UsageError, match="seed"):
        train(tiny, 1, "pdqn", 5, run, episodes=8, resume=True, progress=False)
    with pytest.raises(UsageError, match="nothing to resume"):
        train(tiny, 1, "pdqn", 0, tmp_path / "empty", resume=True, progress=False)
    (run / "checkpoint.msgpack").write_bytes(b"\x00broken")
    with pytest.raises(UsageError) as err:
        train(tiny, 1, "pdqn", 0, run, episodes=8, resume=True, progress=False)
    assert "corrupt" in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(UsageError, match="algo"):
        train(tiny, 1, "dqn", 0, tmp_path / "x", progress=False)


def test_episode_success_rules():
    cfg = preset("default")
    good = {"collision": False, "boundary_exit": False, "lanes": (2,), "final_lane": 2, "final_ideal_lane": 2,
            "final_offset": 0.1}
    assert episode_success(good, 1, cfg)
    assert not episode_success(good | {"final_offset": 0.31}, 1, cfg)  # not centred within 0.3 m
    assert not episode_success(good | {"collision": True}, 1, cfg)
    assert not episode_success(good | {"lanes": (2, 1, 2)}, 1, cfg)  # an extra change
    assert not episode_success(good | {"final_ideal_lane": 1}, 1, cfg)
    assert not episode_success(good, 3, cfg)  # scenario 3 needs two changes
    assert episode_success(good | {"lanes": (2, 1), "final_lane": 1, "final_ideal_lane": 1}, 3, cfg)
    assert EXPECTED_LANES[2] == EXPECTED_LANES[4] == (2,)


class KeepLane:
    decision_steps = None

    def reset(self):
        pass

    def act(self, obs, info):
        return 1, np.zeros(2)


def test_greedy_episode_of_a_lane_keeper():
    """Keeping lane 1 at 5 m/s behind V1: no change, lane 2 ideal the whole time (Eq. 7), so no success."""
    cfg = with_overrides(preset("default"), ["road.section_length=150"])
    out = greedy_episode(KeepLane(), 1, cfg)
    assert out["lanes"] == () and out["ahead_of_v2"] is None and not out["collision"]
    assert out["final_lane"] == 1 and out["final_ideal_lane"] == 2 and not out["success"]
    episode_time = out["length"] * cfg.dynamics.decision_steps * cfg.dynamics.dt
    assert out["linger_s"] == pytest.approx(episode_time, abs=1e-6)
    assert out["final_offset"] == pytest.approx(cfg.road.lane_width, abs=1e-6)


def test_cli_train_and_errors(tmp_path, capsys):
    from hybridlane.cli import main

    out = tmp_path / "cli"
    args = ["train", "--scenario", "1", "--algo", "pdqn", "--seed", "0", "--out", str(out), "--episodes", "4",
            "--no-progress"] + [x for item in TINY for x in ("--set", item)]
    assert main(args) == 0
    assert load_policy(out).scenario == 1
    assert main(args) == 2  # exists, no --resume
    assert "already holds a run" in capsys.readouterr().err
    assert main(["train", "--scenario", "1", "--out", str(out), "--resume", "--episodes", "8", "--no-progress"]) == 0
    assert len(scalars(out)) == 8  # resumed with the run's own config
    assert main(args[:-2 * len(TINY)] + ["--set", "agent.gamma=2"]) == 2
    assert "agent.gamma" in capsys.readouterr().err
    # scenario 3 under `default`: --episodes is the budget of the scenario-1 start too
    s3 = tmp_path / "cli3"
    assert main(["train", "--scenario", "3", "--seed", "0", "--out", str(s3), "--episodes", "4", "--no-progress"]
                + [x for item in TINY for x in ("--set", item)]) == 0
    assert len(scalars(s3 / "from-s1")) == 4 and len(scalars(s3)) == 4


def test_resume_adds_columns_that_appeared_since(tiny, tmp_path):
    """A run resumed by a newer hybridlane may log more columns (a new reward term): the file keeps one header."""
    run = train(tiny, 1, "pdqn", 0, tmp_path / "r", episodes=4, progress=False)
    with open(run / "scalars.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    fields = [f for f in rows[0] if f != "greedy_linger_s"]  # as if this column did not exist before
    with open(run / "scalars.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fields, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    train(tiny, 1, "pdqn", 0, run, episodes=8, resume=True, progress=False)
    with open(run / "scalars.csv", newline="") as fh:
        after = list(csv.DictReader(fh))
    assert len(after) == 8 and "greedy_linger_s" in after[0]
    assert after[0]["greedy_linger_s"] == "" and after[7]["greedy_linger_s"] != ""


@pytest.mark.parametrize("perturb", [False, True])
def test_perturb_starts_reaches_the_training_env(tiny, tmp_path, monkeypatch, perturb):
    from hybridlane.envs import LaneChangeVectorEnv

    seen = []
    original = LaneChangeVectorEnv.reset

    def spy(self, *, seed=None, options=None):
        obs, info = original(self, seed=seed, options=options)
        seen.append(bool(self._perturb.all()))
        return obs, info

    monkeypatch.setattr(LaneChangeVectorEnv, "reset", spy)
    cfg = with_overrides(tiny, [f"train.perturb_starts={str(perturb).lower()}"])
    train(cfg, 1, "pdqn", 0, tmp_path / "r", episodes=4, progress=False)
    assert seen == [perturb]


def test_keep_best_keeps_the_best_checks_policy_and_survives_resume(tiny, tmp_path):
    """With train.keep_best the run's policy is the one of the check with the highest score
    (successes over check_episodes, then mean return, the later on ties), read off scalars.csv;
    the training itself is the same as without it; a resumed run keeps the best found before."""
    from hybridlane.agents.checkpoint import POLICY_FORMAT, read_msgpack

    cfg = with_overrides(tiny, ["train.keep_best=true", "train.check_episodes=3", "train.check_success=lanes"])
    run = train(cfg, 1, "mpdqn", 5, tmp_path / "best", episodes=24, progress=False)
    rows = scalars(run)
    checks = [r for r in rows if r["check_successes"] != ""]
    assert len(checks) == 6 and all(0 <= int(r["check_successes"]) <= 3 for r in checks)
    best = max(checks, key=lambda r: (int(r["check_successes"]), float(r["check_mean_return"]), int(r["episode"])))
    policy = read_msgpack(run / "policy.msgpack", POLICY_FORMAT)
    assert policy["episode"] == int(best["episode"])
    assert read_msgpack(run / "best_policy.msgpack", POLICY_FORMAT)["episode"] == int(best["episode"])
    # the checks' extra episodes do not change training: the same returns as a run without them
    plain = train(tiny, 1, "mpdqn", 5, tmp_path / "plain", episodes=24, progress=False)
    assert [r["return"] for r in rows] == [r["return"] for r in scalars(plain)]
    # resumed in two halves: the same best policy
    half = train(cfg, 1, "mpdqn", 5, tmp_path / "half", episodes=12, progress=False)
    half = train(cfg, 1, "mpdqn", 5, half, episodes=24, resume=True, progress=False)
    assert read_msgpack(half / "policy.msgpack", POLICY_FORMAT)["episode"] == int(best["episode"])


class _RecordingAgent:
    """An agent whose update_many also keeps the online networks after each call (as numpy arrays)."""

    def __init__(self, agent, seen):
        self._agent, self._seen = agent, seen

    def __getattr__(self, name):
        return getattr(self._agent, name)

    def update_many(self, state, batch, anchor=None):
        new, metrics = self._agent.update_many(state, batch, anchor)
        self._seen.append([np.array(a, copy=True) for a in leaves((new.actor, new.critic))])  # the next call donates them
        return new, metrics


def test_policy_average_is_the_moving_average_of_the_online_networks(tiny, tmp_path, monkeypatch):
    """train.policy_average_rate r: policy.msgpack holds the exponential moving average of the online networks,
    from the initial ones, moved 1 - (1 - r)^K towards them after each call of K updates; training acts with
    the online networks, so its episodes are those of a run without the average."""
    import hybridlane.agents.policy as policy_module

    seen: list = []
    real_build = policy_module.build_agent
    monkeypatch.setattr(policy_module, "build_agent", lambda cfg: _RecordingAgent(real_build(cfg), seen))
    rate, k = 0.05, tiny.train.updates_per_call
    cfg = with_overrides(tiny, [f"train.policy_average_rate={rate}", "train.keep_best=false"])  # the last average
    run = train(cfg, 1, "mpdqn", 6, tmp_path / "avg", episodes=8, progress=False)
    assert len(seen) > 10
    start = real_build(cfg).init(jax.random.key(6))
    average = [np.asarray(a, np.float32) for a in leaves((start.actor, start.critic))]
    step = np.float32(1 - (1 - rate) ** k)
    for nets in seen:
        average = [step * x + (1 - step) * a for a, x in zip(average, nets)]
    policy = load_policy(run)
    stored = leaves((policy.actor_params, policy.critic_params))
    for a, b in zip(stored, average):
        np.testing.assert_allclose(a, b, rtol=0, atol=2e-6)
    online = seen[-1]
    assert max(float(np.abs(a - b).max()) for a, b in zip(stored, online)) > 1e-3  # not the online networks
    monkeypatch.setattr(policy_module, "build_agent", real_build)
    plain = train(with_overrides(tiny, ["train.keep_best=false"]), 1, "mpdqn", 6, tmp_path / "plain", episodes=8,
                  progress=False)
    assert [r["return"] for r in scalars(run)] == [r["return"] for r in scalars(plain)]


def test_exam_average_is_the_mean_of_the_later_checks(tiny, tmp_path, monkeypatch):
    """train.exam_average_from f: the exam also scores the mean of the networks of every check from f times
    the run's episodes on (candidates/average.msgpack, episode -1 in exam.json), which can win; the training
    and the other candidates' exam scores are those of a run without it."""
    from hybridlane.agents.checkpoint import POLICY_FORMAT, read_msgpack
    from hybridlane.experiments.checks import AVERAGE_EPISODE

    base = with_overrides(tiny, ["train.keep_best=false", "train.check_episodes=2", "train.check_success=lanes",
                                 "train.exam_episodes=3", "train.exam_candidates=10"])  # every check a candidate
    plain = train(base, 1, "mpdqn", 7, tmp_path / "plain", episodes=24, progress=False)
    picks = []

    def last(results, tolerance=0, floor=0, order="margin"):  # the exam picks the mean, wherever it ranks
        picks.append([r["episode"] for r in results])
        return len(results) - 1

    monkeypatch.setattr(train_module, "exam_winner", last)
    run = train(with_overrides(base, ["train.exam_average_from=0.5"]), 1, "mpdqn", 7, tmp_path / "mean", episodes=24,
                progress=False)
    assert scalars(run) == scalars(plain)
    exam, exam_plain = json_load(run / EXAM_NAME), json_load(plain / EXAM_NAME)
    assert exam["candidates"][:-1] == exam_plain["candidates"]
    mean = exam["candidates"][-1]
    assert picks[0][-1] == mean["episode"] == exam["policy_episode"] == AVERAGE_EPISODE
    assert mean["average_of"] == [12, 16, 20, 24]  # checks every 4 episodes, from 0.5 x 24 on
    members = [read_msgpack(run / "candidates" / f"check-{e:06d}.msgpack", POLICY_FORMAT) for e in mean["average_of"]]
    stored = read_msgpack(run / "candidates" / "average.msgpack", POLICY_FORMAT)
    for name in ("actor", "critic"):
        expected = [np.mean([np.asarray(x, np.float64) for x in group], axis=0)
                    for group in zip(*(leaves(m[name]) for m in members))]
        for got, want in zip(leaves(stored[name]), expected):
            assert got.dtype == np.float32
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)
        assert max(float(np.abs(a - b).max()) for a, b in zip(leaves(stored[name]), leaves(members[-1][name]))) > 1e-4
    policy = read_msgpack(run / "policy.msgpack", POLICY_FORMAT)
    assert policy["episode"] == AVERAGE_EPISODE
    for a, b in zip(leaves(policy["actor"]), leaves(stored["actor"])):
        np.testing.assert_array_equal(a, b)
    assert load_policy(run).episode == AVERAGE_EPISODE


def test_ends_centred_reads_criterion_2s_end_from_the_last_observation(tiny):
    from hybridlane.experiments.train import ends_centred

    last = np.zeros((4, 24), np.float32)
    last[:, 22] = [0.1, 0.29, 0.31, 0.1]  # dp_c (m): within train.success_offset = 0.3, just in, just past it
    last[3, 23] = 1.0  # dn_0: one lane off the ideal lane
    assert ends_centred(last, tiny).tolist() == [True, True, False, False]
    scaled = with_overrides(tiny, ["observation.normalize=true"])  # dp_c divided by the road's width
    assert ends_centred(last / np.float32(2 * tiny.road.lane_width), scaled)[:3].tolist() == [True, True, False]


def test_the_pool_of_failed_starts():
    from hybridlane.experiments.train import add_failed_starts, draw_failed_starts

    rng = np.random.default_rng(0)
    # round(0.5 x 3) = 2 of the 3 active slots (the last ones; slot 3 is idle) take two of the pool's starts
    starts, replayed, pool = draw_failed_starts([7, 8, 9], [100, 101, 102, 103], 3, 0.5, rng)
    assert replayed.tolist() == [False, True, True, False] and starts[0] == 100 and starts[3] == 103
    assert sorted(starts[1:3] + pool) == [7, 8, 9] and len(pool) == 1  # the drawn leave the pool
    assert draw_failed_starts([7], [100, 101], 2, 1.0, rng)[:1] == ([100, 7],)  # no more than the pool holds
    assert draw_failed_starts([], [100, 101], 2, 1.0, rng)[0] == [100, 101]
    # failures join latest last, once each, and the pool keeps the latest `size`
    assert add_failed_starts([7, 8], [8, 5, 6], np.array([True, False, True]), 3) == [7, 8, 6]
    assert add_failed_starts([7, 8, 9], [7, 4], np.array([True, True]), 3) == [9, 7, 4]


def test_failed_starts_are_replayed(tiny, tmp_path):
    """train.failed_start_share: from the second round on, that share of a round's episodes starts from the
    start of an earlier training episode that failed (and is the latest failure of that start), drawn
    without replacement; the other episodes take the training stream's fresh starts."""
    from hybridlane.experiments.checks import env_seed

    cfg = with_overrides(tiny, ["train.failed_start_share=0.5", "train.failed_start_pool=3"])
    rows = scalars(train(cfg, 1, "mpdqn", 2, tmp_path / "r", episodes=24, progress=False))
    assert [r["replayed_start"] for r in rows[:4]] == ["0"] * 4
    pool: list[int] = []
    replays = 0
    for round0 in range(0, 24, 4):
        batch = rows[round0:round0 + 4]
        picked = [int(r["start_seed"]) for r in batch if r["replayed_start"] == "1"]
        assert len(picked) == min(len(pool), 2) and len(set(picked)) == len(picked) and set(picked) <= set(pool)
        assert [int(r["start_seed"]) for r in batch if r["replayed_start"] == "0"] == [
            env_seed(2, round0 + i) for i in range(4 - len(picked))]
        replays += len(picked)
        pool = [x for x in pool if x not in picked]
        for r in batch:
            if r["start_failed"] == "1":
                pool = [x for x in pool if x != int(r["start_seed"])] + [int(r["start_seed"])]
            if r["collision"] == "1" or r["boundary_exit"] == "1":
                assert r["start_failed"] == "1"
        pool = pool[-3:]
    assert replays > 0
    assert rows == scalars(train(cfg, 1, "mpdqn", 2, tmp_path / "again", episodes=24, progress=False))


@pytest.mark.parametrize("demonstrator", ["mobil-idm", "scripted-pass"])
def test_baseline_share_drives_its_slots_by_the_demonstrator(tiny, tmp_path, demonstrator):
    """train.baseline_share: the first round(share x n) episodes of each round are driven by the
    demonstrator (train.baseline_controller: MOBIL+IDM or the scripted pass), its action held for the
    decision step, so they are its own episodes from those starts (return, length, end); the others are
    the networks'. Their transitions go to the replay buffer as any other."""
    from hybridlane.experiments.checks import env_seed
    from hybridlane.experiments.record import record_batch

    cfg = with_overrides(tiny, ["train.baseline_share=0.5", "agent.epsilon_start=0.5",
                                f"train.baseline_controller={demonstrator}"])
    rows = scalars(train(cfg, 1, "mpdqn", 2, tmp_path / "r", episodes=8, progress=False))
    assert [r["baseline_episode"] for r in rows] == ["1", "1", "0", "0"] * 2
    env_cfg = train_module.training_env_config(cfg)
    controller = train_module.DEMONSTRATORS[demonstrator](env_cfg)
    controller.decision_steps = cfg.dynamics.decision_steps
    driven = [i for i, r in enumerate(rows) if r["baseline_episode"] == "1"]
    tables = record_batch(env_cfg, 1, controller, [env_seed(2, i) for i in driven], [True] * len(driven))
    for i, table in zip(driven, tables):
        ego = table.columns["vehicle"] == 0
        # rtol: the training stores (and applies) the actions in the actor's float32
        np.testing.assert_allclose(float(rows[i]["return"]), np.nansum(table.columns["reward_total"][ego]), rtol=1e-6)
        assert int(rows[i]["length"]) == np.count_nonzero(np.isfinite(table.columns["reward_total"][ego]))
    assert {r["return"] for r in rows if r["baseline_episode"] == "0"}.isdisjoint(rows[i]["return"] for i in driven)
    assert int(rows[-1]["transitions"]) == sum(int(r["length"]) for r in rows)


def test_baseline_share_decay_lowers_the_share_round_by_round(tiny, tmp_path):
    """train.baseline_share_decay: the share falls linearly from baseline_share at the first episode to 0
    at that fraction of the run (here 1.0 -> 0 at episode 8 of 16, rounds of 4: 4, 2, 0 and 0 driven)."""
    cfg = with_overrides(tiny, ["train.baseline_share=1.0", "train.baseline_share_decay=0.5"])
    assert cfg.train.num_envs == 4
    rows = scalars(train(cfg, 1, "mpdqn", 0, tmp_path / "r", episodes=16, progress=False))
    assert [int(r["baseline_episode"]) for r in rows] == [1, 1, 1, 1, 1, 1, 0, 0] + [0] * 8
    assert train_module.baseline_share_at(cfg.train, 6, 16) == pytest.approx(1.0 - 6 / 8)


def test_demonstration_weight_marks_the_demonstrated_transitions(tiny, tmp_path):
    """agent.demonstration_weight: the replay buffer marks each demonstrator's transition (``demo`` = 1) and
    no other, so the cloning term sees exactly train.baseline_share's episodes."""
    from hybridlane.agents.checkpoint import CHECKPOINT_FORMAT, read_msgpack

    cfg = with_overrides(tiny, ["train.baseline_share=0.5", "agent.demonstration_weight=1.0",
                                "train.baseline_controller=scripted-pass"])
    rows = scalars(train(cfg, 1, "mpdqn", 2, tmp_path / "r", episodes=8, progress=False))
    replay = read_msgpack(tmp_path / "r" / "checkpoint.msgpack", CHECKPOINT_FORMAT)["replay"]
    demo = np.asarray(replay["demo"])
    assert demo.sum() == sum(int(r["length"]) for r in rows if r["baseline_episode"] == "1") > 0
    assert len(demo) == sum(int(r["length"]) for r in rows) and set(np.unique(demo)) == {0.0, 1.0}
    assert float(rows[-1]["actor_loss"]) == float(rows[-1]["actor_loss"])  # updates ran (not NaN)


def test_scripted_pass_demonstrator_refuses_scenario_3(tiny, tmp_path):
    """The scripted pass makes one change to lane 2: a run of scenario 3 that would use it stops before any
    training, its curriculum's scenario-1 source included (train_and_refine, as the command line runs it)."""
    from hybridlane.experiments.refine import train_and_refine

    for share in ("train.baseline_share=0.5", "refine.baseline_share=0.5"):
        cfg = with_overrides(tiny, [share, "train.baseline_controller=scripted-pass"])
        for run in (train, train_and_refine):
            with pytest.raises(UsageError, match="scenarios 1, 2, 4, not 3"):
                run(cfg, 3, "mpdqn", 0, tmp_path / "r", episodes=2, progress=False)
            assert not (tmp_path / "r").exists()


def test_baseline_filter_keeps_the_episodes_that_pass_criteria_1_and_3(tiny, tmp_path, monkeypatch):
    """train.baseline_filter = "criteria": MOBIL+IDM's training episodes reach the replay buffer only when
    they are safe and their longest spell off the ideal lane, counted at the decisions, is within criterion
    3's limit (lowered here to split the short episodes of the tiny config); the others' transitions never do."""
    from hybridlane.baselines import MobilIdmController
    from hybridlane.experiments.checks import env_seed
    from hybridlane.experiments.record import record_batch

    cfg = with_overrides(tiny, ["train.baseline_share=1.0", "train.baseline_filter=criteria"])
    env_cfg = train_module.training_env_config(cfg)
    controller = MobilIdmController(env_cfg)
    controller.decision_steps = steps = cfg.dynamics.decision_steps
    tables = record_batch(env_cfg, 1, controller, [env_seed(2, i) for i in range(8)], [True] * 8)
    waits = []
    for table in tables:  # the spells at the decisions: physics steps 0, 5, 10, ... before the last
        off = table.pivot("lane")[:-1:steps, 0] != table.pivot("ideal_lane")[:-1:steps, 0]
        spell = longest = 0.0
        for o in off:
            spell = spell + steps * cfg.dynamics.dt if o else 0.0
            longest = max(longest, spell)
        waits.append(longest)
    limit = min(waits) + 0.25  # between two multiples of the 0.5 s decision
    kept = np.array(waits) <= limit
    assert kept.any() and not kept.all(), waits
    monkeypatch.setattr(train_module, "LINGER_LIMIT_S", limit)
    rows = scalars(train(cfg, 1, "mpdqn", 2, tmp_path / "r", episodes=8, progress=False))
    assert [r["baseline_kept"] for r in rows] == [str(int(x)) for x in kept]
    assert int(rows[-1]["transitions"]) == sum(int(r["length"]) for r, x in zip(rows, kept) if x)


def test_rank_candidates_keeps_the_best_checks_later_first_on_ties():
    from hybridlane.experiments.checks import rank_candidates

    c = [{"score": (3, 1.0), "episode": 4}, {"score": (5, -2.0), "episode": 8}, {"score": (3, 1.0), "episode": 12},
         {"score": (5, -3.0), "episode": 16}]
    assert [x["episode"] for x in rank_candidates(c, 3)] == [8, 16, 12]
    assert [x["episode"] for x in rank_candidates(c, 10)] == [8, 16, 12, 4]
    # a fine-tune's start (pinned) takes the last place when it ranks lower, and only then
    assert [x["episode"] for x in rank_candidates(c, 3, pinned=4)] == [8, 16, 4]
    assert [x["episode"] for x in rank_candidates(c, 3, pinned=16)] == [8, 16, 12]
    assert [x["episode"] for x in rank_candidates(c, 1, pinned=4)] == [4]
    assert [x["episode"] for x in rank_candidates(c, 3, pinned=99)] == [8, 16, 12]


def json_load(path):
    return __import__("json").loads(path.read_text())


def test_exam_ensemble_scores_the_best_candidates_together(tiny, tmp_path, monkeypatch):
    """train.exam_ensemble N: the exam also scores the ensembles of its n best candidates (n = 2..N, episode
    -1000 - n, their members in exam.json); one that wins is policy.msgpack, an ensemble that acts as its
    members together and that no run may start from; the training and the single candidates' scores are
    a run's without it, and another N holds the exam again."""
    from hybridlane.agents.policy import Policy
    from hybridlane.experiments.checks import check_score, ensemble_episode, ensemble_members
    from hybridlane.experiments.train import run_finished

    base = with_overrides(tiny, ["train.keep_best=false", "train.check_episodes=2", "train.check_success=lanes",
                                 "train.exam_episodes=3", "train.exam_candidates=4"])
    plain = train(base, 1, "mpdqn", 7, tmp_path / "plain", episodes=16, progress=False)
    picks = []

    def last(results, tolerance=0, floor=0, order="margin"):  # the exam picks the largest ensemble
        picks.append(len(results))
        return len(results) - 1

    monkeypatch.setattr(train_module, "exam_winner", last)
    cfg = with_overrides(base, ["train.exam_ensemble=3"])
    run = train(cfg, 1, "mpdqn", 7, tmp_path / "ensemble", episodes=16, progress=False)
    assert scalars(run) == scalars(plain)
    exam, exam_plain = json_load(run / EXAM_NAME), json_load(plain / EXAM_NAME)
    singles = exam_plain["candidates"]
    assert exam["candidates"][:4] == singles and exam["exam_ensemble"] == 3 and picks == [6]
    ranked = sorted(singles, key=lambda c: (tuple(c["exam_score"]), tuple(c["check_score"]), c["episode"]),
                    reverse=True)
    assert [[singles[i]["episode"] for i in group] for group in ensemble_members(singles, 3)] == [
        [c["episode"] for c in ranked[:n]] for n in (2, 3)]
    for row, n in zip(exam["candidates"][4:], (2, 3)):
        assert row["episode"] == ensemble_episode(n) and row["members"] == [c["episode"] for c in ranked[:n]]
        members = Policy.ensemble([load_policy(run / "candidates" / f"check-{e:06d}.msgpack") for e in row["members"]])
        again = [greedy_episode(members, 1, cfg, perturb=True, seed=s) for s in exam["seeds"]]
        assert list(check_score(again)) == pytest.approx(row["exam_score"])
    policy = load_policy(run)
    assert exam["policy_episode"] == ensemble_episode(3) and [m.episode for m in policy.members] == row["members"]
    obs = np.random.default_rng(0).normal(size=(8, 24)).astype(np.float32)
    for a, b in zip(policy.act_batch(obs), members.act_batch(obs)):
        np.testing.assert_array_equal(a, b)
    assert run_finished(cfg, run, 16) and not run_finished(with_overrides(cfg, ["train.exam_ensemble=2"]), run, 16)
    with pytest.raises(UsageError, match="cannot be fine-tuned"):
        train(with_overrides(base, [f"train.init_policy={run}"]), 1, "mpdqn", 7, tmp_path / "from", episodes=4,
              progress=False)


def test_exam_rescores_the_best_checks_and_keeps_its_winner(tiny, tmp_path, monkeypatch):
    """train.exam_episodes: the exam_candidates best checks' policies (by the check score) are kept in
    candidates/; after the last episode each is scored on exam_episodes starts of their own and the best
    of them is the run's policy; the training is unchanged; an interrupted exam runs on resume."""
    from hybridlane.agents.checkpoint import POLICY_FORMAT, read_msgpack
    from hybridlane.experiments.checks import EXAM_NAME, check_score, exam_seed, rank_candidates
    from hybridlane.experiments.refine import training_done
    from hybridlane.experiments.train import run_finished

    cfg = with_overrides(tiny, ["train.keep_best=true", "train.check_episodes=2", "train.check_success=lanes",
                                "train.exam_episodes=3", "train.exam_candidates=2"])
    run = train(cfg, 1, "mpdqn", 5, tmp_path / "exam", episodes=24, progress=False)
    rows = scalars(run)
    checks = [{"score": (int(r["check_successes"]), float(r["check_mean_return"])), "episode": int(r["episode"])}
              for r in rows if r["check_successes"] != ""]
    top = rank_candidates(checks, 2)
    exam = __import__("json").loads((run / EXAM_NAME).read_text())
    assert [c["episode"] for c in exam["candidates"]] == [c["episode"] for c in top]
    assert exam["episodes"] == 24 and exam["seeds"] == [exam_seed(5, j) for j in (1, 2, 3)]
    assert sorted(p.name for p in (run / "candidates").iterdir()) == sorted(
        f"check-{c['episode']:06d}.msgpack" for c in top)
    # each candidate's exam score is its policy's score on the exam's starts, recomputed here
    for c in exam["candidates"]:
        policy = load_policy(run / "candidates" / f"check-{c['episode']:06d}.msgpack")
        again = [greedy_episode(policy, 1, cfg, perturb=True, seed=s) for s in exam["seeds"]]
        assert list(check_score(again)) == pytest.approx(c["exam_score"])
    winner = max(exam["candidates"], key=lambda c: (tuple(c["exam_score"]), tuple(c["check_score"]), c["episode"]))
    assert exam["policy_episode"] == winner["episode"]
    assert read_msgpack(run / "policy.msgpack", POLICY_FORMAT)["episode"] == winner["episode"]
    assert read_msgpack(run / "best_policy.msgpack", POLICY_FORMAT)["episode"] == top[0]["episode"]
    assert [r["return"] for r in rows] == [r["return"] for r in scalars(
        train(with_overrides(cfg, ["train.exam_episodes=0"]), 1, "mpdqn", 5, tmp_path / "plain", episodes=24,
              progress=False))]
    # the exam fails once (after the training's last checkpoint): the run is not finished, and resuming holds it
    calls = []
    real = train_module.run_checks

    def failing(controller, scenario, config, starts):
        if starts[0] == exam["seeds"] and not calls:
            calls.append(1)
            raise RuntimeError("interrupted")
        return real(controller, scenario, config, starts)

    monkeypatch.setattr(train_module, "run_checks", failing)
    with pytest.raises(RuntimeError):
        train(cfg, 1, "mpdqn", 5, tmp_path / "cut", episodes=24, progress=False)
    assert not run_finished(cfg, tmp_path / "cut", 24) and not training_done(cfg, 1, tmp_path / "cut", 24)
    cut = train(cfg, 1, "mpdqn", 5, tmp_path / "cut", episodes=24, resume=True, progress=False)
    assert run_finished(cfg, cut, 24) and (cut / EXAM_NAME).read_text() == (run / EXAM_NAME).read_text()
    assert read_msgpack(cut / "policy.msgpack", POLICY_FORMAT)["episode"] == winner["episode"]
    # resumed in two halves: the same candidates, the same exam
    half = train(cfg, 1, "mpdqn", 5, tmp_path / "half", episodes=12, progress=False)
    half = train(cfg, 1, "mpdqn", 5, half, episodes=24, resume=True, progress=False)
    assert (half / EXAM_NAME).read_text() == (run / EXAM_NAME).read_text()
    # a finished run resumed with another exam size holds the exam again, on the same candidates
    bigger = with_overrides(cfg, ["train.exam_episodes=4"])
    assert not run_finished(bigger, run, 24)
    train(bigger, 1, "mpdqn", 5, run, episodes=24, resume=True, progress=False)
    again = __import__("json").loads((run / EXAM_NAME).read_text())
    assert again["seeds"] == [exam_seed(5, j) for j in (1, 2, 3, 4)] and run_finished(bigger, run, 24)
    assert [c["episode"] for c in again["candidates"]] == [c["episode"] for c in top] and scalars(run) == rows
    # another tolerance holds the exam again too (lanes checks have no margin: the same choice)
    tolerant = with_overrides(bigger, ["train.exam_tolerance=1"])
    assert not run_finished(tolerant, run, 24)
    train(tolerant, 1, "mpdqn", 5, run, episodes=24, resume=True, progress=False)
    assert run_finished(tolerant, run, 24) and json_load(run / EXAM_NAME)["exam_tolerance"] == 1
    assert json_load(run / EXAM_NAME)["policy_episode"] == again["policy_episode"]
    ordered = with_overrides(tolerant, ["train.exam_order=below_first"])  # and another order
    assert not run_finished(ordered, run, 24)
    train(ordered, 1, "mpdqn", 5, run, episodes=24, resume=True, progress=False)
    assert run_finished(ordered, run, 24) and json_load(run / EXAM_NAME)["exam_order"] == "below_first"
    with pytest.raises(UsageError, match="train.exam_episodes"):  # an exam and none do not mix (candidates)
        train(with_overrides(cfg, ["train.exam_episodes=0"]), 1, "mpdqn", 5, run, episodes=24, resume=True,
              progress=False)


def test_exam_winner_lets_the_margin_decide_within_the_tolerance():
    """train.exam_tolerance: candidates within t successes and safe episodes of the best are tied, and the
    smaller criterion-6 margin (exam_score[2] is minus it) wins among them; 0 keeps the most successes."""
    from hybridlane.experiments.checks import exam_winner

    def row(episode, successes, safe, margin):
        return {"episode": episode, "exam_score": [successes, safe, -margin, 1.0], "check_score": [21, 21, -margin, 1.0]}

    # s3-g-lk1's exam (docs/research-log.md, session 7): 400 of 401 at margin 1.43 against 399 at 0.93
    results = [row(0, 399, 401, 0.93), row(32, 400, 401, 1.43), row(56, 375, 401, 0.3), row(80, 399, 399, 0.4)]
    assert exam_winner(results) == 1 and exam_winner(results, 0) == 1
    assert exam_winner(results, 1) == 0  # 80 is as successful but less safe (399 < 401 - 1)
    assert exam_winner(results, 2) == 3  # now 80's 399 safe episodes are within the tolerance
    assert exam_winner(results, 30) == 2
    # the most successful is not the safest (results/s8-c, s2 seed 0): the tie is around the most successful
    apart = [row(0, 197, 197, 4.0), row(8, 150, 200, 0.5), row(16, 196, 196, 3.0)]
    assert exam_winner(apart, 2) == 2 and exam_winner(apart) == 0
    # lanes checks score (successes, mean return): no margin, the tolerance changes nothing
    lanes = [{"episode": e, "exam_score": [s, r], "check_score": [s, r]} for e, s, r in ((0, 9, 1.0), (8, 10, 0.5))]
    assert exam_winner(lanes, 5) == 1
    # train.exam_floor: no candidate below the floor is tied (a chain's later stages; results/s9 s1 seed 0
    # gave up 2 successes a stage: 198, 197, 196, 194)
    chain = [row(0, 197, 197, 3.0), row(8, 196, 196, 1.0), row(16, 195, 195, 0.5)]
    assert exam_winner(chain, 2) == 2
    assert exam_winner(chain, 2, floor=196) == 1 and exam_winner(chain, 2, floor=197) == 0
    assert exam_winner(chain, 2, floor=250) == 0  # a floor no candidate reaches leaves the best


def test_exam_order_below_first_ranks_criterion_6_before_the_margin():
    """train.exam_order = below_first: among the tied candidates those below MOBIL+IDM (margin < 1) win first,
    by successes; with none below, the most successes; the order changes nothing without a tolerance."""
    from hybridlane.experiments.checks import exam_winner

    def row(episode, successes, safe, margin):
        return {"episode": episode, "exam_score": [successes, safe, -margin, 1.0], "check_score": [21, 21, -margin, 1.0]}

    # runs/s30/C-2's first hinge stage: its start passes 397 of 400 far above MOBIL+IDM, a check 329 below it
    stage = [row(0, 397, 400, 2.93), row(328, 329, 400, 0.917), row(352, 320, 400, 0.85), row(400, 360, 399, 1.2)]
    assert exam_winner(stage, 40) == 3  # margin: 400's 1.2 is the smallest among 397 - 40 and up
    assert exam_winner(stage, 40, order="below_first") == 0  # none tied is below MOBIL+IDM: the most successes
    assert exam_winner(stage, 80) == 2  # margin: the smallest, 320 successes
    assert exam_winner(stage, 80, order="below_first") == 1  # below MOBIL+IDM, then the most successes
    # runs/s30/C-0's first hinge stage (session 29's SPb2-0): 976 passes 382 at 0.979, 1000 378 at 0.91
    c0 = [row(0, 360, 400, 3.1), row(976, 382, 397, 0.979), row(1000, 378, 398, 0.910)]
    assert exam_winner(c0, 40) == 2 and exam_winner(c0, 40, order="below_first") == 1
    assert exam_winner(c0, order="below_first") == exam_winner(c0) == 1  # no tolerance: the most successes
    above = [row(0, 397, 400, 2.9), row(8, 380, 400, 1.1)]
    assert exam_winner(above, 40, order="below_first") == 0


def test_exam_seeds_are_apart_from_training_and_check_seeds():
    from hybridlane.experiments.checks import check_seed, env_seed, exam_seed

    training = {env_seed(s, ep) for s in range(3) for ep in range(5000)}
    checks = {check_seed(s, j) for s in range(3) for j in range(1, 50)}
    exams = {exam_seed(s, j) for s in range(3) for j in range(1, 200)}
    assert not exams & (training | checks) and len(exams) == 3 * 199


def test_check_seeds_are_apart_from_training_seeds():
    from hybridlane.experiments.checks import check_seed, env_seed

    training = {env_seed(s, ep) for s in range(3) for ep in range(5000)}
    checks = {check_seed(s, j) for s in range(3) for j in range(1, 50)}
    assert not training & checks and len(checks) == 3 * 49


def test_criteria_check_scores_greedy_episodes_starts_on_criteria_1_to_5(monkeypatch):
    """train.check_success = "criteria" runs the check's starts at once (record_batch): the same
    episodes as greedy_episode's, scored on all of criteria 1-5, so it fails what "lanes" lets pass."""
    from hybridlane.baselines import MobilIdmController
    from hybridlane.experiments import criteria
    from hybridlane.experiments.checks import check_seed, criteria_check

    cfg = with_overrides(preset("paper"), ["road.section_length=200"])
    mobil = MobilIdmController(cfg)
    seeds, perturb = [0, check_seed(3, 1), check_seed(3, 2)], [False, True, True]
    checks = criteria_check(mobil, 1, cfg, seeds, perturb)
    for c, s, p in zip(checks, seeds, perturb):
        g = greedy_episode(mobil, 1, cfg, perturb=p, seed=s)
        assert c["lanes"] == g["lanes"] == (2,) and c["ahead_of_v2"] is g["ahead_of_v2"] is True
        assert c["return"] == pytest.approx(g["return"], rel=1e-12)
        assert c["final_offset"] == pytest.approx(g["final_offset"], abs=1e-12)
        assert c["success"] and g["success"]  # MOBIL+IDM passes criteria 1-5 in scenario 1
    assert len({round(c["return"], 6) for c in checks}) == 3  # three different starts
    monkeypatch.setattr(criteria, "LINGER_LIMIT_S", 1.0)  # MOBIL+IDM waits about 6 s before it crosses
    strict = criteria_check(mobil, 1, cfg, seeds, perturb)
    assert all(c["criteria"]["lanes"] and not c["criteria"]["no_lingering"] for c in strict)
    assert not any(c["success"] for c in strict)


def test_criteria_checks_in_training_leave_training_unchanged(tiny, tmp_path):
    cfg = with_overrides(tiny, ["train.check_success=criteria", "train.check_episodes=3", "train.keep_best=true"])
    rows = scalars(train(cfg, 1, "mpdqn", 5, tmp_path / "crit", episodes=8, progress=False))
    lanes = with_overrides(tiny, ["train.check_success=lanes", "train.check_episodes=1"])
    plain = scalars(train(lanes, 1, "mpdqn", 5, tmp_path / "plain", episodes=8, progress=False))
    assert [r["return"] for r in rows] == [r["return"] for r in plain]
    checks = [r for r in rows if r["check_successes"] != ""]
    assert len(checks) == 2 and all(0 <= int(r["check_successes"]) <= 3 for r in checks)
    assert all(r["greedy_lanes"] for r in checks)
    assert all(float(r["check_comfort"]) >= 0 and float(r["check_max_inverse_ttc"]) >= 0 for r in checks)
    assert all(r["check_comfort"] == "" for r in plain)  # lanes checks do not measure it
    # resumed in two halves: the same kept policy (the stored score has criterion 6's margin too)
    from hybridlane.agents.checkpoint import POLICY_FORMAT, read_msgpack

    half = train(cfg, 1, "mpdqn", 5, tmp_path / "half", episodes=4, progress=False)
    half = train(cfg, 1, "mpdqn", 5, half, episodes=8, resume=True, progress=False)
    assert scalars(half) == rows
    episode = read_msgpack(tmp_path / "crit" / "policy.msgpack", POLICY_FORMAT)["episode"]
    assert read_msgpack(half / "policy.msgpack", POLICY_FORMAT)["episode"] == episode


def test_init_policy_starts_from_a_trained_policy(tiny, tmp_path):
    """train.init_policy loads a policy's actor and critic: with no update made (learning_starts beyond
    the run) the run's policy is that policy; a policy of another shape or algorithm is a UsageError."""
    first = train(tiny, 1, "mpdqn", 5, tmp_path / "first", episodes=8, progress=False)
    frozen = with_overrides(tiny, [f"train.init_policy={first}", "agent.learning_starts=100000"])
    second = train(frozen, 1, "mpdqn", 6, tmp_path / "second", episodes=4, progress=False)
    a, b = load_policy(first), load_policy(second)
    for x, y in zip(leaves((a.actor_params, a.critic_params)), leaves((b.actor_params, b.critic_params))):
        np.testing.assert_array_equal(x, y)
    scratch = load_policy(train(with_overrides(tiny, ["agent.learning_starts=100000"]), 1, "mpdqn", 6,
                                tmp_path / "scratch", episodes=4, progress=False))
    assert not np.array_equal(leaves(scratch.actor_params)[0], leaves(a.actor_params)[0])
    # fine-tuning with updates (the update donates the online and the target networks)
    tuned = load_policy(train(with_overrides(tiny, [f"train.init_policy={first}"]), 1, "mpdqn", 6,
                              tmp_path / "tuned", episodes=8, progress=False))
    assert not np.array_equal(leaves(tuned.actor_params)[0], leaves(a.actor_params)[0])
    wider = with_overrides(tiny, [f"train.init_policy={first}", "agent.hidden_size=32"])
    with pytest.raises(UsageError, match="does not match"):
        train(wider, 1, "mpdqn", 6, tmp_path / "wider", episodes=4, progress=False)
    with pytest.raises(UsageError, match="agent.algo"):
        train(with_overrides(tiny, [f"train.init_policy={first}"]), 1, "pdqn", 6, tmp_path / "algo", episodes=4,
              progress=False)
    for option in ("ego_speed", "section_end"):  # a policy that observes more than the run: refused
        seeing = train(with_overrides(tiny, [f"observation.{option}=true", "agent.learning_starts=100000"]), 1,
                       "mpdqn", 5, tmp_path / f"sees-{option}", episodes=2, progress=False)
        with pytest.raises(UsageError, match=f"observes observation.{option}, this run does not"):
            train(with_overrides(tiny, [f"train.init_policy={seeing}"]), 1, "mpdqn", 6, tmp_path / f"no-{option}",
                  episodes=4, progress=False)


def test_init_policy_widens_a_policy_that_observes_fewer_values(tiny, tmp_path):
    """A start that observes fewer of the values after the 24 gets zero weights for the new ones (the first
    dense layers' kernels, in the extras' order: speeds, then dp_e), so that it drives as it did."""
    frozen = ["agent.learning_starts=100000"]
    plain = train(with_overrides(tiny, frozen), 1, "mpdqn", 5, tmp_path / "plain", episodes=2, progress=False)
    end = train(with_overrides(tiny, frozen + ["observation.section_end=true"]), 1, "mpdqn", 5, tmp_path / "end",
                episodes=2, progress=False)
    both = ["observation.ego_speed=true", "observation.section_end=true"]
    cases = [(plain, ["observation.section_end=true"], [0], 0), (plain, both, [0, 1, 2], 0), (end, both, [0, 1], 1)]
    width = 4 * tiny.agent.conv_features + 4  # the encoded S1 and S2, then the extras
    for i, (start, options, new, old) in enumerate(cases):
        run = train(with_overrides(tiny, frozen + options + [f"train.init_policy={start}"]), 1, "mpdqn", 6,
                    tmp_path / f"widened-{i}", episodes=2, progress=False)
        a, b = load_policy(start), load_policy(run)
        for net_a, net_b, after in ((a.actor_params, b.actor_params, 0), (a.critic_params, b.critic_params, 6)):
            ka, kb = net_a["params"]["Dense_0"]["kernel"], net_b["params"]["Dense_0"]["kernel"]
            assert kb.shape[0] == ka.shape[0] + len(new)
            assert not np.any(kb[[width + j for j in new]])  # the new inputs' rows are zero
            kept = [width + j for j in range(len(new) + old) if j not in new]
            np.testing.assert_array_equal(kb[:width], ka[:width])
            np.testing.assert_array_equal(kb[kept], ka[width:width + old])
            if after:
                np.testing.assert_array_equal(kb[-after:], ka[-after:])
        assert greedy_episode(b, 1, b.config)["return"] == greedy_episode(a, 1, a.config)["return"]


@pytest.mark.parametrize("option, extras", [("ego_speed", 2), ("section_end", 1)])
def test_a_policy_that_observes_more_than_the_24_values(tiny, tmp_path, option, extras):
    """observation.ego_speed (2 values), observation.section_end (1): the networks take 24 + that many inputs,
    the replay stores them, and the policy acts on the environment of its own configuration, and refuses a
    24-value observation with a one-line error."""
    cfg = with_overrides(tiny, [f"observation.{option}=true"])
    policy = load_policy(train(cfg, 1, "mpdqn", 5, tmp_path / option, episodes=6, progress=False))
    assert getattr(policy.config.observation, option)
    first_dense = policy.actor_params["params"]["Dense_0"]["kernel"]
    assert first_dense.shape[0] == 4 * tiny.agent.conv_features + 4 + extras  # the encoded S1, S2's 4, the extras
    out = greedy_episode(policy, 1, policy.config)
    assert out["length"] > 0
    with pytest.raises(ValueError, match=f"observes {24 + extras} values"):
        greedy_episode(policy, 1, with_overrides(policy.config, [f"observation.{option}=false"]))


def test_anchor_holds_a_fine_tune_near_its_start_and_needs_one(tiny, tmp_path):
    """agent.anchor_weight: a fine-tune from a policy moves its actor less than the same run without it;
    without train.init_policy it is a one-line UsageError."""
    first = train(tiny, 1, "mpdqn", 5, tmp_path / "first", episodes=8, progress=False)
    start = leaves(load_policy(first).actor_params)
    drift = {}
    for lam in ("0", "100"):
        cfg = with_overrides(tiny, [f"train.init_policy={first}", f"agent.anchor_weight={lam}", "agent.actor_lr=1e-3"])
        run = train(cfg, 1, "mpdqn", 6, tmp_path / f"tuned-{lam}", episodes=8, progress=False)
        tuned = leaves(load_policy(str(run / "checkpoint.msgpack")).actor_params)  # the last networks, not the kept
        drift[lam] = sum(float(np.sum((a - b) ** 2)) for a, b in zip(tuned, start))
    assert 0 < drift["100"] < 0.5 * drift["0"]
    # a resumed anchored run reloads its anchor: the same scalars as the uninterrupted run
    held = with_overrides(tiny, [f"train.init_policy={first}", "agent.anchor_weight=100", "agent.anchor_k_weight=1",
                                 "agent.actor_lr=1e-3"])
    whole = train(held, 1, "mpdqn", 6, tmp_path / "whole", episodes=8, progress=False)
    half = train(held, 1, "mpdqn", 6, tmp_path / "half", episodes=4, progress=False)
    half = train(held, 1, "mpdqn", 6, half, episodes=8, resume=True, progress=False)
    assert scalars(half) == scalars(whole)
    with pytest.raises(UsageError, match="need train.init_policy"):
        train(with_overrides(tiny, ["agent.anchor_k_weight=1"]), 1, "mpdqn", 6, tmp_path / "none", episodes=4,
              progress=False)


def test_a_run_is_kept_only_while_its_start_is_the_policy_it_started_from(tiny, tmp_path):
    """A fine-tune records its start's digest; when the start's directory holds another policy since (a new
    exam there), reusing or resuming the fine-tune is a UsageError, and the run is left as it was."""
    import json
    import shutil

    from hybridlane.experiments.train import run_finished

    first = train(tiny, 1, "mpdqn", 5, tmp_path / "first", episodes=4, progress=False)
    other = train(tiny, 1, "mpdqn", 7, tmp_path / "other", episodes=4, progress=False)
    cfg = with_overrides(tiny, [f"train.init_policy={first}"])
    tuned = train(cfg, 1, "mpdqn", 6, tmp_path / "tuned", episodes=4, progress=False)
    assert json.loads((tuned / "run.json").read_text())["init_policy_digest"] == load_policy(first).digest()
    assert load_policy(first).digest() != load_policy(other).digest()
    assert run_finished(cfg, tuned, 4)
    before = (tuned / "policy.msgpack").read_bytes()
    shutil.copy(other / "policy.msgpack", first / "policy.msgpack")  # the start's run now holds another policy
    with pytest.raises(UsageError, match="started from another policy than"):
        run_finished(cfg, tuned, 4)
    with pytest.raises(UsageError, match="started from another policy than"):
        train(cfg, 1, "mpdqn", 6, tuned, episodes=8, resume=True, progress=False)
    assert (tuned / "policy.msgpack").read_bytes() == before
    # A run from scratch, one whose start is gone, or one trained before the digest was recorded, is not checked.
    assert run_finished(tiny, other, 4)
    assert run_finished(with_overrides(tiny, [f"train.init_policy={tmp_path / 'gone'}"]), tuned, 4)
    info = json.loads((tuned / "run.json").read_text())
    del info["init_policy_digest"]
    (tuned / "run.json").write_text(json.dumps(info))
    assert run_finished(cfg, tuned, 4)


def test_perturb_scale_widens_the_training_starts_only(tiny, tmp_path, monkeypatch):
    """train.perturb_scale: the training episodes' environment perturbs its starts k times as far (position,
    speed); the checks and the exam keep traffic's own perturbation."""
    import hybridlane.envs
    from hybridlane.experiments.train import training_env_config

    cfg = with_overrides(tiny, ["train.perturb_scale=2.5", "traffic.perturb_position=2", "traffic.perturb_speed=0.4"])
    env_cfg = training_env_config(cfg)
    assert (env_cfg.traffic.perturb_position, env_cfg.traffic.perturb_speed) == (5.0, 1.0)
    assert training_env_config(tiny) is tiny
    seen = []
    real_env, real_checks = hybridlane.envs.LaneChangeVectorEnv, train_module.run_checks

    def env_spy(num_envs, scenario, config, *args, **kwargs):
        seen.append(("train", config.traffic.perturb_position))
        return real_env(num_envs, scenario, config, *args, **kwargs)

    def checks_spy(controller, scenario, config, starts):
        seen.append(("check", config.traffic.perturb_position))
        return real_checks(controller, scenario, config, starts)

    monkeypatch.setattr(hybridlane.envs, "LaneChangeVectorEnv", env_spy)
    monkeypatch.setattr(train_module, "run_checks", checks_spy)
    train(with_overrides(cfg, ["train.exam_episodes=2"]), 1, "mpdqn", 2, tmp_path / "wide", episodes=4,
          progress=False)
    assert ("train", 5.0) in seen and ("check", 2.0) in seen and ("check", 5.0) not in seen
    # the same seeds start elsewhere under the wider perturbation
    def first_obs(c):
        return real_env(4, 1, c).reset(seed=[11, 12, 13, 14], options={"perturb": True})[0]

    assert not np.allclose(first_obs(cfg), first_obs(env_cfg))


def test_comparison_margin_and_the_criteria_score():
    from hybridlane.experiments.checks import MARGIN_MEASURES, check_score, comparison_margin

    baseline = {"comfort": 0.6, "max_inverse_ttc": 0.05}
    checks = [{"success": True, "return": -10.0, "comfort": 0.2, "max_inverse_ttc": 0.05},
              {"success": False, "return": -30.0, "comfort": 0.4, "max_inverse_ttc": 0.15}]
    assert comparison_margin(checks, baseline) == pytest.approx(2.0)  # max(0.3 / 0.6, 0.1 / 0.05)
    assert check_score(checks) == (1, -20.0)
    for c, bad in zip(checks, (False, False)):
        c.update(collision=bad, boundary_exit=bad)
    assert check_score(checks, baseline) == (1, 2, pytest.approx(-2.0), -20.0)
    exiting = [dict(c, boundary_exit=True, comfort=0.01, max_inverse_ttc=0.001) for c in checks]
    assert check_score(checks, baseline) > check_score(exiting, baseline)  # safer first, then the margin
    smoother = [dict(c, comfort=0.1, max_inverse_ttc=0.01, **{"return": -99.0}) for c in checks]
    assert check_score(smoother, baseline) > check_score(checks, baseline)  # equal successes: nearer MOBIL+IDM wins
    assert check_score(checks) > check_score(smoother)  # the return decides without a baseline
    more = [dict(checks[0]), dict(checks[0])]
    assert check_score(more, baseline) > check_score(smoother, baseline)  # successes come first
    # train.margin_measures = "comfort": C's ratio alone, 0.3 / 0.6
    assert comparison_margin(checks, baseline, "comfort") == pytest.approx(0.5)
    assert check_score(checks, baseline, "comfort")[2] == pytest.approx(-0.5)
    # "comfort_first": below MOBIL+IDM's C, the inverse TTC's ratio r as r / (1 + r): 2 / 3 here
    assert comparison_margin(checks, baseline, "comfort_first") == pytest.approx(2.0 / 3.0)
    rough = [dict(c, comfort=1.2) for c in checks]  # C ratio 1.2 / 0.6: C's ratio, whatever the inverse TTC
    assert comparison_margin(rough, baseline, "comfort_first") == pytest.approx(2.0)
    level = [dict(c, comfort=0.6, max_inverse_ttc=0.0) for c in checks]  # C ratio 1 exactly: still C's
    assert comparison_margin(level, baseline, "comfort_first") == pytest.approx(1.0)
    # every policy below MOBIL+IDM's C outranks every one above it, and among them the lower inverse TTC wins
    spiky = [dict(c, max_inverse_ttc=5.0) for c in checks]
    assert check_score(spiky, baseline, "comfort_first") > check_score(rough, baseline, "comfort_first")
    assert check_score(checks, baseline, "comfort_first") > check_score(spiky, baseline, "comfort_first")
    assert set(MARGIN_MEASURES) == {"both", "comfort", "comfort_first"}


def test_check_baseline_is_mobil_idm_at_its_own_decision_step():
    """The checks' MOBIL+IDM reference runs at its 0.1 s step whatever the run's decision step, and
    agrees with the single-environment recording of the same start."""
    from hybridlane.baselines import MobilIdmController
    from hybridlane.envs.lane_change import LaneChangeEnv
    from hybridlane.experiments import metrics
    from hybridlane.experiments.record import record_episode
    from hybridlane.experiments.checks import check_baseline, check_seed

    cfg = with_overrides(preset("default"), ["road.section_length=200"])
    assert cfg.dynamics.decision_steps == 5
    paper = with_overrides(cfg, ["dynamics.decision_steps=1"])
    seeds, perturb = [0, check_seed(0, 1)], [False, True]
    tables = [record_episode(LaneChangeEnv(1, paper), MobilIdmController(paper), s, p) for s, p in zip(seeds, perturb)]
    got = check_baseline(1, cfg, seeds, perturb)
    assert got["comfort"] == pytest.approx(np.mean([metrics.comfort(t) for t in tables]), rel=1e-12)
    assert got["max_inverse_ttc"] == pytest.approx(np.mean([metrics.max_inverse_ttc(t, paper) for t in tables]), rel=1e-12)
    assert 0.05 < got["max_inverse_ttc"] < 0.5 and got["comfort"] > 0.05
    # A run with the safety filter compares itself with MOBIL+IDM as Sec. 4.2 has it, unfiltered.
    shielded = with_overrides(cfg, ["dynamics.shield_inverse_ttc=0.05"])
    assert check_baseline(1, shielded, seeds, perturb) == got


def test_margin_measures_comfort_scores_checks_and_the_exam_on_c_alone(tiny, tmp_path):
    """train.margin_measures = comfort: each check's and exam candidate's score carries minus C's ratio to
    MOBIL+IDM's (not the larger of C's and the inverse TTC's); the training itself is unchanged."""
    cfg = with_overrides(tiny, ["train.keep_best=true", "train.check_episodes=2", "train.check_success=criteria",
                                "train.exam_episodes=2", "train.exam_candidates=2"])
    both = train(cfg, 1, "mpdqn", 5, tmp_path / "both", episodes=16, progress=False)
    on_c = train(with_overrides(cfg, ["train.margin_measures=comfort"]), 1, "mpdqn", 5, tmp_path / "c", episodes=16,
                 progress=False)
    for run, ratio in ((both, lambda c, b: max(c["exam_comfort"] / b["comfort"],
                                               c["exam_max_inverse_ttc"] / b["max_inverse_ttc"])),
                       (on_c, lambda c, b: c["exam_comfort"] / b["comfort"])):
        exam = json_load(run / EXAM_NAME)
        for c in exam["candidates"]:
            assert c["exam_score"][2] == pytest.approx(-ratio(c, exam["baseline"]))
    assert [r["return"] for r in scalars(both)] == [r["return"] for r in scalars(on_c)]


def test_refine_stages_of_a_config():
    from hybridlane.experiments.refine import refine_stages

    assert refine_stages(preset("paper")) == []
    cfg = with_overrides(preset("default"), ["refine.comfort_episodes=30", "refine.inverse_ttc_episodes=20",
                                             "refine.comfort_weight=7", "refine.epsilon=0.1"])
    (n1, c1, e1), (n2, c2, e2) = refine_stages(cfg)
    assert (n1, e1, n2, e2) == ("comfort", 30, "inverse-ttc", 20)
    assert c1.reward.weights.comfort == c2.reward.weights.comfort == 7.0
    assert c1.reward.weights.inverse_ttc == 0.0 and c1.reward.inverse_ttc_threshold == 0.0
    assert c2.reward.weights.inverse_ttc == 1000.0 and c2.reward.inverse_ttc_threshold == 0.08
    for c in (c1, c2):
        assert (c.agent.epsilon_start, c.agent.epsilon_end, c.agent.epsilon_decay_episodes) == (0.1, 0.1, 0)
        assert refine_stages(c) == []  # a stage has no stages of its own
        assert c.reward.weights.efficiency == cfg.reward.weights.efficiency and c.train == cfg.train
    # the stages' exam tolerance is the larger of refine's and train's; the training before them keeps train's
    tolerant = with_overrides(cfg, ["refine.exam_tolerance=2", "train.exam_tolerance=1"])
    assert [c.train.exam_tolerance for _, c, _ in refine_stages(tolerant)] == [2, 2]
    assert tolerant.train.exam_tolerance == 1
    wider = with_overrides(tolerant, ["train.exam_tolerance=3"])
    assert [c.train.exam_tolerance for _, c, _ in refine_stages(wider)] == [3, 3]
    # the comfort stage's margin: refine.comfort_stage_margin = comfort ranks it on C; the inverse-TTC stage on both
    assert [c.train.margin_measures for _, c, _ in refine_stages(cfg)] == ["both", "both"]
    on_c = with_overrides(cfg, ["refine.comfort_stage_margin=comfort"])
    assert [c.train.margin_measures for _, c, _ in refine_stages(on_c)] == ["comfort", "both"]
    assert on_c.train.margin_measures == "both"
    first = with_overrides(cfg, ["refine.comfort_stage_margin=comfort_first"])
    assert [c.train.margin_measures for _, c, _ in refine_stages(first)] == ["comfort_first", "both"]
    assert c2.reward.inverse_ttc_delta_1_margin == c2.reward.inverse_ttc_delta_2_margin == 0.0
    assert c1.reward.weights.lane_keeping == c2.reward.weights.lane_keeping == cfg.reward.weights.lane_keeping
    only = with_overrides(preset("default"), ["refine.inverse_ttc_episodes=5"])
    assert [name for name, _, _ in refine_stages(only)] == ["inverse-ttc"]
    # the inverse-TTC stage's margins and R4 scale (docs/research-log.md, "The edges of Eq. 30 and R4's hurry")
    edged = with_overrides(cfg, ["refine.inverse_ttc_delta_1_margin=0.3", "refine.inverse_ttc_delta_2_margin=3",
                                 "refine.lane_keeping_scale=0.25", "reward.weights.lane_keeping=4"])
    (_, e1, _), (_, e2, _) = refine_stages(edged)
    assert (e2.reward.inverse_ttc_delta_1_margin, e2.reward.inverse_ttc_delta_2_margin) == (0.3, 3.0)
    assert e2.reward.weights.lane_keeping == 1.0 and e1.reward.weights.lane_keeping == 4.0
    assert e1.reward.inverse_ttc_delta_2_margin == 0.0 and edged.reward.inverse_ttc_delta_2_margin == 0.0
    # the last stage's exam tolerance (its winner is the run's policy); -1 keeps the others'
    strict = with_overrides(cfg, ["refine.exam_tolerance=4", "refine.last_exam_tolerance=0",
                                  "refine.inverse_ttc_stages=3"])
    assert [c.train.exam_tolerance for _, c, _ in refine_stages(strict)] == [4, 4, 4, 0]
    assert [c.train.exam_tolerance for _, c, _ in refine_stages(with_overrides(strict, [
        "refine.last_exam_tolerance=-1"]))] == [4, 4, 4, 4]
    comfort_only = with_overrides(preset("default"), ["refine.comfort_episodes=5", "refine.exam_tolerance=3",
                                                      "refine.last_exam_tolerance=1"])
    assert [c.train.exam_tolerance for _, c, _ in refine_stages(comfort_only)] == [1]
    wide = with_overrides(cfg, ["refine.perturb_scale=2"])
    (_, w1, _), (_, w2, _) = refine_stages(wide)
    assert (w1.train.perturb_scale, w2.train.perturb_scale, wide.train.perturb_scale) == (1.0, 2.0, 1.0)
    shielded = with_overrides(cfg, ["refine.shield_inverse_ttc=0.09"])
    (_, f1, _), (_, f2, _) = refine_stages(shielded)
    assert (f1.dynamics.shield_inverse_ttc, f2.dynamics.shield_inverse_ttc) == (0.0, 0.09)
    assert shielded.dynamics.shield_inverse_ttc == 0.0  # the training before the stages has no filter
    sloped = with_overrides(cfg, ["refine.lane_keeping_linear=0.5"])
    (_, s1, _), (_, s2, _) = refine_stages(sloped)
    assert (s1.reward.lane_keeping_linear, s2.reward.lane_keeping_linear, sloped.reward.lane_keeping_linear) == (
        0.0, 0.5, 0.0)  # the inverse-TTC stage's alone; 0 keeps the run's own
    charged = with_overrides(cfg, ["observation.section_end=true", "refine.section_end_penalty=-300"])
    (_, c1, _), (_, c2, _) = refine_stages(charged)
    assert (c1.reward.section_end_penalty, c2.reward.section_end_penalty, charged.reward.section_end_penalty) == (
        0.0, -300.0, 0.0)  # the inverse-TTC stage's alone
    shown = with_overrides(cfg, ["refine.baseline_share=0.25"])
    assert [c.train.baseline_share for _, c, _ in refine_stages(shown)] + [shown.train.baseline_share] == [
        0.25, 0.25, 0.0]  # every stage's, the training's own untouched
    own_charge = with_overrides(cfg, ["reward.section_end_penalty=-150"])
    assert [c.reward.section_end_penalty for _, c, _ in refine_stages(own_charge)] == [-150.0, -150.0]
    own_slope = with_overrides(cfg, ["reward.lane_keeping_linear=0.2"])
    assert [c.reward.lane_keeping_linear for _, c, _ in refine_stages(own_slope)] == [0.2, 0.2]
    held = with_overrides(cfg, ["refine.car_following_scale=4", "reward.weights.car_following=0.5"])
    (_, h1, _), (_, h2, _) = refine_stages(held)
    assert (h1.reward.weights.car_following, h2.reward.weights.car_following) == (0.5, 2.0)
    # the stages' exam pool and policy average: refine's when set, else train's; the training before keeps train's
    pooled = with_overrides(cfg, ["refine.exam_candidates=64", "refine.policy_average_rate=3e-5",
                                  "refine.exam_average_from=0.25"])
    pools = [(c.train.exam_candidates, c.train.policy_average_rate, c.train.exam_average_from)
             for _, c, _ in refine_stages(pooled)]
    assert pools == [(64, 3e-5, 0.25), (64, 3e-5, 0.25)]
    assert (pooled.train.exam_candidates, pooled.train.policy_average_rate, pooled.train.exam_average_from) == (
        8, 0.0, 0.0)
    own = with_overrides(cfg, ["train.exam_candidates=5", "train.policy_average_rate=1e-4",
                               "train.exam_average_from=0.5"])
    assert [(c.train.exam_candidates, c.train.policy_average_rate, c.train.exam_average_from)
            for _, c, _ in refine_stages(own)] == [(5, 1e-4, 0.5), (5, 1e-4, 0.5)]
    # the stages' exam size: refine.exam_episodes when set, the training before them keeps train's
    larger = with_overrides(cfg, ["train.exam_episodes=200", "refine.exam_episodes=400"])
    assert [c.train.exam_episodes for _, c, _ in refine_stages(larger)] == [400, 400]
    assert larger.train.exam_episodes == 200
    assert [c.train.exam_episodes for _, c, _ in refine_stages(with_overrides(cfg, ["train.exam_episodes=200"]))] \
        == [200, 200]
    # CAPS's temporal term in every stage, the training before them without it; 0 keeps the run's own
    smooth = with_overrides(cfg, ["refine.smoothness_temporal=0.1"])
    assert [c.agent.smoothness_temporal for _, c, _ in refine_stages(smooth)] == [0.1, 0.1]
    assert smooth.agent.smoothness_temporal == 0.0 and c1.agent.smoothness_temporal == 0.0
    own = with_overrides(cfg, ["agent.smoothness_temporal=0.2"])
    assert [c.agent.smoothness_temporal for _, c, _ in refine_stages(own)] == [0.2, 0.2]


def test_learning_differences_count_what_a_run_learned_from():
    """What a finished run is reused, or a checkpoint resumed, with: not budgets, the start, the refine and
    curriculum sections (runs of their own) or the exam's size; every other field."""
    from hybridlane.experiments.train import learning_differences

    base = preset("default")
    same = with_overrides(base, ["train.episodes=10", "train.init_policy=x", "refine.comfort_episodes=5",
                                 "curriculum.episodes=7", "train.exam_episodes=20"])
    assert learning_differences(base, same) == []
    other = with_overrides(base, ["reward.weights.comfort=1", "agent.gamma=0.9"])
    assert learning_differences(base, other) == ["agent.gamma", "reward.weights.comfort"]
    assert learning_differences(base, with_overrides(base, ["train.exam_episodes=0"])) == ["train.exam_episodes"]


def test_inverse_ttc_stages_step_the_threshold_down_geometrically(tiny, tmp_path):
    """refine.inverse_ttc_stages > 1: that many inverse-TTC stages, alike but for the threshold, which steps
    from refine.inverse_ttc_threshold_first down to refine.inverse_ttc_threshold; each starts from the last."""
    from hybridlane.config import ConfigError
    from hybridlane.experiments.refine import final_run_dir, hinge_thresholds, refine_stages, train_and_refine

    cfg = with_overrides(preset("default"), ["refine.comfort_episodes=3", "refine.inverse_ttc_episodes=5",
                                             "refine.inverse_ttc_stages=3", "refine.inverse_ttc_threshold_first=0.2"])
    stages = refine_stages(cfg)
    assert [(name, n) for name, _, n in stages] == [
        ("comfort", 3), ("inverse-ttc-1", 5), ("inverse-ttc-2", 5), ("inverse-ttc-3", 5)]
    # 0.2 * (0.08 / 0.2) ** (1 / 2) = 0.2 * 0.632456 = 0.126491
    assert [c.reward.inverse_ttc_threshold for _, c, _ in stages[1:]] == pytest.approx([0.2, 0.126491, 0.08], abs=1e-6)
    assert stages[0][1].reward.inverse_ttc_threshold == cfg.reward.inverse_ttc_threshold
    assert len({(c.reward.weights, c.reward.inverse_ttc_delta_2_margin) for _, c, _ in stages[1:]}) == 1
    # without a first threshold every stage has refine.inverse_ttc_threshold
    assert hinge_thresholds(with_overrides(cfg, ["refine.inverse_ttc_threshold_first=0"]).refine) == [0.08] * 3
    # refine.inverse_ttc_last_repeats: more stages at the last threshold, numbered on; the last exam's tolerance
    # (refine.last_exam_tolerance) moves to the last repeat
    repeated = with_overrides(cfg, ["refine.inverse_ttc_last_repeats=2", "refine.exam_tolerance=4",
                                    "refine.last_exam_tolerance=0"])
    stages = refine_stages(repeated)
    assert [name for name, _, _ in stages] == ["comfort"] + [f"inverse-ttc-{i}" for i in range(1, 6)]
    assert [c.reward.inverse_ttc_threshold for _, c, _ in stages[1:]] == pytest.approx(
        [0.2, 0.126491, 0.08, 0.08, 0.08], abs=1e-6)
    assert [c.train.exam_tolerance for _, c, _ in stages] == [4, 4, 4, 4, 4, 0]
    single = with_overrides(preset("default"), ["refine.inverse_ttc_episodes=5", "refine.inverse_ttc_last_repeats=1"])
    assert [(name, c.reward.inverse_ttc_threshold) for name, c, _ in refine_stages(single)] == [
        ("inverse-ttc-1", 0.08), ("inverse-ttc-2", 0.08)]
    with pytest.raises(ConfigError, match="inverse_ttc_stages"):
        with_overrides(preset("default"), ["refine.inverse_ttc_threshold_first=0.2"])
    small = with_overrides(tiny, ["refine.inverse_ttc_episodes=2", "refine.inverse_ttc_stages=2",
                                  "refine.inverse_ttc_threshold_first=0.2"])
    final = train_and_refine(small, 1, "mpdqn", 5, tmp_path / "run", episodes=4, progress=False)
    assert final == final_run_dir(small, tmp_path / "run") == tmp_path / "run" / "refine-inverse-ttc-2"
    first = load_config(tmp_path / "run" / "refine-inverse-ttc-1" / "config.toml")
    second = load_config(final / "config.toml")
    assert first.train.init_policy == str(tmp_path / "run")
    assert second.train.init_policy == str(tmp_path / "run" / "refine-inverse-ttc-1")
    assert (first.reward.inverse_ttc_threshold, second.reward.inverse_ttc_threshold) == (0.2, 0.08)
    assert len(scalars(final)) == 2


def test_refine_stage_set_gives_one_stage_its_settings(tiny, tmp_path):
    """refine.stage_set: each "STAGE:section.field=value" changes that stage's config alone, after the
    stage's own settings (here its exam tolerance); the stage trains with it, a resumed chain keeps it; an
    entry naming no stage, a field the chain sets or a bad assignment is a one-line ConfigError."""
    from hybridlane.config import ConfigError
    from hybridlane.experiments.refine import refine_stages, train_and_refine, training_done

    entries = ['refine.stage_set=["inverse-ttc-2:reward.weights.time_gap=3.5", "inverse-ttc-2:train.exam_tolerance=7", '
               '"inverse-ttc-1:agent.smoothness_temporal=0.25"]']
    base = with_overrides(tiny, ["refine.inverse_ttc_episodes=2", "refine.inverse_ttc_last_repeats=1",
                                 "refine.exam_tolerance=1"])
    cfg = with_overrides(base, entries)
    (_, plain_1, _), (_, plain_2, _) = refine_stages(base)
    (_, first, _), (_, second, _) = refine_stages(cfg)
    assert second.reward.weights.time_gap == 3.5 and second.train.exam_tolerance == 7
    assert first.agent.smoothness_temporal == 0.25 and first.train.exam_tolerance == 1
    assert (first.reward.weights.time_gap, second.agent.smoothness_temporal) == (
        plain_1.reward.weights.time_gap, plain_2.agent.smoothness_temporal) == (0.0, 0.0)
    assert with_overrides(second, ["reward.weights.time_gap=0", "train.exam_tolerance=1"]) == plain_2
    out = tmp_path / "run"
    train_and_refine(cfg, 1, "mpdqn", 5, out, episodes=2, progress=False)
    stored = load_config(out / "refine-inverse-ttc-2" / "config.toml")
    assert stored.reward.weights.time_gap == 3.5 and stored.train.init_policy == str(out / "refine-inverse-ttc-1")
    assert load_config(out / "config.toml").refine.stage_set == cfg.refine.stage_set  # a tuple, read back
    assert training_done(cfg, 1, out, 2)
    with pytest.raises(UsageError, match="agent.smoothness_temporal"):  # the finished stage trained with it
        train_and_refine(base, 1, "mpdqn", 5, out, episodes=2, resume=True, progress=False)
    for entry, message in [
        ("inverse-ttc-3:reward.tau=2", "names no stage of this chain .* inverse-ttc-1, inverse-ttc-2"),
        ("reward.tau=2", "names no stage"),
        ("inverse-ttc-1:train.init_policy=x", "sets train.init_policy, which the chain sets itself"),
        ("inverse-ttc-1:refine.exam_tolerance=2", "sets refine.exam_tolerance, which the chain sets itself"),
        ("inverse-ttc-2:reward.foo=1", "stage inverse-ttc-2: unknown config key 'reward.foo'"),
        ("inverse-ttc-2:agent.demonstration_weight=1", "stage inverse-ttc-2: agent.demonstration_weight needs"),
    ]:
        with pytest.raises(ConfigError, match=message):
            refine_stages(with_overrides(base, [f'refine.stage_set=["{entry}"]']))
    with pytest.raises(ConfigError, match="refine.stage_set: expected a list of strings"):
        with_overrides(base, ["refine.stage_set=inverse-ttc-1:reward.tau=2"])
    # a stage's demonstrator is checked before anything trains
    demo = with_overrides(base, ['refine.stage_set=["inverse-ttc-1:train.baseline_share=0.5", '
                                 '"inverse-ttc-1:train.baseline_controller=scripted-pass"]'])
    with pytest.raises(UsageError, match="scenarios 1, 2, 4, not 3"):
        train_and_refine(demo, 3, "mpdqn", 0, tmp_path / "r3", episodes=2, progress=False)
    assert not (tmp_path / "r3").exists()


def test_refine_last_exam_ensemble_is_the_last_stages_alone(tiny):
    """refine.last_exam_ensemble: train.exam_ensemble of the chain's last stage, whose policy is the run's; the
    other stages' policies are the next one's start, so refine.stage_set may not give them one."""
    from hybridlane.config import ConfigError
    from hybridlane.experiments.refine import refine_stages

    base = with_overrides(tiny, ["train.exam_episodes=3", "refine.inverse_ttc_episodes=2",
                                 "refine.inverse_ttc_last_repeats=1"])
    cfg = with_overrides(base, ["refine.last_exam_ensemble=3"])
    assert [stage.train.exam_ensemble for _, stage, _ in refine_stages(cfg)] == [0, 3]
    assert [stage.train.exam_ensemble for _, stage, _ in refine_stages(base)] == [0, 0]
    assert [s.train.exam_tolerance for _, s, _ in refine_stages(cfg)] == [s.train.exam_tolerance
                                                                          for _, s, _ in refine_stages(base)]
    with pytest.raises(ConfigError, match="train.exam_ensemble in stage inverse-ttc-1, whose policy is the next"):
        refine_stages(with_overrides(base, ['refine.stage_set=["inverse-ttc-1:train.exam_ensemble=2"]']))
    last = with_overrides(base, ['refine.stage_set=["inverse-ttc-2:train.exam_ensemble=2"]'])
    assert [stage.train.exam_ensemble for _, stage, _ in refine_stages(last)] == [0, 2]


def test_exam_tolerance_over_chain_floors_the_later_stages_exams(tiny, tmp_path):
    """refine.exam_tolerance_over = chain: the stages after the first hold their exams with train.exam_floor
    = the first stage's start's exam successes minus the tolerance (the same exam starts in every stage)."""
    from hybridlane.experiments.checks import EXAM_NAME
    from hybridlane.experiments.refine import final_run_dir, train_and_refine, training_done

    from hybridlane.experiments.refine import chain_exam_floor

    cfg = with_overrides(tiny, ["train.keep_best=true", "train.check_episodes=2", "train.exam_episodes=3",
                                "train.exam_candidates=2", "refine.exam_tolerance=1", "refine.inverse_ttc_episodes=2",
                                "refine.inverse_ttc_stages=3", "refine.exam_tolerance_over=chain"])
    out = tmp_path / "run"
    train_and_refine(cfg, 1, "mpdqn", 5, out, episodes=2, progress=False)
    first = json_load(out / "refine-inverse-ttc-1" / EXAM_NAME)
    start = next(c for c in first["candidates"] if c["episode"] == 0)
    floor = chain_exam_floor(out / "refine-inverse-ttc-1", 1)
    assert floor == max(0, start["exam_score"][0] - 1) and first["exam_floor"] == 0
    for name in ("refine-inverse-ttc-2", "refine-inverse-ttc-3"):
        assert json_load(out / name / EXAM_NAME)["exam_floor"] == floor
        assert load_config(out / name / "config.toml").train.exam_floor == floor
    assert training_done(cfg, 1, out, 2) and final_run_dir(cfg, out) == out / "refine-inverse-ttc-3"
    # a tiny policy passes few exam starts: a first stage whose start passed 3 of 3 floors the others at 2
    (out / "fake").mkdir()
    (out / "fake" / EXAM_NAME).write_text(__import__("json").dumps(
        {"candidates": [{"episode": 8, "exam_score": [1, 3, -0.5, 1.0]}, {"episode": 0, "exam_score": [3, 3, -2.0, 1.0]}]}))
    assert chain_exam_floor(out / "fake", 1) == 2 and chain_exam_floor(out / "fake", 5) == 0
    with pytest.raises(UsageError, match="no row for its start"):
        chain_exam_floor(out / "refine-comfort-missing", 1)


def test_draw_stream_derives_a_seed_of_its_own():
    """train.draw_stream: 0 is the draw seed itself (train.draw_seed, else the run's); k > 0 a seed of its
    own for each (draw seed, k), the same every time."""
    from hybridlane.experiments.train import draw_seed

    assert draw_seed(3) == 3 and draw_seed(3, 7) == 7 and draw_seed(3, -1, 0) == 3
    streams = {draw_seed(s, -1, k) for s in (3, 4) for k in (1, 2)}
    assert len(streams) == 4 and not streams & {3, 4} and all(0 <= d < 2 ** 31 for d in streams)
    assert draw_seed(3, -1, 1) == draw_seed(3, -1, 1) and draw_seed(3, 7, 1) == draw_seed(7, -1, 1)


def test_stage_retries_train_a_stage_that_kept_its_start_again(tiny, tmp_path, monkeypatch):
    """refine.stage_retries: a stage whose exam keeps its start trains again from that start on draws of its own
    (train.draw_stream K, in refine-<stage>-retry-K), at most that many times; the next stage starts from the
    last try, the last stage's last try is the run's policy; a finished chain resumes without training."""
    from hybridlane.config import ConfigError
    from hybridlane.experiments.refine import final_run_dir, refine_stages, train_and_refine, training_done

    cfg = with_overrides(tiny, ["train.keep_best=true", "train.check_episodes=2", "train.exam_episodes=3",
                                "train.exam_candidates=2", "refine.inverse_ttc_episodes=2",
                                "refine.inverse_ttc_stages=2", "refine.stage_retries=2"])
    real = train_module.exam_winner
    # the exams of: the training, stage 1, its retry 1, stage 2, its retries 1 and 2
    picks = iter([None, "start", "other", "start", "start", "start"])

    def scripted(results, *args, **kwargs):
        pick = next(picks)
        episodes = [r["episode"] for r in results]
        if pick is None:
            return real(results, *args, **kwargs)
        return episodes.index(0) if pick == "start" else next(i for i, e in enumerate(episodes) if e != 0)

    monkeypatch.setattr(train_module, "exam_winner", scripted)
    out = tmp_path / "run"
    final = train_and_refine(cfg, 1, "mpdqn", 5, out, episodes=2, progress=False)
    assert next(picks, "done") == "done"  # six exams, no more
    assert sorted(p.name for p in out.iterdir() if p.name.startswith("refine-")) == [
        "refine-inverse-ttc-1", "refine-inverse-ttc-1-retry-1", "refine-inverse-ttc-2",
        "refine-inverse-ttc-2-retry-1", "refine-inverse-ttc-2-retry-2"]
    assert final == final_run_dir(cfg, out) == out / "refine-inverse-ttc-2-retry-2" and training_done(cfg, 1, out, 2)
    stored = {name: load_config(out / f"refine-{name}" / "config.toml").train for name in (
        "inverse-ttc-1", "inverse-ttc-1-retry-1", "inverse-ttc-2", "inverse-ttc-2-retry-2")}
    assert [t.draw_stream for t in stored.values()] == [0, 1, 0, 2]
    assert stored["inverse-ttc-1"].init_policy == stored["inverse-ttc-1-retry-1"].init_policy == str(out)
    assert stored["inverse-ttc-2"].init_policy == stored["inverse-ttc-2-retry-2"].init_policy == str(
        out / "refine-inverse-ttc-1-retry-1")  # the next stage starts from the try that moved on

    def training(run):
        return [(r["return"], r["critic_loss"]) for r in scalars(run)]

    assert training(out / "refine-inverse-ttc-1-retry-1") != training(out / "refine-inverse-ttc-1")
    before = scalars(final)
    assert train_and_refine(cfg, 1, "mpdqn", 5, out, episodes=2, resume=True, progress=False) == final
    assert scalars(final) == before
    # without retries the same directory's final policy is the last stage's first try
    assert final_run_dir(with_overrides(cfg, ["refine.stage_retries=0"]), out) == out / "refine-inverse-ttc-2"
    with pytest.raises(ConfigError, match="refine.stage_retries: stage inverse-ttc-1 holds no exam"):
        refine_stages(with_overrides(cfg, ["train.exam_episodes=0"]))


def test_train_and_refine_chains_the_stages_and_resumes(tiny, tmp_path, capsys):
    """Each stage is a run of its own that starts from the policy the stage before kept; a finished
    chain is left as it is on resume; a longer stage resumes where it stopped."""
    from hybridlane.experiments.refine import final_run_dir, train_and_refine, training_done

    cfg = with_overrides(tiny, ["refine.comfort_episodes=4", "refine.inverse_ttc_episodes=4"])
    out = tmp_path / "run"
    final = train_and_refine(cfg, 1, "mpdqn", 5, out, episodes=8, progress=False)
    assert final == final_run_dir(cfg, out) == out / "refine-inverse-ttc" and training_done(cfg, 1, out, 8)
    comfort, hinge = load_config(out / "refine-comfort" / "config.toml"), load_config(final / "config.toml")
    assert comfort.train.init_policy == str(out) and hinge.train.init_policy == str(out / "refine-comfort")
    assert comfort.reward.weights.comfort == 10.0 and hinge.reward.weights.inverse_ttc == 1000.0
    assert len(scalars(out)) == 8 and len(scalars(out / "refine-comfort")) == len(scalars(final)) == 4
    assert [r["epsilon"] for r in scalars(final)] == ["0.05"] * 4
    before = scalars(final)
    assert train_and_refine(cfg, 1, "mpdqn", 5, out, episodes=8, resume=True, progress=False) == final
    assert scalars(final) == before  # nothing retrained
    longer = with_overrides(cfg, ["refine.inverse_ttc_episodes=8"])
    assert not training_done(longer, 1, out, 8)
    train_and_refine(longer, 1, "mpdqn", 5, out, episodes=8, resume=True, progress=False)
    assert scalars(final)[:4] == before and len(scalars(final)) == 8
    # a stage stopped before its first checkpoint (scalars, config, no checkpoint) starts over, as if new
    from hybridlane.agents.checkpoint import CHECKPOINT_NAME
    from hybridlane.experiments.train import discard_unstarted

    whole = scalars(final)
    (final / CHECKPOINT_NAME).unlink()
    lines = (final / "scalars.csv").read_text().splitlines(keepends=True)
    (final / "scalars.csv").write_text("".join(lines[:4]))  # the header and 3 episodes
    (final / "notes.txt").write_text("a user's file")
    assert not training_done(longer, 1, out, 8)
    capsys.readouterr()
    train_and_refine(longer, 1, "mpdqn", 5, out, episodes=8, resume=True, progress=False)
    assert f"{final}: stopped before its first checkpoint, starting it over" in capsys.readouterr().err
    assert scalars(final) == whole  # the same 8 episodes again, from the comfort stage's policy
    assert (final / "notes.txt").read_text() == "a user's file"  # only what train writes goes
    discard_unstarted(final)  # a run with its checkpoint is left alone
    assert (final / "scalars.csv").exists() and (final / CHECKPOINT_NAME).exists()


def test_curriculum_trains_scenario_3_from_a_scenario_1_policy(tiny, tmp_path, capsys):
    """curriculum.scenario_3_from = 1: scenario 3's run starts from the final policy of a scenario-1 run
    of the same config and seed (trained first in from-s1/, or a finished one given), with the
    curriculum's epsilon and episodes; the scenario-1 run equals one trained on its own."""
    from hybridlane.experiments.refine import curriculum_dir, train_and_refine, training_done
    from hybridlane.experiments.train import curriculum_source, episode_budget

    cfg = with_overrides(tiny, ["curriculum.scenario_3_from=1", "curriculum.episodes=6",
                                "curriculum.epsilon_start=0.5", "curriculum.epsilon_decay_episodes=4"])
    assert [curriculum_source(cfg, s) for s in (1, 2, 3, 4)] == [0, 0, 1, 0] and curriculum_source(preset("paper"), 3) == 0
    assert episode_budget(cfg, 3) == 6 and episode_budget(cfg, 1) == cfg.train.episodes
    out = tmp_path / "s3"
    final = train_and_refine(cfg, 3, "mpdqn", 5, out, progress=False, source_episodes=8)
    source = curriculum_dir(out, 1)
    assert final == out and training_done(cfg, 1, source, 8) and training_done(cfg, 3, out)
    assert f"training scenario 1 first in {source}" in capsys.readouterr().err
    stored = load_config(out / "config.toml")
    assert stored.train.init_policy == str(source) and load_config(source / "config.toml").train.init_policy == ""
    # epsilon_at per round of num_envs = 4 episodes: 0.5 at episode 0, epsilon_end from episode 4
    assert [float(r["epsilon"]) for r in scalars(out)] == pytest.approx([0.5] * 4 + [cfg.agent.epsilon_end] * 2)
    alone = train(cfg, 1, "mpdqn", 5, tmp_path / "s1", episodes=8, progress=False)
    assert scalars(alone) == scalars(source)  # the start is the scenario-1 run of this config and seed
    # A finished scenario-1 run given as the source is used as it is: nothing is trained in from-s1/.
    again = train_and_refine(cfg, 3, "mpdqn", 5, tmp_path / "s3b", progress=False, source_run=alone,
                             source_episodes=8)
    assert not curriculum_dir(again, 1).exists() and scalars(again) == scalars(out)
    # A given train.init_policy is the start instead of the source's policy.
    given = train_and_refine(with_overrides(cfg, [f"train.init_policy={alone}"]), 3, "mpdqn", 5, tmp_path / "s3c",
                             progress=False)
    assert not curriculum_dir(given, 1).exists() and scalars(given) == scalars(out)
    # With refine stages, scenario 3 starts from the source's training (not its stages) and refines itself.
    refined = train_and_refine(with_overrides(cfg, ["refine.comfort_episodes=2"]), 3, "mpdqn", 5, tmp_path / "s3r",
                               progress=False, source_episodes=8)
    first = curriculum_dir(tmp_path / "s3r", 1)
    assert refined == tmp_path / "s3r" / "refine-comfort" and scalars(tmp_path / "s3r") == scalars(out)
    assert load_config(tmp_path / "s3r" / "config.toml").train.init_policy == str(first)
    assert scalars(first) == scalars(alone) and not (first / "refine-comfort").exists()
    # A run interrupted after its source, before its own first checkpoint, resumes by training itself.
    import shutil

    shutil.copytree(source, curriculum_dir(tmp_path / "s3i", 1))
    assert train_and_refine(cfg, 3, "mpdqn", 5, tmp_path / "s3i", resume=True, progress=False,
                            source_episodes=8) == tmp_path / "s3i"
    assert scalars(tmp_path / "s3i") == scalars(out)
    with pytest.raises(UsageError, match="nothing to resume"):  # before any source trains
        train_and_refine(cfg, 3, "mpdqn", 5, tmp_path / "s3n", resume=True, progress=False, source_episodes=8)
    assert not (tmp_path / "s3n").exists()
    # A finished chain is left as it is on resume; an existing run without resume is an error.
    assert train_and_refine(cfg, 3, "mpdqn", 5, out, resume=True, progress=False, source_episodes=8) == out
    with pytest.raises(UsageError, match="already holds a run"):
        train_and_refine(cfg, 3, "mpdqn", 5, out, progress=False, source_episodes=8)


def test_a_fine_tune_keeps_its_starting_policy_unless_a_check_beats_it(tiny, tmp_path, monkeypatch):
    """With train.init_policy and keep_best the starting networks are checked first (episode 0):
    if no later check scores as high, the run's policy is the one it started from."""
    from hybridlane.agents.checkpoint import POLICY_FORMAT, read_msgpack

    first = train(tiny, 1, "mpdqn", 5, tmp_path / "first", episodes=8, progress=False)
    scores = iter(range(100, 0, -1))  # every check scores lower than the one before
    monkeypatch.setattr(train_module, "check_score", lambda checks, baseline=None, measures=None: (next(scores), 0.0))
    cfg = with_overrides(tiny, [f"train.init_policy={first}", "train.keep_best=true"])
    tuned = train(cfg, 1, "mpdqn", 6, tmp_path / "tuned", episodes=8, progress=False)
    assert read_msgpack(tuned / "policy.msgpack", POLICY_FORMAT)["episode"] == 0
    start = load_policy(first)
    for x, y in zip(leaves((start.actor_params, start.critic_params)),
                    leaves((load_policy(tuned).actor_params, load_policy(tuned).critic_params))):
        np.testing.assert_array_equal(x, y)
    scores = iter(range(1, 100))  # every check beats the one before: the last is kept
    monkeypatch.setattr(train_module, "check_score", lambda checks, baseline=None, measures=None: (next(scores), 0.0))
    later = train(cfg, 1, "mpdqn", 6, tmp_path / "later", episodes=8, progress=False)
    assert read_msgpack(later / "policy.msgpack", POLICY_FORMAT)["episode"] == 8
    # with an exam the start stays among its candidates though every later check outranks it (session 8's
    # s2 seed 0 kept a worse policy because its start had dropped out)
    scores = iter(range(1, 100))
    monkeypatch.setattr(train_module, "check_score", lambda checks, baseline=None, measures=None: (next(scores), 0.0))
    exam = train(with_overrides(cfg, ["train.exam_episodes=2", "train.exam_candidates=2"]), 1, "mpdqn", 6,
                 tmp_path / "exam", episodes=8, progress=False)
    doc = json_load(exam / "exam.json")
    assert [c["episode"] for c in doc["candidates"]] == [8, 0]
    assert doc["policy_episode"] == 0  # the exam scores the candidates in that order: the start's is higher
    assert sorted(p.name for p in (exam / "candidates").iterdir()) == ["check-000000.msgpack", "check-000008.msgpack"]


def test_evaluate_takes_a_runs_final_stage(tiny, tmp_path, capsys):
    """A run directory with refine stages evaluates as its final stage's policy (evaluate.final_policy); the
    first stage's is RUN/policy.msgpack; a run whose stage has not started is its own."""
    import shutil

    from hybridlane.cli import main as cli_main
    from hybridlane.experiments.evaluate import final_policy
    from hybridlane.experiments.refine import train_and_refine
    from hybridlane.experiments.train import episodes_done

    run = tmp_path / "run"
    final = train_and_refine(with_overrides(tiny, ["refine.inverse_ttc_episodes=4"]), 1, "mpdqn", 5, run, episodes=4,
                             progress=False)
    assert final == run / "refine-inverse-ttc"
    assert final_policy(str(run)) == str(final)
    assert final_policy(str(final)) == str(final)
    assert final_policy(str(run / "policy.msgpack")) == str(run / "policy.msgpack")
    assert final_policy("pretrained:s1") == "pretrained:s1"
    assert cli_main(["evaluate", "--policy", str(run), "--episodes", "1", "--out", str(tmp_path / "eval"),
                     "--no-progress"]) == 0
    assert f"evaluating its final one, {final}" in capsys.readouterr().err
    shutil.rmtree(final)
    assert final_policy(str(run)) == str(run)
    # A finished run reused under stages it was not trained with (reproduce reuses trainings): its
    # config.toml then names them, so the run directory still means the final stage.
    plain = tmp_path / "plain"
    train_and_refine(tiny, 1, "mpdqn", 5, plain, episodes=4, progress=False)
    assert final_policy(str(plain)) == str(plain)
    staged = train_and_refine(with_overrides(tiny, ["refine.inverse_ttc_episodes=4"]), 1, "mpdqn", 5, plain,
                              episodes=4, resume=True, progress=False)
    assert episodes_done(plain) == 4 and final_policy(str(plain)) == str(staged) == str(plain / "refine-inverse-ttc")


def test_dual_update_moves_a_multiplier_by_its_measure_over_the_target():
    from hybridlane.experiments.train import dual_update

    # C 0.6 against a target of 0.5 x MOBIL+IDM's 0.8 = 0.4: ratio 1.5, weight x 1.5 ** 0.5
    assert dual_update(2.0, 0.6, 0.8, 0.5, 0.5, 0.1, 100.0) == pytest.approx(2.0 * 1.5 ** 0.5)
    assert dual_update(2.0, 0.2, 0.8, 0.5, 0.5, 0.1, 100.0) == pytest.approx(2.0 * 0.5 ** 0.5)  # below: lowered
    assert dual_update(2.0, 0.4, 0.8, 0.5, 0.5, 0.1, 100.0) == pytest.approx(2.0)  # on target: unchanged
    assert dual_update(2.0, 0.0, 0.8, 0.5, 0.5, 0.1, 100.0) == pytest.approx(2.0 * 0.5 ** 0.5)  # ratio >= 1/2
    assert dual_update(2.0, 8.0, 0.8, 0.5, 0.5, 0.1, 100.0) == pytest.approx(2.0 * 2.0 ** 0.5)  # and <= 2
    assert dual_update(2.0, 0.0, 0.8, 0.5, 0.5, 1.5, 100.0) == 1.5  # never under the floor
    assert dual_update(90.0, 8.0, 0.8, 0.5, 0.5, 0.1, 100.0) == 100.0  # nor over the ceiling
    assert dual_update(2.0, 0.6, 0.8, 0.5, 0.0, 0.1, 100.0) == pytest.approx(2.0)  # rate 0: a fixed weight


def test_dual_measure_of_each_constrained_term():
    from hybridlane.experiments.train import dual_measure

    baseline = {"comfort": 0.3, "max_inverse_ttc": 0.1}
    checks = [{"comfort": 0.2, "max_inverse_ttc": 0.05, "criteria": {"time_gap": True}},
              {"comfort": 0.4, "max_inverse_ttc": 0.15, "criteria": {"time_gap": False}},
              {"comfort": 0.6, "max_inverse_ttc": 0.10, "criteria": {"time_gap": False}},
              {"comfort": 0.2, "max_inverse_ttc": 0.10, "criteria": {"time_gap": True}}]
    assert dual_measure("comfort", checks, baseline) == pytest.approx((0.35, 0.3))
    assert dual_measure("inverse_ttc", checks, baseline) == pytest.approx((0.1, 0.1))
    assert dual_measure("time_gap", checks, baseline) == (0.5, 1.0)  # 2 of 4 miss criterion 5
    for c in checks:
        c["criteria"]["time_gap"] = None  # scenarios 1 and 3: no criterion 5, the weight stays
    assert dual_measure("time_gap", checks, baseline) is None


def test_dual_rewards_price_the_replay_at_the_current_weights():
    from hybridlane.experiments.train import dual_rewards

    batch = {"reward": np.array([[-1.0, 2.0]], np.float32), "costs": np.array([[[-3.0, -0.5], [0.0, -2.0]]], np.float32),
             "k": np.array([[0, 1]])}
    out = dual_rewards(batch, np.array([0.1, 0.01]))  # (weight now - configured) x training scale per term
    np.testing.assert_allclose(out["reward"], [[-1.0 - 0.3 - 0.005, 2.0 - 0.02]], rtol=1e-6)
    assert "costs" not in out and out["k"] is batch["k"] and "costs" in batch  # the replay's own arrays untouched


def test_constraint_targets_adapt_the_weights_through_the_checks(tiny, tmp_path):
    dual = ["train.check_success=criteria", "train.check_episodes=2", "train.comfort_target=0.01",
            "train.inverse_ttc_target=100", "reward.weights.inverse_ttc=5", "train.dual_rate=0.5"]
    cfg = with_overrides(tiny, dual)
    rows = scalars(train(cfg, 1, "mpdqn", 5, tmp_path / "dual", episodes=12, progress=False))
    checks = [r for r in rows if r["check_comfort"] != ""]
    assert len(checks) == 3
    weight = 0.3  # reward.weights.comfort of default: the multiplier's start and floor
    from hybridlane.experiments.checks import check_baseline, check_seed

    baseline = check_baseline(1, cfg, [0, check_seed(5, 1)], [False, True])
    for r in checks:  # each check's step, from its own measure (C far above 1% of MOBIL+IDM's: raised)
        ratio = min(float(r["check_comfort"]) / (0.01 * baseline["comfort"]), 2.0)  # a step's ratio is at most 2
        weight = min(weight * ratio ** 0.5, 100.0)
        assert float(r["comfort_weight"]) == pytest.approx(weight)
    assert float(checks[-1]["comfort_weight"]) > 0.3
    assert all(float(r["inverse_ttc_weight"]) == 5.0 for r in rows)  # far below its target: held at its floor
    # the raised weight prices the training: the same episodes without the targets learn otherwise
    plain = scalars(train(with_overrides(tiny, dual[:2] + ["reward.weights.inverse_ttc=5"]), 1, "mpdqn", 5,
                          tmp_path / "plain", episodes=12, progress=False))
    assert [r["return"] for r in plain[:4]] == [r["return"] for r in rows[:4]]  # before the first check
    assert [r["critic_loss"] for r in plain[4:]] != [r["critic_loss"] for r in rows[4:]]
    # and a resumed run repeats it, multipliers included (they are in the checkpoint)
    half = train(cfg, 1, "mpdqn", 5, tmp_path / "half", episodes=8, progress=False)
    assert scalars(train(cfg, 1, "mpdqn", 5, half, episodes=12, resume=True, progress=False)) == rows


def test_constraint_targets_need_criteria_checks_and_a_weight():
    from hybridlane.config import ConfigError

    with pytest.raises(ConfigError, match="check_success"):
        with_overrides(preset("default"), ["train.comfort_target=0.8", "train.check_success=lanes"])
    with pytest.raises(ConfigError, match="reward.weights.inverse_ttc above 0"):
        with_overrides(preset("default"), ["train.inverse_ttc_target=0.9"])
    with pytest.raises(ConfigError, match="comfort_weight_max"):
        with_overrides(preset("default"), ["train.comfort_target=0.8", "train.comfort_weight_max=0.1"])
    assert with_overrides(preset("default"), ["train.comfort_target=0.8"]).train.comfort_target == 0.8


def test_the_greedy_failure_test_reruns_each_start(tmp_path):
    """train.failed_start_test = "greedy": a training start counts as failed when the networks after its round,
    run greedily from it (under the training episodes' perturbation), miss any of criteria 1-5; exploring
    episodes that end off the road do not count when the greedy rerun passes."""
    from importlib import resources

    from hybridlane.experiments.checks import criteria_check

    with resources.as_file(resources.files("hybridlane").joinpath("pretrained", "s1.toml")) as path:
        cfg = with_overrides(load_config(path), [
            "train.init_policy=pretrained:s1", "agent.learning_starts=1000000",  # no update: the networks stay s1's
            "agent.epsilon_start=1.0", "agent.epsilon_decay_episodes=100", "train.num_envs=8", "train.keep_best=false",
            "train.check_episodes=1", "train.exam_episodes=0", "train.perturb_scale=2",
            "train.failed_start_share=0.25", "train.failed_start_test=greedy"])
    rows = scalars(train(cfg, 1, "mpdqn", 0, tmp_path / "r", episodes=8, progress=False))
    reruns = criteria_check(load_policy("pretrained:s1"), 1, train_module.training_env_config(cfg),
                            [int(r["start_seed"]) for r in rows], [True] * len(rows))
    assert [r["start_failed"] for r in rows] == [str(int(not x["success"])) for x in reruns]
    assert {r["start_failed"] for r in rows} == {"0", "1"}
    assert "0" in [r["start_failed"] for r in rows if r["collision"] == "1" or r["boundary_exit"] == "1"]
