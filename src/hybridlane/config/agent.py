"""Hyperparameters of the P-DQN / MP-DQN agent (Sec. 2.4, 3, Algorithm 1) and of a training run.

``AgentConfig()`` and ``TrainConfig()`` are the ``paper`` preset: the values Sec. 3
fixes (learning rates, gamma, batch, epsilon, reward scale, episodes) and, for what
it leaves open, a default whose reason is in the field's ``doc``. The ``default``
preset's departures are in ``PRESETS`` (config/__init__.py) and docs/agent.md.
"""

from __future__ import annotations

from dataclasses import dataclass

from hybridlane.config.fields import param


@dataclass(frozen=True)
class AgentConfig:
    algo: str = param(
        "pdqn", "", "Sec. 2.4 (P-DQN); Bester et al. 2019 (MP-DQN)", choices=("pdqn", "mpdqn"),
        doc="pdqn: one critic pass sees every k's parameters; mpdqn: the multi-pass critic, Q_k sees only x_k",
    )
    actor_lr: float = param(1e-4, "", "Sec. 3, learning rate alpha (omega)", lo=0.0, lo_open=True)
    critic_lr: float = param(1e-4, "", "Sec. 3, learning rate beta (theta)", lo=0.0, lo_open=True)
    gamma: float = param(0.9, "", "Sec. 3, discount factor (per decision step)", lo=0.0, hi=1.0)
    batch_size: int = param(128, "transitions", "Sec. 3, minibatch size B", lo=1)
    epsilon_start: float = param(
        0.05, "", "Sec. 3, epsilon-greedy 0.05", lo=0.0, hi=1.0,
        doc="epsilon at episode 0; the paper's constant 0.05 is start = end",
    )
    epsilon_end: float = param(0.05, "", "Sec. 3, epsilon-greedy 0.05", lo=0.0, hi=1.0)
    epsilon_decay_episodes: int = param(
        0, "episodes", "ours", lo=0,
        doc="linear decay from epsilon_start to epsilon_end over this many episodes; 0 = constant (the paper)",
    )
    replay_size: int = param(
        100_000, "transitions", "ours", lo=1,
        doc="the paper gives none; 100k holds ~1,200 episodes of scenario 1 at 0.5 s steps, ~250 at 0.1 s",
    )
    learning_starts: int = param(
        1_000, "transitions", "ours", lo=0,
        doc="uniform-ish data before the first update, so the first batches are not one episode's start",
    )
    updates_per_transition: float = param(
        1.0, "", "Algorithm 1 (one update per step)", lo=0.0, lo_open=True,
        doc="gradient updates per stored transition (replay ratio)",
    )
    critic_target_rate: float = param(
        0.01, "", "ours (Bester et al. 2019 use soft target networks)", lo=0.0, lo_open=True, hi=1.0,
        doc="Polyak rate of the critic's target network in Eq. 28; 1.0 = no target network (Eq. 28 literally)",
    )
    actor_target_rate: float = param(
        0.01, "", "ours (as critic_target_rate)", lo=0.0, lo_open=True, hi=1.0,
        doc="Polyak rate of the actor's target network that gives x_k(s') in Eq. 28; 1.0 = none",
    )
    max_grad_norm: float = param(
        10.0, "", "ours (Bester et al. 2019 clip at 10)", lo=0.0,
        doc="global gradient-norm clip of each network's update; 0 = no clipping",
    )
    conv_features: int = param(
        16, "", "Sec. 3 'additional convolutional layer' (DECISIONS.md reading)", lo=1,
        doc="channels of the kernel-1 1-D convolution shared by the four neighbours' five features",
    )
    hidden_size: int = param(
        64, "", "ours (Fig. 3 is not in the source)", lo=1,
        doc="width of each dense layer; 128 measured at about half the updates/s on one core (benchmarks/bench_agent.py)",
    )
    hidden_layers: int = param(2, "", "ours (Fig. 3 is not in the source)", lo=1, doc="dense layers after the encoder")
    parameter_noise: float = param(
        0.0, "", "ours (the paper explores by epsilon only)", lo=0.0,
        doc="std of Gaussian noise on greedy actions' parameters, as a fraction of each range; 0 = none",
    )
    smoothness_temporal: float = param(
        0.0, "", "ours: CAPS's temporal term (Mysore et al. 2021); the paper has none", lo=0.0,
        doc="lambda_T: the actor loss (Eq. 27) plus lambda_T x mean over non-terminal transitions of "
            "||x(s) - x(s')||^2, each parameter scaled to [-1, 1] of its range: a policy whose accelerations "
            "change less from one decision to the next (less jitter in Eq. 29's C); 0 = Eq. 27 alone",
    )
    actor_delay: int = param(
        0, "updates", "ours: critic warm-up before fine-tuning (the paper trains both from the start)", lo=0,
        doc="the first this many updates of a run train the critic alone (Eq. 26) and leave the actor and its "
            "optimiser as they are: a run that starts from train.init_policy under another reward first learns "
            "that policy's Q before Eq. 27 climbs it; 0 = Algorithm 1",
    )
    anchor_weight: float = param(
        0.0, "", "ours: TD3+BC's behaviour term (Fujimoto and Gu 2021); the paper has none", lo=0.0,
        doc="lambda_A: the actor loss (Eq. 27) plus lambda_A x mean ||u(s) - u_0(s)||^2 at the batch's states, u_0 "
            "the [-1, 1] output of train.init_policy's actor, so that fine-tuning moves the start's commands only "
            "where the critic pays for it; needs train.init_policy; 0 = Eq. 27",
    )
    demonstration_weight: float = param(
        0.0, "", "ours: the behaviour-cloning loss with a Q-filter of Nair et al. 2018 (demonstrations in DDPG); "
        "the paper has none (docs/research-log.md, session 29)", lo=0.0,
        doc="lambda_D: the actor loss (Eq. 27) plus lambda_D x the mean, over the batch's demonstrated transitions "
            "(train.baseline_share's) where Q(s, k_D, x_D) > Q(s, k_D, x_kD(s)), of ||u_kD(s) - u_D||^2: the actor's "
            "[-1, 1] command for the demonstrated k moves towards the demonstrator's only where the critic rates "
            "the demonstrator's higher; needs a baseline share; 0 = Eq. 27",
    )
    anchor_k_weight: float = param(
        0.0, "", "ours: DQfD's large-margin loss (Hester et al. 2018); the paper has none", lo=0.0,
        doc="mu: the critic loss (Eq. 26) plus mu x mean [max_k (Q(s, k, x_k) + m [k != k_0]) - Q(s, k_0, x_k0)], "
            "k_0(s) train.init_policy's greedy lane decision: the critic keeps the start's k unless its TD "
            "values beat it by more than the margin; needs train.init_policy; 0 = Eq. 26",
    )
    anchor_k_margin: float = param(
        0.05, "", "ours: the margin of tools/s4_clone.py's clones, which fit k the same way", lo=0.0,
        doc="m of anchor_k_weight's loss, in the critic's units (rewards x reward.training_scale)",
    )
    scale_inputs: bool = param(
        True, "", "ours",
        doc="divide the 24 inputs by observation.normalisation_scale inside the networks (gaps reach 700 m, "
            "lane offsets 0.01 m); ignored when observation.normalize already does it",
    )


