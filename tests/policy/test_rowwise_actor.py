"""RowwiseActor: a batch of envs gets, row for row, the actions each env alone gets, bit for bit."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from geoalign_rl import keys
from geoalign_rl.policy.replanning import ReplanningPolicy
from geoalign_rl.policy.rowwise_actor import RowwiseActor


def _observations(cfg, steps: int, batch: int) -> list[TensorDict]:
    g = torch.Generator().manual_seed(0)
    out = []
    for _ in range(steps):
        h, w = cfg.image_size
        td = TensorDict({keys.image_key(c): torch.randint(0, 256, (batch, 3, h, w), dtype=torch.uint8, generator=g)
                         for c in cfg.camera_names}, [batch])
        td[keys.STATE] = torch.randn(batch, cfg.state_dim, generator=g)
        td[keys.SEED] = torch.arange(batch).reshape(batch, 1)
        td[keys.INSTRUCTION] = "pick the cube"
        out.append(td)
    return out


@pytest.mark.parametrize("ensemble_decay", [None, 0.01], ids=["chunks", "ensembled"])
def test_a_batch_of_envs_gets_the_actions_of_each_env_alone(tiny_policy, ensemble_decay):
    """Three envs, resets at different steps (partial replans of sub-batches): each row's actions are
    those of one env fed that row, exactly."""
    actor = tiny_policy("geoalign").eval()
    batch, steps = 3, 7
    resets = torch.zeros(steps, batch, 1, dtype=torch.bool)
    resets[0] = True
    resets[3, 1] = resets[4, 0] = True  # one env at a time: the others keep their chunk
    observations = _observations(actor.config, steps, batch)
    with torch.inference_mode(), set_exploration_type(ExplorationType.DETERMINISTIC):
        together = ReplanningPolicy(RowwiseActor(actor), ensemble_decay=ensemble_decay)
        alone = [ReplanningPolicy(actor, ensemble_decay=ensemble_decay) for _ in range(batch)]
        carried, carried_alone = None, [None] * batch
        for t in range(steps):
            td = observations[t].clone().set("is_init", resets[t])
            if carried is not None:  # the chunk cache and counter travel with the rollout, as in a collector
                td.update(carried.exclude(*td.keys(), keys.ACTION))
            out = together(td)
            carried = out.clone()
            for i in range(batch):
                row = observations[t][i : i + 1].clone().set("is_init", resets[t, i : i + 1])
                if carried_alone[i] is not None:
                    row.update(carried_alone[i].exclude(*row.keys(), keys.ACTION))
                single = alone[i](row)
                carried_alone[i] = single.clone()
                assert torch.equal(out[keys.ACTION][i], single[keys.ACTION][0]), (t, i)
    assert RowwiseActor(actor).config is actor.config
