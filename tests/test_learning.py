"""The training stack: rewards, environment, PPO, training runs and their resume."""

from __future__ import annotations

import copy
import csv
import json

import numpy as np
import pytest
import torch

from learning.config import CONFIG_DIR, ConfigError, TrainConfig, find_config, load_config
from learning.data import TrainingWorld, labelled, load_worlds
from learning.env import VecCbbaEnv
from learning.policy import Actor, Critic, RolloutPolicy
from learning.ppo import (
    choice_batch,
    choice_log_probs,
    collect,
    gae,
    group_advantages,
    ppo_update,
)
from learning.rewards import Measures, RewardWeights, measure, reward
from learning.train import CheckpointError, train
from mrta_opt import Problem, worlds
from mrta_opt.bidders.neural import N_FEATURES, NeuralBidder, build_net, load_bidder
from mrta_opt.consensus import AgentState, CbbaEngine


def _world(problem: Problem) -> TrainingWorld:
    return labelled(problem, "bruteforce")


def _state(problem: Problem, paths: list[list[int]], bids: dict[tuple[int, int], float]):
    s = AgentState.empty(problem)
    for i, path in enumerate(paths):
        s.path[i, : len(path)] = path
        s.bundle[i, : len(path)] = path
        s.length[i] = len(path)
        s.in_bundle[i, path] = True
    for (i, j), y in bids.items():
        s.y[i, j] = y
    return s


def test_reward_terms_by_hand():
    """Two agents on a line, three tasks; the optimum is {0, 1} -> agent 0, {2} -> agent 1."""
    p = Problem(agents=[[0, 0], [10, 0]], tasks=[[1, 0], [2, 0], [9, 0]], capacity=None)
    w = _world(p)
    assert w.optimum == pytest.approx(3.0) and w.owner.tolist() == [0, 0, 1]
    # agent 0 holds task 0 (bid 5), agent 1 holds tasks 0 (bid 3) and 2; task 1 unclaimed:
    # the conflict goes to agent 0, task 1 is inserted after task 0 -> routes cost 2 + 1 = 3
    conflicted = _state(p, [[0], [2, 0]], {(0, 0): 5.0, (1, 0): 3.0})
    m = measure(p, conflicted, w.optimum, w.owner)
    assert m == Measures(eta=1.0, coverage=pytest.approx(1 / 3), agreement=pytest.approx(1 / 3))
    # agent 1 holds everything: route 10 -> 9 -> 2 -> 1 costs 1 + 7 + 1 = 9
    greedy_one = _state(p, [[], [2, 1, 0]], {})
    m2 = measure(p, greedy_one, w.optimum, w.owner)
    assert m2.eta == pytest.approx(3 / 9)
    assert m2.coverage == 1.0 and m2.agreement == pytest.approx(1 / 3)
    weights = RewardWeights(0.8, 0.05, 0.15)
    r, r_d, r_c, r_a = reward(m2, m, weights)
    assert (r_d, r_c, r_a) == pytest.approx((2 / 3, -2 / 3, 0.0))
    assert r == pytest.approx(0.8 * 2 / 3 - 0.05 * 2 / 3)
    with pytest.raises(ValueError, match="sum to 1"):
        RewardWeights(0.5, 0.5, 0.5)