@dataclass(frozen=True)
class TrainConfig:
    episodes: int = param(2000, "episodes", "Sec. 4.2.1 (2,000 episodes, scenarios 1-3)", lo=1)
    episodes_scenario_4: int = param(3000, "episodes", "Sec. 4.2.1 (3,000 episodes, scenario 4)", lo=1)
    num_envs: int = param(
        8, "", "ours (speed)", lo=1,
        doc="episodes run in lockstep with one batched act call; each round starts num_envs episodes",
    )
    updates_per_call: int = param(
        8, "updates", "ours (speed)", lo=1,
        doc="gradient updates per compiled call (lax.scan); pending updates wait for a full call",
    )
    perturb_starts: bool = param(
        False, "", "ours (the paper trains on its scenarios' one start)",
        doc="start every training episode perturbed as the evaluation does (traffic.perturb_*); "
            "the greedy checks stay unperturbed",
    )
    perturb_scale: float = param(
        1.0, "", "ours (docs/research-log.md, session 10)", lo=0.0,
        doc="the training episodes' perturbation (traffic.perturb_position and perturb_speed) times this: wider "
            "starts than the evaluation's for a policy that must hold on all of them; the checks, the exam and "
            "the evaluation keep traffic's",
    )
    failed_start_share: float = param(
        0.0, "", "ours (as prioritized level replay, Jiang et al. 2021; docs/research-log.md, session 26)",
        lo=0.0, hi=1.0,
        doc="this share of each round's training episodes starts again from the starts of earlier training "
            "episodes that ended outside criteria 1-2 (a collision, a road exit, or an end outside the ideal "
            "lane's centre +- success_offset), drawn from the failed_start_pool latest; a start replayed leaves "
            "the pool unless it fails again: the rare starts the evaluation's all-episode criteria miss on get "
            "more of the training; 0 = none",
    )
    failed_start_pool: int = param(
        64, "starts", "ours", lo=1, doc="how many of the latest failed training starts failed_start_share draws from",
    )
    failed_start_test: str = param(
        "episode", "", "ours (docs/research-log.md, session 27)", choices=("episode", "greedy"),
        doc="what makes a training start failed for failed_start_share: episode = the training episode's own "
            "end (criteria 1-2, under exploration); greedy = the start run again greedily by the networks after "
            "its round, missing any of criteria 1-5 (one greedy episode more per training episode)",
    )
    baseline_share: float = param(
        0.0, "", "ours (as demonstrations in DQfD, Hester et al. 2018, without its margin loss; "
        "docs/research-log.md, session 28)", lo=0.0, hi=1.0,
        doc="this share of each round's training episodes is driven by baseline_controller (its action held for the "
            "decision step) instead of the networks, and its transitions are stored as the agent's: off-policy "
            "data of a patient pass that the learned manoeuvre does not explore; the checks, the exam and the "
            "evaluation are the networks' alone; 0 = none",
    )
    baseline_share_decay: float = param(
        0.0, "", "ours (the guide's share falls over training, as in jump-start RL, Uchendu et al. 2023; "
        "docs/research-log.md, session 29)", lo=0.0, hi=1.0,
        doc="baseline_share falls linearly from its value at the run's first episode to 0 at this fraction of the "
            "run's episodes (a refine stage's own), so the run ends on the networks' own episodes; 0 = a constant share",
    )
    baseline_controller: str = param(
        "mobil-idm", "", "ours (docs/research-log.md, session 29)", choices=("mobil-idm", "scripted-pass"),
        doc="who drives baseline_share's episodes: mobil-idm = the Sec. 4.2 baseline; scripted-pass = the "
            "scripted patient pass (baselines/scripted_pass.py, config.scripted_pass; scenarios 1, 2 and 4), "
            "which passes V2 and never lingers"
    )
    baseline_filter: str = param(
        "none", "", "ours (docs/research-log.md, session 28)", choices=("none", "criteria"),
        doc="which of baseline_share's episodes (baseline_controller's) reach the replay buffer: none = every one; "
            "criteria = those without a collision or exit whose longest spell off the ideal lane, counted at the "
            "decisions, is at most criterion 3's 15 s (MOBIL+IDM waits longer on some starts), stored as "
            "they end",
    )
    eval_every: int = param(
        25, "episodes", "ours", lo=1, doc="a greedy unperturbed episode (the success check) after this many episodes",
    )
    checkpoint_every: int = param(100, "episodes", "ours", lo=1, doc="periodic checkpoint interval")
    check_episodes: int = param(
        1, "episodes", "ours", lo=1,
        doc="greedy episodes per success check: the unperturbed start, then check_episodes - 1 perturbed starts, "
            "the same at every check (seeds of their own, apart from training's and the evaluation's)",
    )
    keep_best: bool = param(
        False, "", "ours (as Stable-Baselines3's EvalCallback keeps its best model)",
        doc="the run's policy is the one of the check with the most successful episodes (a higher mean check "
            "return breaks ties, then the later check), not the last one; also written as best_policy.msgpack",
    )
    exam_episodes: int = param(
        0, "episodes", "ours (model selection on a larger sample than one check's)", lo=0,
        doc="after the last episode, re-score the policies of the exam_candidates best checks on this many "
            "perturbed starts of their own (apart from training's, the checks' and the evaluation's), scored as "
            "the checks are; the best becomes policy.msgpack, every score goes to exam.json; 0 = no exam",
    )
    exam_candidates: int = param(
        8, "policies", "ours", lo=1,
        doc="how many of the best checks' policies (by the check score of keep_best) the exam re-scores; kept "
            "in the run's candidates/ until the exam",
    )
    exam_average_from: float = param(
        0.0, "", "ours (SWA, Izmailov et al. 2018: an average along one run; docs/research-log.md, session 26)",
        lo=0.0, hi=1.0, hi_open=True,
        doc="with the exam, one more candidate: the mean of the networks of every check from this fraction of "
            "the run's episodes on (the start's check excluded), whose members may each pass fewer starts than "
            "their mean; kept as candidates/average.msgpack, episode -1 in exam.json; 0 = none",
    )
    exam_ensemble: int = param(
        0, "policies", "ours (checkpoint ensembles, Chen et al. 2017; the mean of Q, Anschel et al. 2017; "
        "docs/research-log.md, session 31)", lo=0,
        doc="with the exam, more candidates: the ensembles of its n best candidates (by exam score), n = 2 up to "
            "this many (at most the exam's pool), each scored on the exam's starts; one that wins is the run's "
            "policy, acting on its members' mean Q and mean parameters (Policy.ensemble), and cannot be "
            "fine-tuned, so a run with refine stages gives it to its last (refine.last_exam_ensemble); episode "
            "-1000 - n in exam.json; 0 = none",
    )
    policy_average_rate: float = param(
        0.0, "1/update", "ours (Polyak and Juditsky 1992: averaged iterates; docs/research-log.md, session 25)",
        lo=0.0, hi=1.0,
        doc="the checks, keep_best, the exam's candidates and policy.msgpack judge an exponential moving average "
            "of the online networks, moved this far towards them per gradient update, rather than the online "
            "networks, whose success swings from check to check in a fine-tune; training acts with the online "
            "networks either way; 0 = no average",
    )
    exam_tolerance: int = param(
        0, "episodes", "ours (an exam cannot tell 399 of 401 from 400)", lo=0,
        doc="with criteria checks, the exam's candidates within this many successes and safe episodes of the "
            "best count as tied, and among them the smaller criterion-6 margin wins (a refine stage's aim); 0 = "
            "the most successes win",
    )
    exam_order: str = param(
        "margin", "", "ours (docs/research-log.md, session 30)", choices=("margin", "below_first"),
        doc="with exam_tolerance, the order among the tied candidates: margin = the smaller criterion-6 margin "
            "first; below_first = the candidates below MOBIL+IDM on both measures (margin < 1) first, then the "
            "most successes, then the margin: criterion 6 holds or not, so once below MOBIL+IDM criteria 1-5 "
            "count more than a smaller margin",
    )
    exam_floor: int = param(
        0, "episodes", "ours (docs/research-log.md, session 9)", lo=0,
        doc="with criteria checks, the exam's winner passes at least this many of its starts when any candidate "
            "does (refine.exam_tolerance_over = chain sets it in a chain's later stages); 0 = no floor",
    )
    margin_measures: str = param(
        "both", "", "ours (docs/research-log.md, \"The comfort stage's margin\", session 10)",
        choices=("both", "comfort", "comfort_first"),
        doc="with criteria checks, what criterion 6's margin in a check's score (and the exam's) counts: both = "
            "the larger of C and the maximum inverse TTC as multiples of MOBIL+IDM's; comfort = C's alone; "
            "comfort_first = C's while at or above MOBIL+IDM's, and below it (every such policy first) the "
            "inverse TTC's ratio r as r / (1 + r)",
    )
    init_policy: str = param(
        "", "", "ours",
        doc="start the actor and critic (and their targets) from this trained policy (a run directory, a "
            "policy file or pretrained:sN) instead of at random: fine-tuning under a changed reward; the optimiser "
            "and the replay buffer start empty; a run directory means that run's own kept policy "
            "(RUN/policy.msgpack), not its last refine stage's as in evaluate: name the stage's directory "
            "(RUN/refine-...) for that; \"\" starts from scratch",
    )
    draw_seed: int = param(
        -1, "", "ours (docs/research-log.md, session 33)", lo=-1,
        doc="the seed of the run's own random draws (the networks' initialisation, exploration, replay sampling, "
            "the training episodes' starts) in place of the run's seed, which still picks the checks' and the exam's "
            "starts: a refine stage given another (refine.stage_set) trains anew from the same start and is judged "
            "on the chain's starts, where at the run's seed a stage from an unchanged start replays the stage "
            "before it; -1 = the run's seed",
    )
    draw_stream: int = param(
        0, "", "ours (docs/research-log.md, session 35)", lo=0,
        doc="which stream of draws the run takes from its draw seed (train.draw_seed, else the run's seed): 0 = "
            "that seed's own, k > 0 = a stream derived from (that seed, k), so that a run trained again from the "
            "same start (refine.stage_retries) draws anew at every --seed while the checks' and the exam's "
            "starts stay the run's seed's",
    )
    check_success: str = param(
        "lanes", "", "ours", choices=("lanes", "criteria"),
        doc="what makes a check episode a success: lanes = safe, the expected lane changes, ending centred in the "
            "ideal lane; criteria = all of issue 4's per-episode criteria 1-5 (experiments/criteria.py: also no "
            "lingering, not alongside V2, the settled time gap in scenarios 2 and 4), the episodes run at once",
    )
    success_offset: float = param(
        0.3, "m", "issue 4 criterion", lo=0.0, lo_open=True,
        doc="greedy success: the ego ends within this lateral distance of the ideal lane's centre",
    )
    # Criteria 6 and 5 as constraints (Lagrangian relaxation, as RCPO: Tessler et al. 2019): the weights of the
    # comfort, inverse-TTC and time-gap terms become multipliers that the checks adapt (train.dual_update).
    comfort_target: float = param(
        0.0, "", "ours (docs/research-log.md, session 18)", lo=0.0,
        doc="with criteria checks: the checks' mean C (Eq. 29) as a multiple of MOBIL+IDM's on the same starts "
            "that reward.weights.comfort is adapted towards at every check (raised while above, lowered while "
            "below, never under its configured value); 0 = a fixed weight",
    )
    inverse_ttc_target: float = param(
        0.0, "", "ours (docs/research-log.md, session 18)", lo=0.0,
        doc="as comfort_target for the checks' mean maximum inverse TTC (Eq. 30) and reward.weights.inverse_ttc "
            "(the hinge above reward.inverse_ttc_threshold); 0 = a fixed weight",
    )
    time_gap_target: float = param(
        0.0, "", "ours (docs/research-log.md, session 18)", lo=0.0, hi=1.0,
        doc="with criteria checks in scenarios 2 and 4: the share of check episodes that may miss criterion 5 "
            "(the settled time gap), towards which reward.weights.time_gap is adapted as comfort_target's "
            "weight is; 0 = a fixed weight",
    )
    dual_rate: float = param(
        0.3, "", "ours (multiplicative dual ascent)", lo=0.0,
        doc="each check multiplies an adapted weight by r ** dual_rate, r the checks' measure over its target "
            "(C and inverse TTC as multiples of MOBIL+IDM's), held within 1/2 and 2: a measure 1.5 times its "
            "target raises the weight by 13% per check, one at half of it or below lowers it by 19%",
    )
    comfort_weight_max: float = param(
        100.0, "s^4/m^2", "ours", lo=0.0, lo_open=True,
        doc="the comfort_target multiplier's ceiling (session 3: weights of 10-20 already make the agent "
            "crawl or leave the road)",
    )
    inverse_ttc_weight_max: float = param(
        10_000.0, "s", "ours", lo=0.0, lo_open=True,
        doc="the inverse_ttc_target multiplier's ceiling",
    )
    time_gap_weight_max: float = param(
        1_000.0, "", "ours", lo=0.0, lo_open=True,
        doc="the time_gap_target multiplier's ceiling",
    )


