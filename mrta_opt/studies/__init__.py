"""Studies: methods x worlds x options -> one tidy table (pandas) and its figures.

A study is a :class:`StudyConfig`: sets of worlds (the paper's
distributions, random worlds, or dataset files with their stored optima),
methods with options (and option sweeps), and where to write. :func:`run_study`
solves every (world, method, options) through :func:`mrta_opt.batch.run_jobs`
(in this process, a local process pool, or a Dask ``distributed.Client``)
and returns the table, one row per (world, method, options):

========================  ==================================================
column                    meaning
========================  ==================================================
``world``                 world id: ``<block>/<k>`` (e.g. ``validation-10-tight/3``)
``block``                 the world set the row belongs to
``agents``, ``tasks``     ``N_a``, ``N_t``
``capacity``              ``L_t`` (tasks per route; ``N_t`` when unlimited)
``capacity_policy``       ``loose``, ``tight``, ``none`` or the integer given
``label``                 the method's name in figures (default: the method)
``variant``               ``label`` plus the swept options' values
``method``, ``options``   the registered method and its options (JSON)
``opt_<key>``             each scalar option as its own column (``opt_drop_prob``)
``cost``                  the solution's total distance
``optimum``               the proven optimum where known (stored, or any row's
                          ``optimal`` solution of that world), else empty
``reference``             the lowest known cost of the world (optimum or best found)
``reference_kind``        ``optimal`` or ``best``: what ``reference`` is
``bound``                 the method's own lower bound, where it has one
``eta``                   ``100 * reference / cost`` (percent of optimal)
``rounds``, ``messages``  CBBA rounds and messages (consensus methods)
``runtime_s``, ``status`` wall time of the solve; ``optimal``, ``feasible``, ...,
                          or ``skipped`` (``error`` says why)
========================  ==================================================

Written to ``out_dir``: ``results.csv``, ``results.parquet``,
``study.json`` (the command, the config, versions, seeds, row count) and,
by :func:`write_figures`, one PNG per figure. Every finished row is also
appended to ``rows.jsonl`` as it arrives; running the same study again
skips those rows (resume after an interruption), keyed by the world's
content and the method's options by content (a graph's edges, a model
file's SHA-256; see :mod:`mrta_opt.studies.run` for how a damaged line is
handled).

Figures, one function each, usable from notebooks (each takes the table and
an optional matplotlib ``ax``): :func:`plot_eta_boxes` (the paper's main
figure: eta against swarm size per method), :func:`plot_rounds`,
:func:`plot_runtime` (log-log), :func:`plot_eta_vs_loss` (eta against the
message-loss probability ``drop_prob``) and :func:`plot_training_curves`
(the ``log.csv`` / ``eval.csv`` of ``learning/`` runs).

Modules: :mod:`~mrta_opt.studies.config` (the dataclasses, TOML/JSON
loading, option checks), :mod:`~mrta_opt.studies.worlds` (generated and
file worlds), :mod:`~mrta_opt.studies.run` (running, resume, the table and
its files), :mod:`~mrta_opt.studies.figures`. ``mrta-opt study`` is in
:mod:`mrta_opt.cli`.
"""

from __future__ import annotations

from mrta_opt.studies.config import MethodEntry, StudyConfig, WorldSet, load_config
from mrta_opt.studies.dynamic import SCENARIOS, dynamic_study
from mrta_opt.studies.figures import (
    plot_eta_boxes,
    plot_eta_vs_loss,
    plot_rounds,
    plot_runtime,
    plot_training_curves,
    write_figures,
)
from mrta_opt.studies.run import COLUMNS, load_table, run_study
from mrta_opt.studies.worlds import study_worlds

__all__ = [
    "COLUMNS",
    "SCENARIOS",
    "MethodEntry",
    "StudyConfig",
    "WorldSet",
    "dynamic_study",
    "load_config",
    "load_table",
    "plot_eta_boxes",
    "plot_eta_vs_loss",
    "plot_rounds",
    "plot_runtime",
    "plot_training_curves",
    "run_study",
    "study_worlds",
    "write_figures",
]