def test_reward_terms_stay_in_range_over_rollouts():
    torch.manual_seed(0)
    net = build_net("nam", N_FEATURES)
    with torch.no_grad():
        net.w3.normal_(0, 0.5)  # a policy that moves
    problems = [worlds.random_problem(3, 7, seed=k, capacity="tight") for k in range(6)]
    ws = [_world(p) for p in problems]
    env = VecCbbaEnv(ws, lambda: CbbaEngine(NeuralBidder(net)), RewardWeights(), max_rounds=30)
    env.reset()
    initial = list(env.measures)
    policy = RolloutPolicy(Actor(net), [e.eps for e in env.engines], rng=np.random.default_rng(1))
    terms, sums = [], np.zeros((len(ws), 4))
    while env.active.size:
        assert env.state().shape[0] == len(ws)
        for o in env.step(policy.answer):
            terms.append((o.reward, *o.reward_terms))
            sums[o.world] += (o.reward, *o.reward_terms)
    t = np.array(terms)
    assert (np.abs(t) <= 1.0 + 1e-12).all()
    assert (np.abs(t[:, 1:]) > 1e-9).any()  # the episodes do move the measures
    # each episode's terms telescope: they sum to the final measures minus the initial ones,
    # measured afresh on the engine's final state
    w = RewardWeights()
    for k, world in enumerate(ws):
        final = measure(world.problem, env.engines[k].state, world.optimum, world.owner)
        change = np.array([final.eta - initial[k].eta, final.coverage - initial[k].coverage,
                           final.agreement - initial[k].agreement])  # fmt: skip
        np.testing.assert_allclose(sums[k, 1:], change, atol=1e-12)
        weighted = w.distance * change[0] + w.coverage * change[1] + w.agreement * change[2]
        assert sums[k, 0] == pytest.approx(weighted, abs=1e-12)
    assert set(env.observations(0)) == {"agent_0", "agent_1", "agent_2"}


def test_gae_with_gamma_one_and_lambda_one_is_the_return_to_go():
    adv, ret = gae(np.array([1.0, 0.5, -0.25]), np.array([0.2, 0.1, 0.0]), 1.0, 1.0)
    np.testing.assert_allclose(ret, [1.25, 0.25, -0.25])
    np.testing.assert_allclose(adv, ret - [0.2, 0.1, 0.0])


def test_gae_bootstraps_a_truncated_episode_from_the_last_value():
    rewards, values = np.array([1.0, 0.5]), np.array([0.2, 0.1])
    _, ret = gae(rewards, values, 0.5, 1.0, last_value=0.8)
    np.testing.assert_allclose(ret, [1.0 + 0.5 * (0.5 + 0.5 * 0.8), 0.5 + 0.5 * 0.8])


def test_group_advantages_subtract_the_mean_return_of_the_same_world():
    # episodes 0, 1 are rollouts of one world, episode 2 of another
    step_world = np.array([0, 0, 1, 2, 2, 2])
    rewards = np.array([0.25, 0.5, 0.25, 0.1, 0.1, 0.1])
    adv = group_advantages(step_world, rewards, [7, 7, 3])
    np.testing.assert_allclose(adv, [0.25, 0.25, -0.25, 0.0, 0.0, 0.0], atol=1e-15)


def test_rollout_policy_bids_with_the_configured_warp():
    """With ``warp=False`` the actor's mode is exactly the unwarped NeuralBidder."""
    torch.manual_seed(1)
    net = build_net("nam", N_FEATURES)
    with torch.no_grad():
        net.w3.normal_(0, 0.5)
    ws = [_world(worlds.random_problem(3, 8, seed=k, capacity="tight")) for k in range(3)]
    outcomes = {}
    for warp in (True, False):
        env = VecCbbaEnv(ws, lambda: CbbaEngine("warped"), RewardWeights(), max_rounds=30)
        env.reset()
        eps = [e.eps for e in env.engines]
        policy = RolloutPolicy(Actor(net, warp=warp), eps, rng=np.random.default_rng(0),
                               sample=False, record=False)  # fmt: skip
        while env.active.size:
            env.step(policy.answer)
        outcomes[warp] = [e.state.y.copy() for e in env.engines]  # the winning bids placed
        for w, e in zip(ws, env.engines):
            ref = CbbaEngine(NeuralBidder(net, warp=warp)).reset(w.problem)
            while not ref.converged and ref.round < 30:
                ref.step()
            np.testing.assert_array_equal(e.state.bundle, ref.state.bundle)
            np.testing.assert_array_equal(e.state.y, ref.state.y)
    assert any((a != b).any() for a, b in zip(outcomes[True], outcomes[False]))


