"""``update_threads``: the PPO update runs on that many torch threads, the rollout on one."""

from __future__ import annotations

import pytest
import torch

import learning.train as train_module
from learning.config import ConfigError, TrainConfig
from mrta_opt import worlds


@pytest.mark.parametrize("bad", [0, -2, 1.5, "2", True])
def test_update_threads_must_be_a_positive_integer(bad):
    with pytest.raises(ConfigError, match="update_threads"):
        TrainConfig(update_threads=bad)


def test_the_update_runs_on_update_threads_and_the_rollout_on_one(tmp_path, monkeypatch):
    from mrta_opt.dataset_builder import build_dataset

    build_dataset("mini", worlds.validation_set(3, 6, seed=4, capacity="tight"),
                  cache_dir=tmp_path, workers=1, progress=False)  # fmt: skip
    seen: dict[str, list[int]] = {"collect": [], "update": []}
    real_collect, real_update = train_module.collect, train_module.ppo_update

    def collect(*args, **kwargs):
        seen["collect"].append(torch.get_num_threads())
        return real_collect(*args, **kwargs)

    def ppo_update(*args, **kwargs):
        seen["update"].append(torch.get_num_threads())
        return real_update(*args, **kwargs)

    monkeypatch.setattr(train_module, "collect", collect)
    monkeypatch.setattr(train_module, "ppo_update", ppo_update)
    cfg = TrainConfig(arch="nam", net={"hidden": 8}, datasets=[str(tmp_path / "mini.json")],
                      data_dir=".", held_out=0.34, eval_worlds=2, updates=2, worlds_per_update=2,
                      rollouts_per_world=2, epochs=1, minibatches=1, eval_every=2,
                      checkpoint_every=2, out_dir=str(tmp_path / "runs"), seed=1,
                      update_threads=2)  # fmt: skip
    run = train_module.train(cfg, progress=False)
    assert seen == {"collect": [1, 1], "update": [2, 2]}
    assert torch.get_num_threads() == 1
    assert len((run / "log.csv").read_text().splitlines()) == 3
