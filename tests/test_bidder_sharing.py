"""One bidder object serves many runs and threads: what a run changes belongs to that run.

A learned bidder keeps a ratchet of corrections and, for a recurrent
network, a state per (agent, task) during a run. The engine bids with
``bidder.for_run(...)``, a copy holding that memory, so a bidder loaded once
and handed to concurrent ``solve`` calls gives every call the routes of a
sequential run.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest
import torch

import mrta_opt
from mrta_opt import worlds
from mrta_opt.bidders import BaseBidder, Bids, make_bidder, run_bidder
from mrta_opt.bidders.neural import NeuralBidder, build_net, load_bidder
from mrta_opt.consensus import CbbaEngine, step_many
from mrta_opt.errors import InvalidBidError

THREADS = 8
SOLVES = 3


def _problems() -> list[mrta_opt.Problem]:
    return [
        worlds.random_problem(3 + k % 3, 8 + 2 * (k % 4), seed=40 + k, capacity="tight")
        for k in range(THREADS * SOLVES)
    ]


@pytest.mark.parametrize("name", ["lstm", "nam"])
def test_one_learned_bidder_shared_by_eight_threads(name):
    bidder = load_bidder(name)
    problems = _problems()
    expected = [mrta_opt.solve(p, "cbba", bidder=bidder, improve="none").routes for p in problems]
    got: list[object] = [None] * len(problems)
    errors: list[str] = []
    barrier = threading.Barrier(THREADS)

    def work(t: int) -> None:
        barrier.wait()
        for j in range(SOLVES):
            k = t * SOLVES + j
            try:
                got[k] = mrta_opt.solve(problems[k], "cbba", bidder=bidder, improve="none").routes
            except Exception as exc:  # every failure is reported, not only the first
                errors.append(f"world {k}: {type(exc).__name__}: {exc}")

    threads = [threading.Thread(target=work, args=(t,), daemon=True) for t in range(THREADS)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert not any(t.is_alive() for t in threads), "a thread hung"
    assert errors == []
    wrong = [k for k in range(len(problems)) if got[k] != expected[k]]
    assert wrong == [], f"routes differ from a sequential run on worlds {wrong}"


def test_torch_thread_setting_is_restored_after_concurrent_bidding():
    before = torch.get_num_threads()
    bidder = load_bidder("lstm")
    problems = _problems()[:8]
    threads = [
        threading.Thread(target=mrta_opt.solve, args=(p, "cbba"), kwargs={"bidder": bidder})
        for p in problems
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert torch.get_num_threads() == before


def test_engine_runs_on_a_copy_and_leaves_the_bidder_untouched():
    bidder = load_bidder("lstm")
    p = worlds.random_problem(4, 10, seed=3, capacity="tight")
    engine = CbbaEngine(bidder).reset(p)
    assert engine.bidder is not bidder and engine.bidder.net is bidder.net
    engine.run(100)
    assert bidder._g is None and bidder._state is None  # nothing of the run on the object
    # two engines interleaved on one bidder: each gives its solo routes
    q = worlds.random_problem(5, 12, seed=4, capacity="tight")
    solo = [CbbaEngine(bidder).reset(w).run(100).routes for w in (p, q)]
    a, b = CbbaEngine(bidder).reset(p), CbbaEngine(bidder).reset(q)
    while not (a.converged and b.converged):
        for e in (a, b):
            if not e.converged:
                e.step()
    assert [a.result().routes, b.result().routes] == solo


def test_lockstep_engines_sharing_one_learned_bidder_match_solo_runs():
    bidder = NeuralBidder(build_net("lstm", 21))
    gen = torch.Generator().manual_seed(5)
    with torch.no_grad():
        for q in bidder.net.parameters():
            q.copy_(torch.randn(q.shape, generator=gen) * 0.3)
    problems = [worlds.random_problem(4, 9 + k, seed=k, capacity="tight") for k in range(4)]
    solo = [CbbaEngine(bidder).reset(p) for p in problems]
    many = [CbbaEngine(bidder).reset(p) for p in problems]
    for _ in range(3):
        a = [e.step() for e in solo]
        b = step_many(many, lambda reqs: [many[k].bidder.bid(v) for k, v in reqs])
        for ra, rb in zip(a, b):
            np.testing.assert_array_equal(ra.assignment, rb.assignment)


def test_stateless_bidders_serve_runs_themselves():
    warped = make_bidder("warped")
    assert run_bidder(warped, 3, 5) is warped

    class Legacy:  # a bidder without for_run: reset on the object itself, as before
        name, recompute = "legacy", True

        def __init__(self) -> None:
            self.resets: list[tuple[int, int]] = []

        def reset(self, n_agents: int, n_tasks: int) -> None:
            self.resets.append((n_agents, n_tasks))

        def bid(self, view):
            return make_bidder("warped").bid(view)

    legacy = Legacy()
    assert run_bidder(legacy, 3, 5) is legacy and legacy.resets == [(3, 5)]

    class Broken(BaseBidder):
        def for_run(self, n_agents: int, n_tasks: int):
            return 42

        def bid(self, view):  # pragma: no cover - never reached
            return Bids(np.zeros((view.n_agents, view.n_tasks)))

    with pytest.raises(InvalidBidError, match="for_run"):
        CbbaEngine(Broken()).reset(worlds.random_problem(2, 3, seed=1))