def test_sampled_choices_follow_the_engine():
    """The engine takes exactly the task each sampled choice picked."""
    net = build_net("lstm", N_FEATURES)
    ws = [_world(worlds.random_problem(3, 8, seed=k, capacity="tight")) for k in range(4)]
    env = VecCbbaEnv(ws, lambda: CbbaEngine(NeuralBidder(net)), RewardWeights(), max_rounds=30)
    env.reset()
    actor = Actor(net, tau=0.5)
    policy = RolloutPolicy(actor, [e.eps for e in env.engines], rng=np.random.default_rng(0))
    picks = []
    while env.active.size:
        for o in env.step(policy.answer):
            for i in range(o.step.picks.shape[0]):
                picks += [(o.world, o.step.round, i, int(t)) for t in o.step.picks[i] if t >= 0]
    d = policy.decisions
    chosen = sorted((w, r, d.agent[o], c) for w, r, o, c in
                    zip(d.choice_world, d.round, d.obs, d.choice))  # fmt: skip
    assert chosen == sorted(picks)


@pytest.fixture(scope="module")
def tiny_set(solved_set):
    """Sixteen tight 4-agent worlds with proven optima, as a dataset file."""
    return solved_set("tiny", 4, 16, 99, "tight")


@pytest.fixture(scope="module")
def fixed_rollout(tiny_set):
    """A seeded rollout of an untrained NAM on four worlds, eight episodes each.

    The untrained network outputs exactly 0 (its last layer is zero), so the
    sampled choices depend only on numpy (the classic scores and Gumbel noise),
    never on torch's float path: the batch is the same on every machine.
    """
    torch.set_num_threads(1)
    ws = load_worlds(tiny_set, ".")[:4]
    torch.manual_seed(0)
    net = build_net("nam", N_FEATURES)
    actor, critic = Actor(net, tau=0.05, learn_tau=False), Critic()
    k = 8
    rollout = collect(
        actor, critic, [w for w in ws for _ in range(k)], lambda: CbbaEngine(NeuralBidder(net)),
        RewardWeights(), max_rounds=30, gamma=1.0, lam=0.95, rng=np.random.default_rng(0),
        groups=np.repeat(np.arange(len(ws)), k),
    )  # fmt: skip
    return actor, critic, rollout, np.repeat(np.arange(len(ws)), k)


def _update_on_fixed_batch(fixed_rollout, dtype):
    """One PPO update on the fixed batch; how far it moved the policy toward the
    choices of better episodes.

    Returns the mean of ``A * (log pi_new - log pi_old)`` over every recorded
    choice, with ``A`` computed here from the rewards alone (the episode's
    return minus the mean return of its world's episodes), divided by the
    std of ``A``.
    """
    actor0, critic0, rollout, groups = fixed_rollout
    actor, critic = copy.deepcopy(actor0).to(dtype), copy.deepcopy(critic0).to(dtype)
    opt = torch.optim.Adam([
        {"params": [p for p in actor.parameters() if p.requires_grad], "lr": 3e-3},
        {"params": critic.parameters(), "lr": 3e-3},
    ])  # fmt: skip
    episode = np.bincount(rollout.step_world, weights=rollout.rewards, minlength=len(groups))
    baseline = np.array([episode[groups == g].mean() for g in groups])
    advantage = (episode - baseline)[np.asarray(rollout.decisions.choice_world)]
    batch = choice_batch(rollout)
    episodes = np.unique(rollout.step_world)

    def log_probs():
        with torch.no_grad():
            return choice_log_probs(actor, rollout.decisions, batch, episodes)[1].double().numpy()

    before = log_probs()
    ppo_update(actor, critic, rollout, opt, epochs=4, minibatches=2, clip=0.2, clip_value=True,
               entropy_coef=0.0, value_coef=0.5, max_grad_norm=0.5, target_kl=None,
               rng=np.random.default_rng(0))  # fmt: skip
    return float((advantage * (log_probs() - before)).mean() / advantage.std())


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["float64", "float32"])
def test_ppo_update_moves_the_policy_toward_higher_advantage_choices(fixed_rollout, dtype):
    """A real learning test, on any CPU and BLAS: the update raises the log-probability
    of the choices whose episodes beat their world's mean and lowers the others.

    Measured on this batch (2-core AMD EPYC, AVX2; 1 and 2 threads alike): gain
    0.00479 in float64 on every path tried; in float32 0.00475 with the AVX2
    kernels and 0.00484 without vector kernels (``ATEN_CPU_CAPABILITY=default``),
    a 2 % spread between float paths. The claim asks for a fifth of the gain. A
    trainer that does not learn gives exactly 0 (learning rate 0, or no gradient
    reaching the network) or a negative gain (the advantage's sign flipped).
    """
    torch.use_deterministic_algorithms(True)
    try:
        gain = _update_on_fixed_batch(fixed_rollout, dtype)
    finally:
        torch.use_deterministic_algorithms(False)
    assert gain > 1e-3, gain


