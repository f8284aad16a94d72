"""The training configuration: one dataclass, loaded from a TOML file per architecture."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from learning.config_checks import LIMITS, check_dataset_weights, check_datasets, check_net
from learning.options import MAX_SEED
from mrta_opt._toml import loads_toml
from mrta_opt.errors import DataFormatError, InvalidOptionError
from mrta_opt.files import read_regular_text
from mrta_opt.registry import check_bool, check_choice, check_int, check_number

__all__ = [
    "BASELINES",
    "CONFIG_DIR",
    "FIXED_ON_RESUME",
    "GROUP_BASELINES",
    "LIMITS",
    "ConfigError",
    "TrainConfig",
    "config_changes",
    "find_config",
    "load_config",
    "load_config_and_keys",
    "refuse_unread",
]

#: what an advantage is measured against (``baseline``; see :class:`TrainConfig`)
BASELINES = ("group", "group-scaled", "critic")
#: the baselines that compare the episodes of one world with each other
GROUP_BASELINES = ("group", "group-scaled")

#: the shipped configurations (``learning/configs/NAME.toml``)
CONFIG_DIR = Path(__file__).resolve().parent / "configs"

#: what a resumed run may not change: the network, its bid form, its data and its seed, and
#: ``tau``, the temperature the run started at: the temperature is a parameter of the actor,
#: restored from the checkpoint (and trained when ``learn_tau``), so a new start value
#: would not be the one the run samples with
FIXED_ON_RESUME = (
    "arch", "net", "residual", "warp", "obs_version", "learn_tau", "tau", "datasets",
    "held_out", "eval_worlds", "seed", "selection", "select_on", "init_from",
)  # fmt: skip

_POSITIVE_INTS = (
    "updates", "worlds_per_update", "epochs", "minibatches", "max_rounds", "rollouts_per_world",
    "eval_worlds", "eval_every", "checkpoint_every", "workers", "update_threads",
)  # fmt: skip
_BOOLS = ("residual", "warp", "anneal_lr", "clip_value", "learn_tau")


class ConfigError(InvalidOptionError, ValueError):
    """A training configuration that cannot run: a bad key, type or value, or a
    change a resumed run does not allow. The message names the key."""


@dataclass
class TrainConfig:
    """Every hyper-parameter of a training run, with its default.

    Network
        ``arch`` (nam, lstm, set_transformer, hybrid), ``net`` (its sizes),
        ``residual`` (correct the warped bid, or bid the output), ``warp``,
        ``obs_version`` (``"phi-v3"``, the agent's own information, or
        ``"phi-v4"``, which also reads the team's start positions).
    Data
        ``datasets`` (names, see :mod:`learning.data`), ``data_dir`` (where
        solved datasets are cached), ``held_out`` (share of each set kept for
        model selection), ``eval_worlds`` (held-out worlds per evaluation,
        shared equally among the (size, capacity) groups), ``dataset_weights``
        (``None``: each update draws its worlds uniformly from all training
        worlds, so a set counts by its size; a list, one non-negative weight
        per dataset: each update's worlds are drawn per set, in those
        proportions, every set of positive weight getting at least one world
        when ``worlds_per_update`` allows, so every size and capacity of the
        mixture is in every update).
    PPO
        ``updates``, ``worlds_per_update``, ``epochs``, ``minibatches``,
        ``lr``, ``critic_lr``, ``anneal_lr``, ``gamma``, ``gae_lambda``,
        ``clip``, ``clip_value``, ``entropy_coef``, ``value_coef``,
        ``max_grad_norm``, ``target_kl``, ``tau`` (initial sampling
        temperature, in mission diagonals), ``learn_tau``,
        ``rollouts_per_world`` (sampled episodes of each world per update) and
        ``baseline``: ``"group"`` (advantage = episode return minus the mean of
        the same world's episodes), ``"group-scaled"`` (that, divided by the
        spread of the world's returns, so every world weighs about the same:
        :func:`learning.rollout.group_advantages`) or ``"critic"`` (GAE on
        the critic).
    Reward
        ``w_distance``, ``w_coverage``, ``w_agreement``, and ``objective``,
        the allocation an episode is judged on (:mod:`learning.rewards`):
        ``"consensus"`` (the per-round terms, on what consensus returns),
        ``"trade"`` (the per-round terms plus, on the last round,
        ``w_distance * (eta_trade - eta_consensus)``: the engine runs Phase 3
        after consensus, as ``solve(p, "cbba")`` does, and the distance terms
        telescope to the eta after trade), ``"trade-terminal"`` (one
        reward on the last round: eta after trade minus eta before any bid)
        or ``"margin"`` (one reward on the last consensus round:
        ``tanh((eta - eta_warped) / 0.02)`` against warped CBBA on the same
        world, which follows the share of worlds that beat warped rather
        than the mean gain; the reward weights are then unused).
    Selection
        Every evaluation runs the deterministic bidder on the held-out worlds,
        bids alone and bids followed by Phase-3 trade, next to warped CBBA on
        the same worlds. ``select_on`` (``"bids"`` or ``"trade"``) picks the
        figure, ``selection`` the rule that keeps ``best.pt``: ``"mean"``
        (the highest mean held-out eta) or ``"worst_group"`` (do no harm: the
        highest worst (size, capacity) group's median paired difference
        against warped CBBA, ties broken by the mean paired difference; the
        untrained start scores exactly 0, so a kept model is at or above
        warped in every group's median).
    Episode
        ``max_rounds``.
    Start
        ``init_from`` (``None``: the network starts at zero output, bidding
        exactly the classic warped bid; a shipped model's name or a saved
        model's ``.pt``: the network starts from its weights, which must fit
        ``arch``, ``net`` and ``obs_version``; ``net`` may add a
        ``load_gate``, which has no weights; a start's ``layout_gate``, fitted
        to it and not trained, is kept: :func:`learning.start_model.start_weights`).
    Run
        ``seed``, ``eval_every``, ``checkpoint_every``, ``time_budget_s``
        (stop after this wall time), ``out_dir``, ``workers`` (processes
        that play the rollouts: 1 plays them in this process, as always; N
        > 1 ships the actor's weights to N worker processes each update,
        one torch thread each, and gives every episode its own random
        stream, so a run is the same for a given seed and worker count),
        ``update_threads`` (torch intra-op threads of this process during
        the PPO update, which runs while the rollout workers wait: at most
        the machine's cores help; the rollout in this process keeps one
        thread. Reductions over more threads can round differently, so a run
        is the same for a given seed, worker count and thread count).
    Limits
        Every count is at most its entry of :data:`LIMITS` (updates 10^6,
        epochs 1000, minibatches 10^4, rollouts_per_world 1024, workers and
        update_threads 256, max_rounds 10^6, eval_worlds and
        worlds_per_update 10^7, seed 2^63 - 1), so a typo is refused by
        name before the run allocates or spawns anything. ``datasets`` names
        each set once: two entries for one file, or two sets of one name
        (``paper-training`` and ``dir/paper-training.json``), are refused.
    """

    arch: str = "lstm"
    net: dict[str, Any] = field(default_factory=dict)
    residual: bool = True
    warp: bool = True
    obs_version: str = "phi-v3"
    datasets: list[str] = field(default_factory=lambda: ["paper-training", "paper-training-tight"])
    data_dir: str = "mrta-datasets"
    held_out: float = 0.1
    eval_worlds: int = 200
    updates: int = 300
    worlds_per_update: int = 64
    epochs: int = 4
    minibatches: int = 4
    lr: float = 3e-4
    critic_lr: float = 1e-3
    anneal_lr: bool = True
    gamma: float = 1.0
    gae_lambda: float = 0.95
    clip: float = 0.2
    clip_value: bool = True
    entropy_coef: float = 0.0
    value_coef: float = 0.5
    max_grad_norm: float = 0.5
    target_kl: float | None = 0.05
    tau: float = 0.05
    learn_tau: bool = True
    rollouts_per_world: int = 4
    baseline: str = "group"
    w_distance: float = 0.8
    w_coverage: float = 0.05
    w_agreement: float = 0.15
    objective: str = "consensus"
    select_on: str = "bids"
    selection: str = "mean"
    dataset_weights: list[float] | None = None
    max_rounds: int = 30
    init_from: str | None = None
    seed: int = 1
    eval_every: int = 10
    checkpoint_every: int = 10
    time_budget_s: float | None = None
    out_dir: str = "runs"
    workers: int = 1
    update_threads: int = 1

    def __post_init__(self) -> None:
        try:
            self._check()
        except InvalidOptionError as exc:
            raise ConfigError(str(exc)) from None

    def _check(self) -> None:
        from learning.rewards import OBJECTIVES
        from mrta_opt.bidders.neural.nets import ARCHITECTURES
        from mrta_opt.bidders.neural.observation import OBS_VERSIONS

        w = "config"
        check_choice(w, "arch", self.arch, tuple(ARCHITECTURES))
        check_choice(w, "obs_version", self.obs_version, tuple(OBS_VERSIONS))
        check_choice(w, "baseline", self.baseline, BASELINES)
        check_choice(w, "objective", self.objective, OBJECTIVES)
        check_choice(w, "select_on", self.select_on, ("bids", "trade"))
        check_choice(w, "selection", self.selection, ("mean", "worst_group"))
        self.net = check_net(self.arch, self.net)
        for name in _BOOLS:
            check_bool(w, name, getattr(self, name))
        for name in _POSITIVE_INTS:
            check_int(w, name, getattr(self, name), minimum=1, maximum=LIMITS.get(name))
        check_int(w, "seed", self.seed, minimum=0, maximum=MAX_SEED)
        self.datasets = check_datasets(self.datasets)
        self.dataset_weights = check_dataset_weights(self.dataset_weights, self.datasets)
        if self.init_from is not None and (not isinstance(self.init_from, str)
                                           or not self.init_from):  # fmt: skip
            raise ConfigError(f"config: option init_from={self.init_from!r} is invalid; "
                              "accepted: a shipped model's name or a .pt file")  # fmt: skip
        for name in ("data_dir", "out_dir"):
            if not isinstance(getattr(self, name), str) or not getattr(self, name):
                raise ConfigError(f"config: option {name}={getattr(self, name)!r} is invalid; "
                                  "accepted: a folder name")  # fmt: skip
        ranges: dict[str, dict[str, Any]] = {
            "held_out": dict(low=0.0, high=1.0, low_open=True, high_open=True),
            "lr": dict(low=0.0), "critic_lr": dict(low=0.0),
            "gamma": dict(low=0.0, high=1.0, low_open=True),
            "gae_lambda": dict(low=0.0, high=1.0),
            "clip": dict(low=0.0), "entropy_coef": dict(low=0.0), "value_coef": dict(low=0.0),
            "max_grad_norm": dict(low=0.0, low_open=True),
            "target_kl": dict(low=0.0, allow_none=True),
            "tau": dict(low=0.0, low_open=True),
            "w_distance": dict(low=0.0), "w_coverage": dict(low=0.0), "w_agreement": dict(low=0.0),
            "time_budget_s": dict(low=0.0, low_open=True, allow_none=True),
        }  # fmt: skip
        for name, limits in ranges.items():
            setattr(self, name, check_number(w, name, getattr(self, name), **limits))
        if self.baseline in GROUP_BASELINES and self.rollouts_per_world < 2:
            raise ConfigError(f"config: baseline {self.baseline!r} needs rollouts_per_world >= 2")
        weights = (self.w_distance, self.w_coverage, self.w_agreement)
        if abs(sum(weights) - 1.0) > 1e-9:
            raise ConfigError(f"config: reward weights must be >= 0 and sum to 1, got {weights}")

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (for the model's JSON record and the logs)."""
        return dataclasses.asdict(self)


def find_config(name: str | Path) -> Path:
    """The TOML file ``name`` names: a path, or the name of a shipped config (``lstm``).

    Raises
    ------
    FileNotFoundError
        Naming the shipped configs.
    """
    path = Path(name)
    if path.is_file():
        return path
    shipped = CONFIG_DIR / f"{path.name}.toml"
    if path.suffix == "" and path.parent == Path(".") and shipped.is_file():
        return shipped
    names = ", ".join(sorted(p.stem for p in CONFIG_DIR.glob("*.toml")))
    if path.exists():  # a folder, a FIFO, a device: not a file to read a config from
        raise FileNotFoundError(f"{name}: is not a regular file; give a config file (.toml) or "
                                f"a shipped config: {names}")  # fmt: skip
    raise FileNotFoundError(f"{name}: no such config file; shipped configs: {names}")


def load_config(path: str | Path, **overrides: Any) -> TrainConfig:
    """A :class:`TrainConfig` from a TOML file (flat keys; ``[net]`` for the sizes).

    As :func:`load_config_and_keys`, without the keys.
    """
    return load_config_and_keys(path, **overrides)[0]


def load_config_and_keys(path: str | Path, **overrides: Any) -> tuple[TrainConfig, frozenset[str]]:
    """A :class:`TrainConfig` from a TOML file, and the keys the file or an override sets.

    Parameters
    ----------
    path : str or Path
        A TOML file, or the name of a shipped config (see :func:`find_config`).
    **overrides
        Keys to replace (``None`` leaves the file's value).

    Returns
    -------
    TrainConfig
        The config (defaults for the keys the file does not set).
    frozenset of str
        The keys the file sets (``net`` for a ``[net]`` table) or ``overrides``
        replaces: what a command that reads only some keys checks
        (:func:`refuse_unread`).

    Raises
    ------
    ConfigError
        For an unknown key, a wrong type or a bad value, naming the key, or
        for a file that is not TOML.
    FileNotFoundError
        For a missing file.
    """
    file = find_config(path)
    try:
        doc = loads_toml(read_regular_text(file, "config"), str(file))
    except DataFormatError as exc:
        raise ConfigError(str(exc)) from None
    doc.update({k: v for k, v in overrides.items() if v is not None})
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = sorted(set(doc) - known)
    if unknown:
        raise ConfigError(f"{file}: unknown config key(s) {', '.join(unknown)}")
    try:
        return TrainConfig(**doc), frozenset(doc)
    except ConfigError as exc:
        raise ConfigError(f"{file}: {exc}") from None


def _is_default(key: str, value: Any) -> bool:
    """Whether ``value`` is ``key``'s default; equal ``dataset_weights`` count as none."""
    if key == "dataset_weights" and value is not None:
        return len(set(value)) == 1
    return _same(getattr(TrainConfig(), key), value)


def refuse_unread(
    cfg: TrainConfig, given: Collection[str], command: str, unread: Mapping[str, str],
    accepted: Mapping[str, Any] | None = None,
) -> None:  # fmt: skip
    """Refuse the keys a command does not read where the config sets them as if it did.

    A command that fits a trained model reads only some keys of a training
    config (a config may hold the others for a later fine-tune). A key of
    ``unread`` that the file sets (``given``, from :func:`load_config_and_keys`)
    to anything but its default (equal ``dataset_weights`` count as the
    default) or ``accepted[key]`` would not be followed, so it is refused.

    Parameters
    ----------
    cfg : TrainConfig
    given : collection of str
        The keys the file sets.
    command : str
        The command, for the message.
    unread : mapping of str to str
        Each key refused, and why the command does not follow it.
    accepted : mapping, optional
        A value the command does follow for a key of ``unread`` (e.g. the seed it uses).

    Raises
    ------
    ConfigError
        Naming every such key, its value and why it is not followed.
    """
    ok = accepted or {}
    bad = [key for key in unread if key in given
           and not _is_default(key, getattr(cfg, key))
           and not (key in ok and _same(ok[key], getattr(cfg, key)))]  # fmt: skip
    if bad:
        what = "; ".join(f"{k}={getattr(cfg, k)!r}: {unread[k]}" for k in bad)
        raise ConfigError(
            f"{command}: the config sets {', '.join(bad)}, which {command} does not read "
            f"({what}); remove {'it' if len(bad) == 1 else 'them'} from the config"
        )


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return bool(a == b)


def config_changes(old: dict[str, Any], new: TrainConfig) -> dict[str, tuple[Any, Any]]:
    """What ``new`` changes against the recorded config ``old``: ``{key: (old, new)}``.

    Raises
    ------
    ConfigError
        If a key of :data:`FIXED_ON_RESUME` changed (the network, its bid form,
        its data or its seed), naming every such key.
    """
    current = new.to_dict()
    defaults = TrainConfig().to_dict() if old else {}
    changes = {
        key: (old.get(key, defaults.get(key)), value)
        for key, value in current.items()
        if not _same(old.get(key, defaults.get(key)), value)
    }
    fixed = [k for k in FIXED_ON_RESUME if k in changes]
    if fixed:
        what = "; ".join(f"{k}: {changes[k][0]!r} -> {changes[k][1]!r}" for k in fixed)
        raise ConfigError(
            f"cannot resume: the run was trained with other {', '.join(fixed)} ({what}); "
            "restore them, or start over with --fresh (or another out_dir)"
        )
    return changes