# The reward terms whose weights train.*_target adapt: (term of reward.weights, target field, ceiling field).
CONSTRAINED_TERMS = (("comfort", "comfort_target", "comfort_weight_max"),
                     ("inverse_ttc", "inverse_ttc_target", "inverse_ttc_weight_max"),
                     ("time_gap", "time_gap_target", "time_gap_weight_max"))


@dataclass(frozen=True)
class RefineConfig:
    """Ours: fine-tuning stages after training, under the evaluation's metrics (docs/research-log.md, "Refining").

    Each stage is a training run of its own (``run_dir/refine-<stage>``) that starts from the policy
    the stage before kept (``train.init_policy``), with constant exploration ``epsilon``. Stage
    ``comfort`` raises the comfort weight (Eq. 29's per-step quantity); stage ``inverse-ttc`` keeps it
    and adds the inverse-TTC hinge (Eq. 30's). Trained from scratch under those weights the agent
    learns to leave the road early (the exploratory actions' comfort cost beats the terminal penalty),
    so the weights come after the manoeuvre is learned: a continuation, not a new reward.
    """

    comfort_episodes: int = param(
        0, "episodes", "ours", lo=0, doc="episodes of the comfort stage; 0 = no such stage (the paper)",
    )
    inverse_ttc_episodes: int = param(
        0, "episodes", "ours", lo=0, doc="episodes of the inverse-TTC stage; 0 = no such stage (the paper)",
    )
    comfort_weight: float = param(
        10.0, "", "ours", lo=0.0, doc="reward.weights.comfort in both stages",
    )
    inverse_ttc_weight: float = param(
        1000.0, "s", "ours", lo=0.0, doc="reward.weights.inverse_ttc in the inverse-TTC stage",
    )
    inverse_ttc_threshold: float = param(
        0.08, "1/s", "ours: under MOBIL+IDM's 0.10 in every scenario", lo=0.0,
        doc="reward.inverse_ttc_threshold in the inverse-TTC stage: only a time to collision under 12.5 s costs",
    )
    inverse_ttc_stages: int = param(
        1, "stages", "ours (docs/research-log.md, \"The threshold in steps\")", lo=1,
        doc="how many inverse-TTC stages follow each other (refine-inverse-ttc-1, -2, ...; one without inverse_ttc_last_repeats: refine-inverse-ttc), "
            "each inverse_ttc_episodes long, from inverse_ttc_threshold_first down to inverse_ttc_threshold",
    )
    inverse_ttc_threshold_first: float = param(
        0.0, "1/s", "ours: pretrained:s3's chain stepped 0.2, 0.12, 0.08", lo=0.0,
        doc="the first inverse-TTC stage's threshold; the later ones step down geometrically to "
            "inverse_ttc_threshold; 0 = every stage at inverse_ttc_threshold",
    )
    inverse_ttc_last_repeats: int = param(
        0, "stages", "ours (docs/research-log.md, \"A fourth hinge stage\", session 20)", lo=0,
        doc="more inverse-TTC stages at inverse_ttc_threshold after the inverse_ttc_stages, each from the one "
            "before's kept policy (numbered on: refine-inverse-ttc-4, ...); 0 = none",
    )
    inverse_ttc_delta_1_margin: float = param(
        0.0, "m", "ours (docs/research-log.md, \"The edges of Eq. 30\")", lo=0.0,
        doc="reward.inverse_ttc_delta_1_margin in the inverse-TTC stage",
    )
    inverse_ttc_delta_2_margin: float = param(
        0.0, "m", "ours (docs/research-log.md, \"The edges of Eq. 30\")", lo=0.0,
        doc="reward.inverse_ttc_delta_2_margin in the inverse-TTC stage",
    )
    lane_keeping_scale: float = param(
        1.0, "", "ours (docs/research-log.md, \"R4's hurry\")", lo=0.0,
        doc="reward.weights.lane_keeping (R4) times this in the inverse-TTC stage: R4 charges every second "
            "before the crossing, so at the paper's weight waiting until a car is delta_2 away does not pay",
    )
    lane_keeping_linear: float = param(
        0.0, "m", "ours (docs/research-log.md, \"R4 near the centre\", session 19)", lo=0.0,
        doc="reward.lane_keeping_linear in the inverse-TTC stages, whose heavy comfort weight makes the keep-lane "
            "decision's drift cheap; 0 = the run's own (0 in both presets)",
    )
    section_end_penalty: float = param(
        0.0, "1/m", "ours (docs/research-log.md, \"The section's end\", session 21)", hi=0.0,
        doc="reward.section_end_penalty in the inverse-TTC stages, where the late merge behind V2 ends off "
            "centre; needs observation.section_end; 0 = the run's own (0 in both presets)",
    )
    perturb_scale: float = param(
        1.0, "", "ours (docs/research-log.md, session 10)", lo=0.0,
        doc="train.perturb_scale in the inverse-TTC stages: their candidates pass about 99% of the exam's "
            "starts at best, and the evaluation needs all",
    )
    shield_inverse_ttc: float = param(
        0.0, "1/s", "ours (docs/research-log.md, session 15)", lo=0.0,
        doc="dynamics.shield_inverse_ttc (the safety filter, sim/shield.py) in the inverse-TTC stages, which "
            "then learn with it; 0 = the run's own (off in both presets)",
    )
    car_following_scale: float = param(
        1.0, "", "ours (docs/research-log.md, session 10)", lo=0.0,
        doc="reward.weights.car_following (R3, Eq. 14) times this in the inverse-TTC stage: the hinge pays for "
            "hanging back, which loses the settled time gap of scenarios 2 and 4; a heavier R3 holds it",
    )
    epsilon: float = param(
        0.05, "", "Sec. 3, epsilon-greedy 0.05", lo=0.0, hi=1.0,
        doc="constant epsilon of the stages (the policy already drives; no schedule)",
    )
    smoothness_temporal: float = param(
        0.0, "", "ours: CAPS's temporal term (docs/research-log.md, session 10)", lo=0.0,
        doc="agent.smoothness_temporal (lambda_T) in every stage, where C is the aim and the policy already "
            "drives; 0 = the run's own agent.smoothness_temporal",
    )
    comfort_stage_margin: str = param(
        "both", "", "ours (docs/research-log.md, \"The comfort stage's margin\", session 10)",
        choices=("both", "comfort", "comfort_first"),
        doc="train.margin_measures of the comfort stage: both (sessions 4-7) lets the start's lower inverse TTC "
            "outrank a smoother policy; comfort ranks on C, the stage's aim, however high the inverse TTC of "
            "the smoothest; comfort_first ranks the policies below MOBIL+IDM's C first, by inverse TTC (the "
            "inverse-TTC stage counts both); the start stays among the exam's candidates either way",
    )
    exam_tolerance: int = param(
        0, "episodes", "ours (docs/research-log.md, \"The exam's order\")", lo=0,
        doc="the stages hold their exams with the larger of this and train.exam_tolerance (the training before "
            "them with train's alone): a stage's aim is criterion 6, so a candidate nearly as good on criteria "
            "1-5 with a smaller margin may win",
    )
    last_exam_tolerance: int = param(
        -1, "episodes", "ours (docs/research-log.md, \"Wider starts in the hinge stages\")", lo=-1,
        doc="the exam tolerance of the chain's last stage, whose winner is the run's policy: 0 keeps only the "
            "candidates that pass as many of its starts as the best, as criteria 1-5 must hold in every "
            "evaluation episode; -1 = the other stages' tolerance",
    )
    last_exam_ensemble: int = param(
        0, "policies", "ours (docs/research-log.md, session 31)", lo=0,
        doc="train.exam_ensemble of the chain's last stage, whose winner is the run's policy (the other stages' "
            "winners are the next stage's start, which must be one network pair); 0 = none",
    )
    stage_retries: int = param(
        0, "tries", "ours (docs/research-log.md, session 35)", lo=0,
        doc="how many more times a stage whose exam keeps its start (the policy it began from) trains again from "
            "that start, each try in RUN/refine-<stage>-retry-K with train.draw_stream K (draws of its own; at "
            "the run's draws a try would replay the one before bit for bit); the next stage starts from the last "
            "try's policy, and the last stage's last try holds the run's; needs the stages' exam "
            "(refine.exam_episodes or train.exam_episodes); 0 = none",
    )
    exam_episodes: int = param(
        0, "episodes", "ours (docs/research-log.md, session 10)", lo=0,
        doc="train.exam_episodes of the stages (the training before them keeps train's): a stage's exam decides "
            "between candidates that differ in a rare miss, which 200 starts may not show; 0 = train.exam_episodes",
    )
    exam_candidates: int = param(
        0, "policies", "ours (docs/research-log.md, session 25)", lo=0,
        doc="train.exam_candidates of the stages: a larger pool lets the exam see the checks whose 11 episodes "
            "rank them low; 0 = train.exam_candidates",
    )
    exam_average_from: float = param(
        0.0, "", "ours (docs/research-log.md, session 26)", lo=0.0, hi=1.0, hi_open=True,
        doc="train.exam_average_from of the stages (the training before them keeps train's); "
            "0 = train.exam_average_from",
    )
    policy_average_rate: float = param(
        0.0, "1/update", "ours (docs/research-log.md, session 25)", lo=0.0, hi=1.0,
        doc="train.policy_average_rate of the stages (the training before them keeps train's); "
            "0 = train.policy_average_rate",
    )
    baseline_share: float = param(
        0.0, "", "ours (docs/research-log.md, session 28)", lo=0.0, hi=1.0,
        doc="train.baseline_share of the stages (the training before them keeps train's), whose reward can rank "
            "a patient pass above the training's hurried one (scenario 2); 0 = train.baseline_share",
    )
    exam_tolerance_over: str = param(
        "stage", "", "ours (docs/research-log.md, session 9)", choices=("stage", "chain"),
        doc="stage: each stage's exam ties candidates within the tolerance of its own best, so n stages may give up "
            "n times the tolerance; chain: the stages after the first also keep no candidate below the first "
            "stage's start's exam successes minus the tolerance (train.exam_floor)",
    )
    stage_set: tuple[str, ...] = param(
        (), "", "ours (docs/research-log.md, session 30)",
        doc="settings of single stages, each \"STAGE:section.field=value\" (STAGE as its directory is named "
            "without refine-: comfort, inverse-ttc, inverse-ttc-2, ...) applied last to that stage's config, as "
            "--set applies to a run's: the stages of one chain may need different settings (session 29's "
            "scenario-2 chain demonstrates in its first hinge stage and not in its second); not refine.*, "
            "curriculum.* or train.init_policy and train.exam_floor, which the chain sets; [] = none",
    )


