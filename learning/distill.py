"""Policy distillation, ``python -m learning.distill``: a student learns a bidder's outputs.

::

    python -m learning.distill --config learning/configs/set_transformer-gated-distilled.toml \\
        --teacher lstm-gated-report --out-dir runs/distill/st [--epochs 20] [--lr 1e-3] \\
        [--batch-worlds 16] [--seed 1] [--threads 1] [--data-dir mrta-datasets] \\
        [--scales 1] [--temperature 1] [--choose-scale world]

The teacher, a trained bidder, runs in the CBBA engine (bids alone,
``improve="none"``) on every world of the config's training sets; each call
of its network is recorded: which agents were asked, their observations and
the network's output ``g``, round after round. The student (the config's
``arch`` and ``[net]`` sizes, reading the config's observation) is fitted to
those outputs by least squares over the real tasks, replaying each world's
calls in order so that a recurrent student carries its state as it would in
the engine (Rusu et al. 2016, "Policy distillation"; the imitation is of the
teacher's correction, not of its allocation). The student may read a wider
observation than its teacher, one whose first columns are the teacher's
(``phi-v5`` to ``phi-v6``): the teacher bids on its own columns and the
student's features are recorded, so it can learn where the teacher's
correction should change with what only it sees.

Improvement (``--scales 0,0.5,1,1.5,2``): the teacher's correction is run at
each scale ``s`` on every world (its network's output times ``s``, so the
bids are ``C - delta + s S g``), and each scale's calls, with ``s g`` as the
label, are kept with the weight ``softmax(eta_s / temperature)`` over that
world's scales (``eta_s``: the optimality of the allocation, bids alone, in
percent). The student learns, from what it observes, how far to trust the
teacher's correction on each kind of world: a step of policy improvement by
reward-weighted imitation (Peters & Schaal 2007, "Reinforcement learning by
reward-weighted regression"), on the states each scaled policy visits.
With ``--choose-scale set`` each training set takes its one best scale
instead (the highest mean eta on its training worlds, or with
``--choose-scale set-median`` the highest median paired difference against
warped CBBA, scale 0; its held-out worlds take the same), which labels
every state of a kind of world alike. ``--choose-scale set-tested`` keeps
the teacher's own scale 1 for a set unless another scale allocates its
training worlds better by a paired one-sided Wilcoxon test at 5 %: medians
over a hundred worlds move by tenths between neighbouring scales, and the
test moves a set only where the evidence says so. With
the config's ``init_from`` the student starts from that model (typically
the teacher); else from its own initialisation. ``--scales 1`` (the default)
is plain distillation.

The training split of the config's sets is fitted and the held-out split
decides which epoch is kept (the smallest held-out squared error); the
validation sets are never used. Where the teacher's load gate is closed its
network does not run and nothing is recorded, so the student takes the
teacher's gate and bids warped CBBA's bids there exactly, as the teacher does.

Of the config, a distillation reads the student's ``arch``, ``[net]``,
``obs_version``, ``residual``, ``warp`` and ``init_from``, and the data:
``datasets``, ``held_out``, ``data_dir`` (:data:`READS`); the record's
``config`` holds these and ``eval_worlds`` (the held-out sample a re-ship
evaluates, :mod:`learning.ship`), and ``config_not_read`` names the other keys
the file sets (a config may hold a fine-tune's recipe). Where the file sets
``seed`` (other than ``--seed``), ``max_rounds``, ``objective`` or unequal
``dataset_weights`` to other than their defaults, the distillation would not
follow them, so they are refused before anything runs.

The run folder holds ``log.csv`` (one row per epoch: the mean squared error
on both splits and the held-out share of the teacher's variance explained)
and ``best.pt`` with its record ``best.json``, which ``learning.choose``
compares, ``learning.ship`` ships and a training config's ``init_from``
starts from.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from learning.config import TrainConfig, load_config_and_keys, refuse_unread
from learning.data import TrainingWorld, load_worlds, split
from learning.evaluation import paired_stats
from learning.options import MAX_EPOCHS, MAX_SEED, MAX_THREADS
from learning.recording import Call, record_calls, widening
from learning.run_files import (
    append_csv,
    git_commit,
    new_run_folder,
    run_model_command,
    save_best,
)
from learning.train import start_weights
from mrta_opt.bidders.neural import BidNet, build_net, features_of, load_net
from mrta_opt.bidders.shipped import model_aliases, shipped_models
from mrta_opt.errors import InvalidOptionError
from mrta_opt.registry import check_int, check_number
from mrta_opt.worlds import MAX_WORLDS

__all__ = [
    "EPISODE_ROUNDS",
    "READS",
    "DistillSettings",
    "improved_episodes",
    "replay_error",
    "run_distill",
]

LOG_FIELDS = ("epoch", "train_mse", "held_out_mse", "held_out_r2", "wall_s")

#: episodes whose improvement weight is below this share of their world's best are dropped
MIN_WEIGHT = 1e-3

#: the round cap of the teacher's episodes
EPISODE_ROUNDS = 100

#: the keys of a training config that a distillation reads
READS = ("arch", "net", "obs_version", "residual", "warp", "init_from", "datasets", "held_out",
         "data_dir")  # fmt: skip
#: what the record's config holds besides: the held-out sample a re-ship evaluates
_RECORDED = (*READS, "eval_worlds")


def _unread(settings: DistillSettings) -> dict[str, str]:
    """The keys a distillation does not follow that a config could set as if it did."""
    return {
        "seed": f"a distillation is seeded by --seed ({settings.seed})",
        "max_rounds": f"the teacher's episodes run to {EPISODE_ROUNDS} rounds",
        "objective": "the student imitates the teacher's outputs, and a scale is judged "
                     "on the bids alone",
        "dataset_weights": "every training world of every set is fitted once",
    }  # fmt: skip


@dataclasses.dataclass(frozen=True)
class DistillSettings:
    """The distillation's settings (see the module docstring); checked on construction.

    ``epochs`` is at most :data:`~learning.options.MAX_EPOCHS`, ``threads``
    :data:`~learning.options.MAX_THREADS`, ``batch_worlds``
    :data:`~mrta_opt.worlds.MAX_WORLDS` and ``seed``
    :data:`~learning.options.MAX_SEED`.
    """

    epochs: int = 25
    lr: float = 1e-3
    batch_worlds: int = 16
    seed: int = 1
    threads: int = 1
    #: the scales of the teacher's correction tried on every world; ``(1.0,)``: plain distillation
    scales: tuple[float, ...] = (1.0,)
    #: eta points: how sharply the better scales of a world outweigh the others
    temperature: float = 1.0
    #: ``"world"``: each world weighs its scales by its own etas; ``"set"``: each training
    #: set takes its one best scale by mean eta on its training worlds; ``"set-median"``:
    #: by the median paired difference against warped CBBA (scale 0, which must be tried);
    #: ``"set-tested"``: scale 1 (which must be tried) unless another is better by a paired
    #: one-sided Wilcoxon test at 5 % on the set's training worlds
    choose_scale: str = "world"

    def __post_init__(self) -> None:
        for name, most in (("epochs", MAX_EPOCHS), ("batch_worlds", MAX_WORLDS),
                           ("threads", MAX_THREADS)):  # fmt: skip
            check_int("learning.distill", name, getattr(self, name), minimum=1, maximum=most)
        check_int("learning.distill", "seed", self.seed, minimum=0, maximum=MAX_SEED)
        check_number("learning.distill", "lr", self.lr, low=0.0, low_open=True)
        check_number("learning.distill", "temperature", self.temperature, low=0.0,
                     low_open=True)  # fmt: skip
        if not isinstance(self.scales, tuple) or not self.scales:
            raise InvalidOptionError(
                f"learning.distill: scales must be a non-empty tuple of numbers, got "
                f"{self.scales!r}"
            )
        for value in self.scales:
            check_number("learning.distill", "scales", value, low=0.0)
        if self.choose_scale not in ("world", "set", "set-median", "set-tested"):
            raise InvalidOptionError(
                f"learning.distill: option choose_scale={self.choose_scale!r} is invalid; "
                "known: world, set, set-median, set-tested"
            )
        if self.choose_scale == "set-tested" and 1.0 not in self.scales:
            raise InvalidOptionError(
                "learning.distill: choose_scale='set-tested' keeps the teacher's own scale 1 "
                f"unless another is better, so scales must hold 1; got {self.scales!r}"
            )
        if self.choose_scale == "set-median" and 0.0 not in self.scales:
            raise InvalidOptionError(
                "learning.distill: choose_scale='set-median' compares with warped CBBA, "
                f"scale 0, so scales must hold 0; got {self.scales!r}"
            )
        if len(set(self.scales)) != len(self.scales):
            raise InvalidOptionError(f"learning.distill: scales repeat a value: {self.scales!r}")


#: the one-sided p-value below which ``set-tested`` moves a set off the teacher's own scale
SCALE_TEST_LEVEL = 0.05


def _tested_scale(etas: NDArray[np.float64], scales: Sequence[float]) -> tuple[int, list[float]]:
    """The index of the scale a set keeps under ``set-tested``, and each scale's p-value.

    Scale 1 (the teacher as it is) stays unless another scale allocates the
    set's worlds better by a one-sided Wilcoxon signed-rank test, paired world
    by world, at :data:`SCALE_TEST_LEVEL`; of the scales that pass, the one
    with the highest median paired difference against scale 1.
    """
    own = list(scales).index(1.0)
    p_better = [paired_stats(etas[:, own], etas[:, j])["p_worse"] for j in range(len(scales))]
    passed = [j for j in range(len(scales)) if j != own and p_better[j] < SCALE_TEST_LEVEL]
    if not passed:
        return own, [round(p, 6) for p in p_better]
    gain = np.median(etas - etas[:, [own]], axis=0)
    return max(passed, key=lambda j: gain[j]), [round(p, 6) for p in p_better]


def improved_episodes(
    net: BidNet, doc: dict[str, Any], worlds: Sequence[TrainingWorld],
    scales: Sequence[float], temperature: float, *, per_set: bool = False,
    by_median: bool = False, tested: bool = False, chosen: dict[str, float] | None = None,
    max_rounds: int = 100, obs_version: str | None = None,
) -> tuple[list[list[Call]], list[float], dict[str, Any]]:  # fmt: skip
    """The teacher's calls at every scale on every world, with their improvement weights.

    Per world (default), the weights are ``softmax(eta_s / temperature)`` over
    the world's scales. With ``per_set`` every world of a set (its
    ``source``) takes the one scale with the highest mean eta on that set's
    worlds here (``by_median``: the highest median paired difference against
    scale 0, warped CBBA, which must be among ``scales``; ties go to the
    scale nearest 1; ``tested``: scale 1, the teacher as it is, unless
    another scale is better by a paired test, see :func:`_tested_scale`), or
    the scale ``chosen`` names for the set (a choice made on another split),
    with weight 1. ``obs_version``: the features recorded, as in
    :func:`record_calls`.

    Returns the episodes (world by world, scale by scale; those with no call
    or a weight below :data:`MIN_WEIGHT` of their world's largest are left
    out), their weights (summing to 1 per world) and a summary: per set, its
    worlds, the mean eta per scale and, with ``per_set``, the scale chosen.
    """
    etas = np.zeros((len(worlds), len(scales)))
    by_scale = []
    for j, s in enumerate(scales):
        got: list[float] = []
        by_scale.append(record_calls(net, doc, worlds, max_rounds=max_rounds, scale=s, etas=got,
                                     obs_version=obs_version))  # fmt: skip
        etas[:, j] = got
    sources = sorted({w.source for w in worlds})
    rows = {name: np.array([w.source == name for w in worlds]) for name in sources}
    sets: dict[str, Any] = {
        name: {"worlds": int(m.sum()), "mean_eta": [round(float(v), 4) for v in etas[m].mean(0)]}
        for name, m in rows.items()
    }
    if per_set:
        picks = dict(chosen or {})
        for name, m in rows.items():
            if tested:
                best, sets[name]["p_better"] = _tested_scale(etas[m], scales)
            else:
                if by_median:  # the choice rule's statistic: the median paired Δ against warped
                    warped = etas[m][:, list(scales).index(0.0)]
                    merit = np.median(etas[m] - warped[:, None], axis=0)
                    sets[name]["median_delta"] = [round(float(v), 4) for v in merit]
                else:
                    merit = etas[m].mean(0)
                best = max(range(len(scales)), key=lambda j: (merit[j], -abs(scales[j] - 1.0)))
            picks.setdefault(name, float(scales[best]))
            sets[name]["scale"] = picks[name]
        weights = np.array([[float(s == picks[w.source]) for s in scales] for w in worlds])
    elif len(scales) == 1:  # plain distillation: nothing to weigh (nor an optimum needed)
        weights = np.ones_like(etas)
    else:
        logits = (etas - etas.max(axis=1, keepdims=True)) / temperature
        weights = np.exp(logits) / np.exp(logits).sum(axis=1, keepdims=True)
    episodes, kept = [], []
    for i in range(len(worlds)):
        for j in range(len(scales)):
            if by_scale[j][i] and weights[i, j] >= MIN_WEIGHT * weights[i].max():
                episodes.append(by_scale[j][i])
                kept.append(float(weights[i, j]))
    return episodes, kept, {"scales": list(scales), "sets": sets}


def replay_error(net: BidNet, calls: Sequence[Call]) -> tuple[torch.Tensor, int]:
    """The summed squared difference between ``net``'s outputs and the recorded ones on
    one world's calls, replayed in order (a recurrent state per agent and task, advanced
    only for the agents asked), and the number of real (agent, task) rows it sums over."""
    if not calls:
        return torch.zeros(()), 0
    n_agents = max(int(c.agents.max()) for c in calls) + 1
    state = net.initial_state(n_agents, calls[0].features.shape[1]) if net.recurrent else None
    total: torch.Tensor = torch.zeros(())
    rows = 0
    for call in calls:
        index = torch.from_numpy(call.agents)
        mine = None if state is None else (state[0][index], state[1][index])
        real = torch.from_numpy(call.real)
        g, new = net(torch.from_numpy(call.features), real, mine)
        total = total + ((g - torch.from_numpy(call.output))[real] ** 2).sum()
        rows += int(real.sum())
        if state is not None and new is not None:
            state = (state[0].index_put((index,), new[0]), state[1].index_put((index,), new[1]))
    return total, rows


def _mean_error(net: BidNet, episodes: Sequence[list[Call]], weights: Sequence[float]) -> float:
    with torch.no_grad():
        parts = [replay_error(net, calls) for calls in episodes]
    rows = sum(w * n for w, (_, n) in zip(weights, parts))
    return float(sum(w * float(e) for w, (e, _) in zip(weights, parts)) / max(rows, 1e-12))


def _variance(episodes: Sequence[list[Call]], weights: Sequence[float]) -> float:
    values = [c.output[c.real] for calls in episodes for c in calls]
    if not values:
        return 0.0
    w = np.concatenate([np.full(int(c.real.sum()), wt) for calls, wt in zip(episodes, weights)
                        for c in calls])  # fmt: skip
    x = np.concatenate(values).astype(np.float64)
    mean = float((w * x).sum() / w.sum())
    return float((w * (x - mean) ** 2).sum() / w.sum())


def _teacher(teacher: str, cfg: TrainConfig) -> tuple[BidNet, dict[str, Any]]:
    """The teacher's network and record, refused unless it bids as the config says and
    reads the config's observation or its first columns."""
    net, doc = load_net(str(shipped_models().get(teacher, teacher)))
    widening(doc["obs_version"], cfg.obs_version)
    for key in ("residual", "warp"):
        if doc[key] != getattr(cfg, key):
            raise ValueError(
                f"teacher {teacher!r} has {key}={doc[key]!r}, the config {getattr(cfg, key)!r}: "
                "the student must bid as its teacher does"
            )
    return net.eval(), doc


