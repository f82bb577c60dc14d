"""FlowMatchingLoss: a TorchRL LossModule that overfits a tiny batch and honours the action mask."""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import LossModule

from geoalign_rl import keys
from geoalign_rl.policy.actor import tiny_config
from geoalign_rl.policy.loss import FlowMatchingLoss

CFG = tiny_config()


def _batch(n=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    td = TensorDict({keys.image_key(c): torch.randint(0, 256, (n, 3, 28, 28), dtype=torch.uint8, generator=g)
                     for c in CFG.camera_names}, batch_size=[n])
    td[keys.STATE] = torch.randn(n, CFG.state_dim, generator=g)
    td[keys.INSTRUCTION] = "pick the cube"
    td[keys.ACTION_CHUNK] = torch.randn(n, CFG.horizon, CFG.action_dim, generator=g)
    return td


def test_is_a_torchrl_loss_with_configurable_keys(tiny_policy):
    loss = FlowMatchingLoss(tiny_policy())
    assert isinstance(loss, LossModule) and loss.out_keys == ["loss_flow"]
    assert loss.tensor_keys.action_chunk == keys.ACTION_CHUNK
    loss.set_keys(action_chunk="expert_chunk")
    td = _batch()
    td["expert_chunk"] = td.pop(keys.ACTION_CHUNK)
    assert loss(td)["loss_flow"].ndim == 0
    assert keys.GEO_TOKENS not in td.keys(True)  # the caller's batch is left as it was


def test_padded_steps_do_not_count(tiny_policy):
    loss = FlowMatchingLoss(tiny_policy())
    td = _batch()
    pad = torch.zeros(4, CFG.horizon, dtype=torch.bool)
    pad[:, -2:] = True
    td[keys.ACTION_IS_PAD] = pad
    other = td.clone()
    other[keys.ACTION_CHUNK][:, -2:] += 50.0
    loss.generator = torch.Generator().manual_seed(0)
    a = loss(td)["loss_flow"]
    loss.generator = torch.Generator().manual_seed(0)
    assert torch.equal(a, loss(other)["loss_flow"])
    del other[keys.ACTION_IS_PAD]
    loss.generator = torch.Generator().manual_seed(0)
    assert loss(other)["loss_flow"] > a + 10


def test_overfitting_a_tiny_batch_drives_the_loss_down(tiny_policy):
    torch.manual_seed(0)
    actor = tiny_policy()
    loss_fn = FlowMatchingLoss(actor, generator=torch.Generator().manual_seed(0))
    batch = _batch(n=2)
    opt = torch.optim.AdamW(actor.parameter_groups(), lr=3e-3)
    losses = []
    for _ in range(60):
        loss = loss_fn(batch)["loss_flow"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    first, last = sum(losses[:5]) / 5, sum(losses[-5:]) / 5
    assert last < 0.5 * first, (first, last)
    # the sampled chunks approach the memorized targets
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        err = (actor(batch.clone())[keys.ACTION_CHUNK] - batch[keys.ACTION_CHUNK]).pow(2).mean()
    assert err < batch[keys.ACTION_CHUNK].pow(2).mean()
