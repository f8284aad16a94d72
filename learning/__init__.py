"""Training neural bidders for CBBA: PPO under centralised training, decentralised execution.

The runtime (:mod:`mrta_opt`) never imports this package. It drives the same
:class:`~mrta_opt.CbbaEngine` as ``solve(p, "cbba")``:

- :mod:`learning.data`: training worlds with their MILP optima, train / held-out split;
- :mod:`learning.rewards`: the shaped reward ``w_D r_D + w_C r_C + w_A r_A`` and the
  objectives (consensus, or the allocation after Phase-3 trade);
- :mod:`learning.env`: a batch of worlds stepped round by round (PettingZoo
  ParallelEnv conventions), all agents' requests answered in one call;
- :mod:`learning.parallel_env`: one world as a ``pettingzoo.ParallelEnv``
  (needs the optional ``pettingzoo``; the trainer does not);
- :mod:`learning.policy`: the actor (a bid network and its sampling), the critic;
- :mod:`learning.rollout`: episodes played by the actor, GAE and the group baseline;
- :mod:`learning.workers`: the same rollouts in worker processes (``workers = N``);
- :mod:`learning.ppo`: the clipped PPO update;
- :mod:`learning.evaluation`: held-out evaluation, bids alone and with Phase-3 trade,
  paired against warped CBBA per (size, capacity) group, and the selection rules;
- :mod:`learning.config`: the run's hyper-parameters, checked, from a TOML file
  (:mod:`learning.config_checks`: the count limits and the checks of the data and
  network keys);
- :mod:`learning.start_model`: the weights a run starts from (``init_from``);
- :mod:`learning.train`: ``mrta-opt train --config lstm`` (the ``train`` command is
  registered by :mod:`learning.cli` through the ``mrta_opt.commands`` entry points),
  or ``python -m learning.train --config learning/configs/lstm.toml``;
- :mod:`learning.es`: evolution strategies on a linear term over a trained LSTM
  bidder (:mod:`learning.linear_term`), for the share of worlds it wins against
  warped CBBA;
- :mod:`learning.distill`: a trained bidder's outputs, recorded in the engine,
  fitted by another network (a smaller LSTM, a Set Transformer, a hybrid);
- :mod:`learning.choose` and :mod:`learning.ship`: the choice among trained
  candidates and the shipping of one (:mod:`learning.ship_checks`: its name,
  alias and ``--extra`` checks).
"""