def test_fixed_rollout_is_sampled_with_spread(fixed_rollout):
    """The learning test's batch has something to learn: episodes of one world differ."""
    _, _, rollout, groups = fixed_rollout
    adv = group_advantages(rollout.step_world, rollout.rewards, groups)
    assert np.abs(adv).max() > 0.05
    assert rollout.truncated == 0 and not rollout.truncations.any()


def _config(tiny_set, out_dir, **kw):
    base = dict(arch="lstm", net={"hidden": 16}, datasets=[tiny_set], data_dir=".",
                held_out=0.25, eval_worlds=4, updates=4, worlds_per_update=4,
                rollouts_per_world=2, epochs=2, minibatches=2, eval_every=2,
                checkpoint_every=1, out_dir=str(out_dir), seed=3)  # fmt: skip
    base.update(kw)
    return TrainConfig(**base)


def test_training_run_writes_its_outputs_and_resumes_exactly(tiny_set, tmp_path):
    straight = train(_config(tiny_set, tmp_path / "a"), progress=False)
    first = train(_config(tiny_set, tmp_path / "b"), progress=False, stop_after=2)
    resumed = train(_config(tiny_set, tmp_path / "b", updates=4), progress=False)
    assert first == resumed
    with (resumed / "log.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["update"]) for r in rows] == [1, 2, 3, 4]
    for name in ("best.pt", "best.json", "checkpoint.pt", "eval.csv", "curve.png"):
        assert (straight / name).is_file()
    a = torch.load(straight / "checkpoint.pt", weights_only=True)["actor"]
    b = torch.load(resumed / "checkpoint.pt", weights_only=True)["actor"]
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)
    bidder = load_bidder(straight / "best.pt")
    assert bidder.metadata["training"]["config"]["arch"] == "lstm"
    assert "held_out_eval" in bidder.metadata


def _rows(path):
    with path.open() as fh:
        return list(csv.DictReader(fh))


def test_final_evaluation_is_written_once(tiny_set, tmp_path):
    """``updates`` not a multiple of ``eval_every``: the last update is evaluated once."""
    run = train(_config(tiny_set, tmp_path, updates=3, eval_every=2), progress=False)
    assert [int(r["update"]) for r in _rows(run / "eval.csv")] == [0, 2, 3]
    assert [int(r["update"]) for r in _rows(run / "log.csv")] == [1, 2, 3]