@dataclass(frozen=True)
class CurriculumConfig:
    """Ours: scenario 3 trained from a policy trained on another scenario first (docs/research-log.md, "A
    curriculum for scenario 3").

    Scenario 3 begins as scenario 1 does (the same ego, V1 and V2). Its second lane change pays only
    after the first one was made ahead of V2, farther ahead than gamma's ~10 s horizon looks; trained
    from scratch the agent merges behind V2, where Eq. 7's tie keeps lane 2 ideal and nothing asks for
    the second change. Started from a scenario-1 policy, which passes V2 first, it learns both changes.
    """

    scenario_3_from: int = param(
        0, "", "ours", choices=(0, 1, 2, 4),
        doc="the scenario whose trained policy scenario 3 starts from (trained first, with this config and "
            "seed, in the run's from-sN/ unless given); 0 = from scratch (the paper)",
    )
    episodes: int = param(
        1000, "episodes", "ours", lo=1,
        doc="scenario 3's training episodes after that start (the source scenario's own budget comes first)",
    )
    epsilon_start: float = param(
        0.3, "", "ours", lo=0.0, hi=1.0,
        doc="epsilon at scenario 3's first episode after that start, decaying to agent.epsilon_end: the "
            "policy already drives, so less exploration than from scratch",
    )
    epsilon_decay_episodes: int = param(
        200, "episodes", "ours", lo=0, doc="linear decay of that epsilon to agent.epsilon_end",
    )