def run_distill(
    config: str | Path, teacher: str, out_dir: str | Path, settings: DistillSettings,
    *, data_dir: str | Path | None = None,
) -> Path:  # fmt: skip
    """Fit the config's network to the bidder ``teacher``'s outputs.

    Parameters
    ----------
    config : str or path
        A training config: the student's ``arch``, ``[net]`` sizes,
        ``obs_version``, bid form, ``init_from``, ``datasets``, ``held_out``
        share and ``data_dir`` (:data:`READS`; see the module docstring for
        the keys refused). The student takes the teacher's load gate unless
        ``[net]`` names one, and the layout gate of its ``init_from``.
    teacher : str
        A trained bidder: a shipped model's name (or alias) or a ``.pt`` path.
    out_dir : str or path
        The run folder; it must not hold files yet.
    settings : DistillSettings
    data_dir : str or path, optional
        The solved training sets, instead of the config's.

    Returns
    -------
    Path
        The run folder (see the module docstring).

    Raises
    ------
    ConfigError
        For a bad config, or one that sets a key the distillation would not
        follow (naming it), before anything runs.
    """
    cfg, given = load_config_and_keys(
        config, **({"data_dir": str(data_dir)} if data_dir is not None else {}))
    refuse_unread(cfg, given, "learning.distill", _unread(settings), {"seed": settings.seed})
    out = new_run_folder(out_dir)
    teacher_net, doc = _teacher(teacher, cfg)
    sizes = dict(cfg.net)
    if "load_gate" not in sizes and teacher_net.load_gate is not None:
        sizes["load_gate"] = list(teacher_net.load_gate)
    n_features = len(features_of(cfg.obs_version))
    torch.manual_seed(settings.seed)
    student = build_net(cfg.arch, n_features, **sizes)
    start = start_weights(cfg, student)
    train, held, data = [], [], {}
    for name in cfg.datasets:
        loaded = load_worlds(name, cfg.data_dir)
        data[name] = len(loaded)
        fit, keep = split({name: loaded}, cfg.held_out)
        train += fit
        held += keep
    threads = torch.get_num_threads()
    torch.set_num_threads(settings.threads)
    try:
        t0 = time.perf_counter()
        choice = {"per_set": settings.choose_scale != "world",
                  "by_median": settings.choose_scale == "set-median",
                  "tested": settings.choose_scale == "set-tested",
                  "obs_version": cfg.obs_version}  # fmt: skip
        train_calls, train_w, improved = improved_episodes(
            teacher_net, doc, train, settings.scales, settings.temperature, **choice,
            max_rounds=EPISODE_ROUNDS)  # fmt: skip
        picks = {k: v["scale"] for k, v in improved["sets"].items() if "scale" in v}
        held_calls, held_w, _ = improved_episodes(
            teacher_net, doc, held, settings.scales, settings.temperature, **choice,
            chosen=picks, max_rounds=EPISODE_ROUNDS)  # fmt: skip
        if not train_calls or not held_calls:
            raise ValueError(
                "the teacher's network never ran on the config's training or held-out worlds "
                "(its load gate is closed on all of them): there is nothing to distil"
            )
        used = cfg.to_dict()
        record = {"training": {
            "method": "distill", "config": {k: used[k] for k in _RECORDED},
            "config_not_read": sorted(set(given) - set(_RECORDED)),
            "distill": dataclasses.asdict(settings), "max_rounds": EPISODE_ROUNDS,
            "teacher": {"model": model_aliases().get(teacher, {}).get("model", teacher),
                        "weights_sha256": doc.get("weights_sha256")},
            "seed": settings.seed, "commit": git_commit(), "data": data, "init_from": start,
            "worlds": {"train": len(train), "held_out": len(held),
                       "train_episodes": len(train_calls), "held_out_episodes": len(held_calls)},
            **({"improvement": improved} if settings.scales != (1.0,) else {}),
        }}  # fmt: skip
        out.mkdir(parents=True, exist_ok=True)
        bids_as = {**doc, "obs_version": cfg.obs_version}  # the student's bid form and reading
        _fit(student, (train_calls, train_w), (held_calls, held_w), settings, out, record,
             bids_as, t0)  # fmt: skip
    finally:
        torch.set_num_threads(threads)
    return out


