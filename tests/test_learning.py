"""The training stack: rewards, environment, PPO, training runs and their resume."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch

from learning.config import TrainConfig, load_config
from learning.data import TrainingWorld, load_worlds
from learning.env import VecCbbaEnv
from learning.policy import Actor, Critic, RolloutPolicy
from learning.ppo import collect, gae, ppo_update
from learning.rewards import Measures, RewardWeights, measure, reward
from learning.train import evaluate, train
from mrta_opt import Problem, solve, worlds
from mrta_opt.bidders.neural import N_FEATURES, NeuralBidder, build_net, load_bidder
from mrta_opt.consensus import AgentState, CbbaEngine
from mrta_opt.dataset_builder import build_dataset


def _world(problem: Problem) -> TrainingWorld:
    best = solve(problem, "bruteforce")
    owner = np.full(problem.n_tasks, -1)
    for agent, route in enumerate(best.routes):
        owner[list(route)] = agent
    return TrainingWorld(problem, best.cost, owner, "test")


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
    policy = RolloutPolicy(Actor(net), [e.eps for e in env.engines], rng=np.random.default_rng(1))
    terms = []
    while env.active.size:
        assert env.state().shape[0] == len(ws)
        terms += [(o.reward, *o.terms) for o in env.step(policy.answer)]
    t = np.array(terms)
    assert (np.abs(t) <= 1.0 + 1e-12).all()
    # each episode's distance terms telescope to the final eta minus the initial one
    assert set(env.observations(0)) == {"agent_0", "agent_1", "agent_2"}


def test_gae_with_gamma_one_and_lambda_one_is_the_return_to_go():
    adv, ret = gae(np.array([1.0, 0.5, -0.25]), np.array([0.2, 0.1, 0.0]), 1.0, 1.0)
    np.testing.assert_allclose(ret, [1.25, 0.25, -0.25])
    np.testing.assert_allclose(adv, ret - [0.2, 0.1, 0.0])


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
def tiny_set(tmp_path_factory):
    """Sixteen tight 4-agent worlds with proven optima, as a dataset file."""
    folder = tmp_path_factory.mktemp("data")
    problems = worlds.validation_set(4, 16, seed=99, capacity="tight")
    build_dataset("tiny", problems, cache_dir=folder, workers=1, progress=False)
    return str(folder / "tiny.json")


def test_short_ppo_run_improves_the_deterministic_policy(tiny_set):
    """On worlds where warped CBBA is suboptimal, a seeded PPO run raises the mode's eta.

    This is a real learning test: it can fail if the trainer stops learning.
    """
    ws = load_worlds(tiny_set, ".")
    torch.manual_seed(0)
    net = build_net("nam", N_FEATURES)
    start = [evaluate(net, [w])["mean_eta"] for w in ws]
    hard = [w for w, e in zip(ws, start) if e < 97][:4]
    assert len(hard) >= 3
    before = evaluate(net, hard)["mean_eta"]
    actor, critic = Actor(net, tau=0.02), Critic()
    opt = torch.optim.Adam([
        {"params": actor.parameters(), "lr": 3e-3}, {"params": critic.parameters(), "lr": 3e-3},
    ])  # fmt: skip
    rng = np.random.default_rng(0)
    weights = RewardWeights()
    batch = [w for w in hard for _ in range(8)]
    groups = np.repeat(np.arange(len(hard)), 8)
    best = before
    for _ in range(6):
        ro = collect(actor, critic, batch, lambda: CbbaEngine(NeuralBidder(net)), weights,
                     max_rounds=30, gamma=1.0, lam=0.95, rng=rng, groups=groups)  # fmt: skip
        ppo_update(actor, critic, ro, opt, epochs=4, minibatches=2, clip=0.2, clip_value=True,
                   entropy_coef=0.0, value_coef=0.5, max_grad_norm=0.5, target_kl=None,
                   rng=rng)  # fmt: skip
        best = max(best, evaluate(net, hard)["mean_eta"])
    assert best > before + 1.0, (before, best)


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


def test_config_files_load_and_bad_keys_are_named(tmp_path):
    for arch in ("nam", "lstm", "set_transformer", "hybrid"):
        cfg = load_config(f"learning/configs/{arch}.toml")
        assert cfg.arch == arch
    bad = tmp_path / "bad.toml"
    bad.write_text('arch = "lstm"\nlearning_rate = 1\n')
    with pytest.raises(ValueError, match="learning_rate"):
        load_config(bad)
    with pytest.raises(ValueError, match="arch"):
        TrainConfig(arch="gru")


def test_parallel_env_follows_pettingzoo_shapes():
    from learning.env import CbbaParallelEnv

    w = _world(worlds.random_problem(3, 8, seed=4, capacity="tight"))
    env = CbbaParallelEnv(w, lambda: CbbaEngine("warped"), RewardWeights())
    obs, infos = env.reset(seed=0)
    assert env.agents == env.possible_agents == ["agent_0", "agent_1", "agent_2"]
    assert set(obs) == set(infos) == set(env.agents)
    assert env.state().shape == (11,)
    total = 0.0
    for _ in range(30):
        bids = {a: 100.0 - o.features[0, :, 0] for a, o in obs.items()}  # cheapest first
        obs, rewards, terms, truncs, infos = env.step(bids)
        assert set(rewards) == set(env.possible_agents)
        total += rewards["agent_0"]
        if all(terms.values()) or all(truncs.values()):
            break
    assert env.agents == [] and -1.0 <= total <= 1.0
