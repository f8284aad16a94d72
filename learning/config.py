"""The training configuration: one dataclass, loaded from a TOML file per architecture."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomllib

__all__ = ["TrainConfig", "load_config"]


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
        model selection), ``eval_worlds`` (held-out worlds per evaluation).
    PPO
        ``updates``, ``worlds_per_update``, ``epochs``, ``minibatches``,
        ``lr``, ``critic_lr``, ``anneal_lr``, ``gamma``, ``gae_lambda``,
        ``clip``, ``clip_value``, ``entropy_coef``, ``value_coef``,
        ``max_grad_norm``, ``target_kl``, ``tau`` (initial sampling
        temperature, in mission diagonals), ``learn_tau``,
        ``rollouts_per_world`` (sampled episodes of each world per update) and
        ``baseline``: ``"group"`` (advantage = episode return minus the mean of
        the same world's episodes) or ``"critic"`` (GAE on the critic).
    Reward
        ``w_distance``, ``w_coverage``, ``w_agreement``.
    Episode
        ``max_rounds``.
    Run
        ``seed``, ``eval_every``, ``checkpoint_every``, ``time_budget_s``
        (stop after this wall time), ``out_dir``.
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
    max_rounds: int = 30
    seed: int = 1
    eval_every: int = 10
    checkpoint_every: int = 10
    time_budget_s: float | None = None
    out_dir: str = "runs"

    def __post_init__(self) -> None:
        from mrta_opt.bidders.neural.nets import ARCHITECTURES

        if self.arch not in ARCHITECTURES:
            raise ValueError(f"arch must be one of {', '.join(ARCHITECTURES)}, got {self.arch!r}")
        from mrta_opt.bidders.neural.observation import features_of

        features_of(self.obs_version)  # names the known versions if unknown
        if self.baseline not in ("group", "critic"):
            raise ValueError(f"baseline must be 'group' or 'critic', got {self.baseline!r}")
        if self.baseline == "group" and self.rollouts_per_world < 2:
            raise ValueError("baseline 'group' needs rollouts_per_world >= 2")
        for name in ("updates", "worlds_per_update", "epochs", "minibatches", "max_rounds",
                     "rollouts_per_world"):  # fmt: skip
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if not 0 < self.held_out < 1:
            raise ValueError(f"held_out must be in (0, 1), got {self.held_out!r}")
        if self.tau <= 0:
            raise ValueError(f"tau must be > 0, got {self.tau!r}")
        weights = (self.w_distance, self.w_coverage, self.w_agreement)
        if min(weights) < 0 or abs(sum(weights) - 1.0) > 1e-9:
            raise ValueError(f"reward weights must be >= 0 and sum to 1, got {weights}")

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (for the model's JSON record and the logs)."""
        return dataclasses.asdict(self)


def load_config(path: str | Path, **overrides: Any) -> TrainConfig:
    """A :class:`TrainConfig` from a TOML file (flat keys; ``[net]`` for the sizes).

    Raises
    ------
    ValueError
        For an unknown key, naming it, or a bad value.
    """
    doc = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    doc.update({k: v for k, v in overrides.items() if v is not None})
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = sorted(set(doc) - known)
    if unknown:
        raise ValueError(f"{path}: unknown config key(s) {', '.join(unknown)}")
    return TrainConfig(**doc)