Weighted = tuple[list[list[Call]], list[float]]


def _fit(student: BidNet, train_set: Weighted, held_set: Weighted,
         settings: DistillSettings, out: Path, record: dict[str, Any], doc: dict[str, Any],
         t0: float) -> None:  # fmt: skip
    """Adam with a cosine-annealed rate on the weighted squared error; keep the epoch with
    the least held-out error."""
    (train, train_w), (held, held_w) = train_set, held_set
    rng = np.random.default_rng(settings.seed)
    optimiser = torch.optim.Adam(student.parameters(), lr=settings.lr)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, settings.epochs)
    variance = _variance(held, held_w)
    best = float("inf")
    for epoch in range(1, settings.epochs + 1):
        student.train()
        sq, n_rows = 0.0, 0
        order = rng.permutation(len(train))
        for start in range(0, len(order), settings.batch_worlds):
            batch = order[start : start + settings.batch_worlds]
            parts = [(train_w[i], replay_error(student, train[i])) for i in batch]
            total = sum((w * e for w, (e, _) in parts), torch.zeros(()))
            rows = sum(w * n for w, (_, n) in parts)
            optimiser.zero_grad()
            (total / max(rows, 1e-12)).backward()
            torch.nn.utils.clip_grad_norm_(student.parameters(), 1.0)
            optimiser.step()
            sq, n_rows = sq + float(total.detach()), n_rows + rows
        schedule.step()
        student.eval()
        held_mse = _mean_error(student, held, held_w)
        r2 = 1.0 - held_mse / variance if variance > 0 else float("nan")
        append_csv(out / "log.csv", LOG_FIELDS, {
            "epoch": epoch, "train_mse": sq / max(n_rows, 1e-12), "held_out_mse": held_mse,
            "held_out_r2": r2, "wall_s": time.perf_counter() - t0,
        })  # fmt: skip
        if held_mse < best:
            best = held_mse
            rec = {"training": {**record["training"], "epoch": epoch, "held_out_mse": held_mse,
                                "held_out_r2": r2, "wall_s": time.perf_counter() - t0}}  # fmt: skip
            save_best(out, student, residual=doc["residual"], warp=doc["warp"],
                      obs_version=doc["obs_version"], record=rec)  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    return run_model_command(
        argv, prog="python -m learning.distill", description=__doc__ or "",
        model=("--teacher", "a trained bidder: a shipped name or a .pt"),
        config_help="the student's training config", settings=DistillSettings,
        run=lambda config, teacher, out, settings, data: run_distill(
            config, teacher, out, settings, data_dir=data),
        done=lambda run: f"distilled model written to {run}/best.pt",
    )  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