def test_resume_after_a_kill_between_checkpoints_logs_each_update_once(tiny_set, tmp_path):
    """Killed after update 3 with the checkpoint of update 2: rows 3 are redone, not doubled."""
    straight = train(_config(tiny_set, tmp_path / "a"), progress=False)
    cfg = _config(tiny_set, tmp_path / "b", checkpoint_every=2)
    run = train(cfg, progress=False, stop_after=2)
    saved = (run / "checkpoint.pt").read_bytes()
    train(cfg, progress=False, stop_after=1)  # update 3 logged (and checkpointed) ...
    (run / "checkpoint.pt").write_bytes(saved)  # ... but the kill lost that checkpoint
    train(cfg, progress=False)
    assert [int(r["update"]) for r in _rows(run / "log.csv")] == [1, 2, 3, 4]
    # the evaluation of the stop at update 3 came after the checkpoint, so it went too
    assert [int(r["update"]) for r in _rows(run / "eval.csv")] == [0, 2, 4]
    a = torch.load(straight / "checkpoint.pt", weights_only=True)["actor"]
    b = torch.load(run / "checkpoint.pt", weights_only=True)["actor"]
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)
    keep = ("update", "train_eta", "policy_loss", "value_loss")
    assert [[r[k] for k in keep] for r in _rows(run / "log.csv")] == [
        [r[k] for k in keep] for r in _rows(straight / "log.csv")
    ]


def test_resume_refuses_another_network_before_writing_anything(tiny_set, tmp_path):
    run = train(_config(tiny_set, tmp_path, updates=2), progress=False)
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    for change in ({"net": {"hidden": 8}}, {"obs_version": "phi-v2"}, {"residual": False}):
        with pytest.raises(ConfigError, match=f"{next(iter(change))}.*--fresh"):
            train(_config(tiny_set, tmp_path, updates=4, **change), progress=False)
    after = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    assert after == before


def test_resume_records_an_allowed_change_and_the_config_json_follows(tiny_set, tmp_path):
    train(_config(tiny_set, tmp_path, updates=2), progress=False)
    run = train(_config(tiny_set, tmp_path, updates=3, lr=1e-4, time_budget_s=600.0),
                progress=False)  # fmt: skip
    recorded = json.loads((run / "config.json").read_text())
    assert recorded["lr"] == 1e-4 and recorded["updates"] == 3
    (line,) = (run / "resumes.jsonl").read_text().splitlines()
    entry = json.loads(line)
    assert entry["update"] == 2
    assert entry["changed"] == {"lr": [3e-4, 1e-4], "updates": [2, 3],
                                "time_budget_s": [None, 600.0]}  # fmt: skip
    assert [int(r["update"]) for r in _rows(run / "log.csv")] == [1, 2, 3]


def test_truncated_checkpoint_is_a_named_error_pointing_to_fresh(tiny_set, tmp_path):
    cfg = _config(tiny_set, tmp_path, updates=2)
    run = train(cfg, progress=False)
    data = (run / "checkpoint.pt").read_bytes()
    (run / "checkpoint.pt").write_bytes(data[: len(data) // 2])
    config_json = (run / "config.json").read_bytes()
    with pytest.raises(CheckpointError, match="truncated or damaged.*--fresh"):
        train(cfg, progress=False)
    assert (run / "config.json").read_bytes() == config_json
    assert train(cfg, resume=False, progress=False) == run  # --fresh starts over


def test_config_files_load_and_bad_keys_are_named(tmp_path):
    for arch in ("nam", "lstm", "set_transformer", "hybrid"):
        cfg = load_config(f"learning/configs/{arch}.toml")
        assert cfg.arch == arch
        assert load_config(arch) == cfg  # a shipped config by name
    assert find_config("lstm-team").name == "lstm-team.toml"
    for path in CONFIG_DIR.glob("*.toml"):  # every shipped config is valid
        assert load_config(path.stem) == load_config(path)
    names = sorted(path.stem for path in CONFIG_DIR.glob("*.toml"))
    with pytest.raises(FileNotFoundError, match="shipped configs: hybrid, hybrid-gated") as err:
        find_config("gru")
    assert str(err.value).count(", ") >= len(names) - 1
    assert all(name in str(err.value) for name in names)
    bad = tmp_path / "bad.toml"
    bad.write_text('arch = "lstm"\nlearning_rate = 1\n')
    with pytest.raises(ConfigError, match="learning_rate"):
        load_config(bad)
    with pytest.raises(ValueError, match="arch"):
        TrainConfig(arch="gru")


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("lr", -1e-3), ("critic_lr", -1.0), ("gamma", 0.0), ("gamma", 1.5), ("clip", -0.1),
        ("max_grad_norm", 0.0), ("target_kl", -0.01), ("time_budget_s", 0.0),
        ("time_budget_s", -5.0), ("eval_worlds", 0), ("eval_every", 0), ("datasets", []),
        ("lr", float("nan")), ("tau", float("nan")), ("time_budget_s", float("nan")),
        ("w_distance", float("nan")), ("updates", "4"), ("updates", 4.0), ("warp", "yes"),
        ("residual", 1), ("datasets", "paper-training"), ("net", {"hidden": 8.5}),
        ("net", {"width": 8}), ("baseline", "mean"), ("seed", -1), ("gae_lambda", 2.0),
    ],
)  # fmt: skip
def test_bad_config_values_are_refused_naming_the_key(key, value):
    with pytest.raises(ConfigError, match=key.split("_")[0]):
        TrainConfig(**{key: value})


