"""``learning.distill``: a student network fitted to a trained bidder's recorded outputs."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch

import mrta_opt
from learning.data import TrainingWorld
from learning.distill import DistillSettings, improved_episodes, replay_error, run_distill
from learning.recording import record_calls
from mrta_opt.bidders.neural import NeuralBidder, build_net, features_of, load_net, save_model
from mrta_opt.errors import InvalidOptionError

N_F = len(features_of("phi-v4"))
DOC = {"residual": True, "warp": True, "obs_version": "phi-v4"}


def _teacher(seed=0, hidden=8):
    """An LSTM with non-zero weights everywhere, so its outputs and its state matter."""
    torch.manual_seed(seed)
    net = build_net("lstm", N_F, hidden=hidden, load_gate=[0.3, 0.5])
    with torch.no_grad():
        for p in net.parameters():
            p.normal_(0.0, 0.3)
    return net.eval()


def _world(seed, capacity="tight", n_agents=6, n_tasks=16):
    p = mrta_opt.worlds.random_problem(n_agents, n_tasks, seed=seed, capacity=capacity)
    return TrainingWorld(p, float("nan"), None, "test")  # the optimum is not needed here


def test_replaying_the_teachers_own_calls_reproduces_its_outputs():
    teacher = _teacher()
    (calls,) = record_calls(teacher, DOC, [_world(3)])
    assert len(calls) >= 2  # several rounds: the recurrent state is carried
    with torch.no_grad():
        error, rows = replay_error(teacher, calls)
    assert rows == sum(int(c.real.sum()) for c in calls) > 0
    assert float(error) <= 1e-10 * sum(float((c.output**2).sum()) for c in calls)
    # a network that outputs 0 everywhere misses by exactly the outputs themselves
    zero = build_net("lstm", N_F, hidden=8, load_gate=[0.3, 0.5])
    with torch.no_grad():
        error0, _ = replay_error(zero, calls)
        other, _ = replay_error(_teacher(seed=5), calls)
    expected = sum(float((c.output[c.real].astype("float64") ** 2).sum()) for c in calls)
    assert float(error0) == pytest.approx(expected, rel=1e-5)
    # another network of the same shape is off, so the check can fail
    assert float(other) > 0.01 * expected


def test_the_recorded_calls_are_the_bidders_own():
    teacher = _teacher()
    world = _world(3)
    (calls,) = record_calls(teacher, DOC, [world])
    for call in calls:
        assert call.features.shape[:2] == call.real.shape == call.output.shape
        assert call.features.shape[0] == len(call.agents) <= world.problem.n_agents
    # the teacher's network changes the allocation here, so its calls carry information
    plain = mrta_opt.solve(world.problem, "cbba", improve="none",
                           bidder=NeuralBidder(teacher, obs_version="phi-v4"))  # fmt: skip
    warped = mrta_opt.solve(world.problem, "cbba", improve="none", bidder="warped")
    assert plain.routes != warped.routes
    again = record_calls(teacher, DOC, [world])[0]
    assert [c.agents.tolist() for c in again] == [c.agents.tolist() for c in calls]


def test_one_scale_keeps_every_call_at_weight_one_without_an_optimum():
    worlds = [_world(3), _world(4)]  # no optimum known
    episodes, weights, _ = improved_episodes(_teacher(), DOC, worlds, (1.0,), 1.0)
    assert weights == [1.0, 1.0]
    assert [len(e) for e in episodes] == [len(e) for e in record_calls(_teacher(), DOC, worlds)]


def test_a_closed_load_gate_records_nothing():
    loose = _world(5, capacity="loose")
    assert record_calls(_teacher(), DOC, [loose]) == [[]]


@pytest.mark.parametrize(
    ("key", "value"),
    [("epochs", 0), ("lr", 0.0), ("lr", float("nan")), ("batch_worlds", 0), ("seed", -1),
     ("threads", 0), ("epochs", 2.5), ("scales", ()), ("scales", (1.0, -0.5)),
     ("scales", (1.0, 1.0)), ("scales", [1.0]), ("scales", (float("nan"),)),
     ("temperature", 0.0), ("choose_scale", "task"), ("choose_scale", "set-median")],
)  # fmt: skip
def test_bad_settings_are_refused_naming_them(key, value):
    with pytest.raises(InvalidOptionError, match=key):
        DistillSettings(**{key: value})


def _solved(seed):
    p = mrta_opt.worlds.random_problem(5, 12, seed=seed, capacity="tight")
    best = mrta_opt.solve(p, "milp")
    return TrainingWorld(p, float(best.cost), None, "test")


def test_a_scaled_correction_bids_as_the_scaled_bidder_and_scale_0_is_warped():
    teacher = _teacher()
    worlds = [_solved(seed) for seed in (3, 4, 7)]
    scales = (0.0, 1.0, 2.0)
    episodes, weights, summary = improved_episodes(teacher, DOC, worlds, scales, 1.0)
    # the recorded etas are the engine's own: scale 0 is warped CBBA, scale 1 the teacher
    for s, eta in zip(scales, summary["sets"]["test"]["mean_eta"]):
        if s == 0.0:
            bidder = "warped"
        else:
            scaled = _teacher()  # the teacher with its last layer times s: exactly s g (s = 2)
            with torch.no_grad():
                scaled.head[-1].weight.mul_(s)
                scaled.head[-1].bias.mul_(s)
            bidder = NeuralBidder(scaled, obs_version="phi-v4")
        costs = [mrta_opt.solve(w.problem, "cbba", improve="none", bidder=bidder).cost
                 for w in worlds]  # fmt: skip
        assert eta == pytest.approx(
            sum(100 * w.optimum / c for w, c in zip(worlds, costs)) / len(worlds), abs=1e-3)
    assert len(set(summary["sets"]["test"]["mean_eta"])) == 3  # the scale changes allocations
    # every world's weights sum to 1 (an episode left out weighs almost nothing)
    assert len(episodes) == len(weights) and sum(weights) == pytest.approx(len(worlds), abs=1e-2)
    # per set: the set's best mean scale for every world, weight 1; or the scale given
    means = summary["sets"]["test"]["mean_eta"]
    eps, w_set, by_set = improved_episodes(teacher, DOC, worlds, scales, 1.0, per_set=True)
    assert by_set["sets"]["test"]["scale"] == scales[means.index(max(means))]
    assert w_set == [1.0] * len(worlds) == [1.0] * len(eps)
    eps, _, forced = improved_episodes(teacher, DOC, worlds, scales, 1.0, per_set=True,
                                       chosen={"test": 0.0})  # fmt: skip
    assert forced["sets"]["test"]["scale"] == 0.0
    assert all(not c.output.any() for calls in eps for c in calls)
    # by the median paired difference against scale 0 (warped), ties to the scale nearest 1
    _, _, med = improved_episodes(teacher, DOC, worlds, scales, 1.0, per_set=True, by_median=True)
    deltas = med["sets"]["test"]["median_delta"]
    assert deltas[0] == 0.0
    best = max(deltas)
    assert med["sets"]["test"]["scale"] == min(
        (s for s, d in zip(scales, deltas) if d == best), key=lambda s: abs(s - 1.0))
    # the labels are the scaled outputs: scale 0's calls all ask for no correction
    zero_calls = record_calls(teacher, DOC, worlds[:1], scale=0.0)[0]
    assert zero_calls and all(not c.output.any() for c in zero_calls)
    one = record_calls(teacher, DOC, worlds[:1])[0]
    two = record_calls(teacher, DOC, worlds[:1], scale=2.0)[0]
    assert two[0].output == pytest.approx(2 * one[0].output, rel=1e-5)  # the same first call


@pytest.fixture(scope="module")
def distill_inputs(tmp_path_factory, solved_set):
    """A student config over a small solved tight set, and a teacher model that reads it."""
    root = tmp_path_factory.mktemp("distill")
    data = solved_set("distill-mini", 4, 8, seed=11, capacity="tight")
    config = root / "student.toml"
    config.write_text(f'arch = "lstm"\nobs_version = "phi-v4"\ndatasets = ["{data}"]\n'
                      'data_dir = "."\nheld_out = 0.25\n[net]\nhidden = 8\n')  # fmt: skip
    teacher, _ = save_model(_teacher(hidden=12), root / "teacher.pt", obs_version="phi-v4")
    return config, teacher, root


def test_a_distillation_run_writes_a_student_that_learned_the_teacher(distill_inputs):
    config, teacher, root = distill_inputs
    settings = DistillSettings(epochs=6, lr=1e-2, batch_worlds=2)
    run = run_distill(config, str(teacher), root / "a", settings)
    with open(run / "log.csv", newline="") as fh:
        log = list(csv.DictReader(fh))
    assert [int(r["epoch"]) for r in log] == [1, 2, 3, 4, 5, 6]
    student, doc = load_net(run / "best.pt")
    assert student.arch == "lstm" and student.hidden == 8
    assert student.load_gate == (0.3, 0.5)  # the teacher's gate
    assert doc["obs_version"] == "phi-v4" and doc["training"]["method"] == "distill"
    kept = min(log, key=lambda r: float(r["held_out_mse"]))
    assert doc["training"]["epoch"] == int(kept["epoch"])
    assert doc["training"]["teacher"]["weights_sha256"] == json.loads(
        (root / "teacher.json").read_text())["weights_sha256"]  # fmt: skip
    # better than the untrained student, which outputs 0: on the held-out worlds it misses
    # by the outputs themselves, so its share of the variance explained is below 0
    assert float(kept["held_out_r2"]) > 0.3
    p = mrta_opt.worlds.random_problem(4, 10, seed=2, capacity="tight")
    solution = mrta_opt.solve(p, "cbba", bidder=str(run / "best.pt"), improve="none")
    assert sorted(t for route in solution.routes for t in route) == list(range(p.n_tasks))
    with pytest.raises(ValueError, match="not an empty folder"):
        run_distill(config, str(teacher), run, settings)


def test_an_improvement_run_starts_from_init_from_and_records_its_scales(distill_inputs):
    config, teacher, root = distill_inputs
    own = root / "improve.toml"
    own.write_text(config.read_text().replace(
        "[net]\nhidden = 8", f'init_from = "{teacher}"\n[net]\nhidden = 12'))  # fmt: skip
    settings = DistillSettings(epochs=1, lr=1e-9, batch_worlds=2, scales=(0.0, 1.0))
    run = run_distill(own, str(teacher), root / "improved", settings)
    doc = json.loads((run / "best.json").read_text())
    record = doc["training"]
    assert record["init_from"]["weights_sha256"] == json.loads(
        (root / "teacher.json").read_text())["weights_sha256"]  # fmt: skip
    assert record["improvement"]["scales"] == [0.0, 1.0]
    (name,) = record["improvement"]["sets"]
    assert record["improvement"]["sets"][name]["worlds"] == record["worlds"]["train"]
    assert record["worlds"]["train_episodes"] >= record["worlds"]["train"] - 1
    # it started at the teacher's weights (at a vanishing rate it has not moved from them)
    student, _ = load_net(run / "best.pt")
    start, _ = load_net(teacher)
    for mine, theirs in zip(student.state_dict().values(), start.state_dict().values()):
        assert torch.allclose(mine, theirs, atol=1e-6)


def test_a_student_must_read_what_its_teacher_reads(distill_inputs, tmp_path):
    config = distill_inputs[0]
    other, _ = save_model(build_net("lstm", len(features_of("phi-v5")), hidden=4),
                          tmp_path / "v5.pt", obs_version="phi-v5")  # fmt: skip
    with pytest.raises(ValueError, match="'phi-v4' does not begin with the model's 'phi-v5'"):
        run_distill(config, str(other), tmp_path / "run", DistillSettings(epochs=1))


def test_a_wider_student_records_its_own_features_while_the_teacher_bids():
    teacher = _teacher()
    world = _world(3)
    (narrow,) = record_calls(teacher, DOC, [world])
    (wide,) = record_calls(teacher, DOC, [world], obs_version="phi-v6")
    assert [c.agents.tolist() for c in wide] == [c.agents.tolist() for c in narrow]
    for a, b in zip(narrow, wide):
        assert b.features.shape[-1] == len(features_of("phi-v6")) > a.features.shape[-1]
        assert (b.features[..., :N_F] == a.features).all()
        assert (b.output == a.output).all()
    with pytest.raises(ValueError, match="does not begin with"):
        record_calls(teacher, DOC, [world], obs_version="phi-v3")


def test_a_wider_student_starts_from_its_teachers_bids(distill_inputs):
    config, teacher, root = distill_inputs
    own = root / "wider.toml"
    own.write_text(config.read_text().replace('"phi-v4"', '"phi-v6"').replace(
        "[net]\nhidden = 8", f'init_from = "{teacher}"\n[net]\nhidden = 12'))  # fmt: skip
    settings = DistillSettings(epochs=1, lr=1e-9, batch_worlds=2)
    run = run_distill(own, str(teacher), root / "wider", settings)
    student, doc = load_net(run / "best.pt")
    assert doc["obs_version"] == "phi-v6"
    assert student.config["n_features"] == len(features_of("phi-v6"))
    p = mrta_opt.worlds.random_problem(6, 16, seed=3, capacity="tight")
    mine = mrta_opt.solve(p, "cbba", improve="none", bidder=str(run / "best.pt"))
    theirs = mrta_opt.solve(p, "cbba", improve="none", bidder=str(teacher))
    assert mine.routes == theirs.routes and mine.iterations == theirs.iterations


def test_the_command_reports_bad_input_in_one_line(distill_inputs, capsys):
    from learning.distill import main

    config, teacher, root = distill_inputs
    args = ["--config", str(config), "--teacher", str(teacher), "--out-dir", str(root / "cli")]
    assert main([*args, "--epochs", "0"]) == 2
    assert "error: learning.distill: option epochs=0" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*args, "--scales", "0,one"])
    assert "comma-separated numbers" in capsys.readouterr().err
    assert main([*args, "--scales", "1,1"]) == 2
    assert "scales repeat" in capsys.readouterr().err
    assert main([*args[:3], "no-such-model", *args[4:]]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no-such-model" in err


def test_a_tested_choice_leaves_the_teachers_scale_only_on_evidence():
    from learning.distill import _tested_scale

    scales = (0.0, 1.0, 2.0)
    rng = np.random.default_rng(0)
    base = rng.uniform(80, 95, size=40)
    # scale 2 better on every world, scale 0 worse: 2 is taken
    etas = np.stack([base - 1.0, base, base + 0.5], axis=1)
    best, p = _tested_scale(etas, scales)
    assert scales[best] == 2.0 and p[2] < 0.05 < p[0]
    # as often better as worse, by as much, whatever the median: 1 stays
    swing = np.tile([1.5, -1.0, -1.5, 1.0], 10)
    noisy = np.stack([base + swing, base, base - swing[::-1]], axis=1)
    best, p = _tested_scale(noisy, scales)
    assert scales[best] == 1.0 and min(p[0], p[2]) >= 0.05
    # of two that pass, the larger median gain
    etas = np.stack([base + 2.0, base, base + 0.5], axis=1)
    assert scales[_tested_scale(etas, scales)[0]] == 0.0
    with pytest.raises(InvalidOptionError, match="scales must hold 1"):
        DistillSettings(scales=(0.0, 2.0), choose_scale="set-tested")