def test_bad_config_file_values_name_the_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('arch = "nam"\nlr = nan\n')
    with pytest.raises(ConfigError, match=r"bad.toml: config: option lr=nan"):
        load_config(bad)
    bad.write_text("arch = [")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)


def test_parallel_env_passes_the_pettingzoo_api_test():
    pytest.importorskip("pettingzoo")
    from pettingzoo.test import parallel_api_test

    from learning.parallel_env import CbbaParallelEnv

    w = _world(worlds.random_problem(3, 6, seed=4, capacity="tight"))
    env = CbbaParallelEnv(w, lambda: CbbaEngine("warped"), RewardWeights(), max_rounds=8)
    parallel_api_test(env, num_cycles=20)


def test_parallel_env_spaces_seeding_and_telescoping_reward():
    pytest.importorskip("pettingzoo")
    from learning.parallel_env import CbbaParallelEnv

    w = _world(worlds.random_problem(3, 8, seed=3, capacity="tight"))
    weights = RewardWeights()
    env = CbbaParallelEnv(w, lambda: CbbaEngine("warped"), weights)
    obs, infos = env.reset(seed=0)
    assert env.agents == env.possible_agents == ["agent_0", "agent_1", "agent_2"]
    assert set(obs) == set(infos) == set(env.agents)
    for a in env.agents:
        assert env.observation_space(a).contains(obs[a])
        assert env.action_space(a).shape == (8,)
    assert env.state().shape == (11,)
    first = {a: env.action_space(a).sample() for a in env.agents}
    env.reset(seed=0)
    np.testing.assert_array_equal(first["agent_1"], env.action_space("agent_1").sample())
    start = infos["agent_0"]
    total = 0.0
    for _ in range(30):
        bids = {a: 100.0 - o[:, 0] for a, o in obs.items()}  # cheapest first
        obs, rewards, terms, truncs, infos = env.step(bids)
        assert set(rewards) == set(env.possible_agents)
        total += rewards["agent_0"]
        if all(terms.values()) or all(truncs.values()):
            break
    assert env.agents == []
    end = infos["agent_0"]
    # the team reward telescopes to the change of the weighted measures over the episode
    change = {m: end[m] - start[m] for m in ("eta", "coverage", "agreement")}
    assert abs(change["eta"]) > 1e-6  # the episode moved eta: the check below can fail
    expected = (weights.distance * change["eta"] + weights.coverage * change["coverage"]
                + weights.agreement * change["agreement"])  # fmt: skip
    assert total == pytest.approx(expected, abs=1e-12)


def test_a_training_world_needs_a_proven_optimum():
    p = worlds.random_problem(3, 7, seed=1, capacity="tight")
    exact, milp = labelled(p, "bruteforce"), labelled(p)
    assert exact.optimum == pytest.approx(milp.optimum, rel=1e-9)
    assert (milp.owner >= 0).all() and milp.owner.max() < p.n_agents  # every task owned
    with pytest.raises(ValueError, match="greedy did not prove the optimum"):
        labelled(p, "greedy")
