"""The actor inside TorchRL: one action per step with replanning, batched and unbatched, in a Collector."""

from __future__ import annotations

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs import InitTracker, TransformedEnv

from geoalign_rl import keys
from geoalign_rl.policy.config import VARIANTS
from geoalign_rl.policy.replanning import ReplanningPolicy
from toy_env import MultiCamToyEnv


def _env(batch=()):
    return TransformedEnv(MultiCamToyEnv(batch_size=batch), InitTracker())


class _CountingActor(torch.nn.Module):
    """Records the batch size of every call of the wrapped actor."""

    def __init__(self, actor):
        super().__init__()
        self.actor, self.calls = actor, []

    def __getattr__(self, name):
        try:
            return super().__getattr__(name)
        except AttributeError:
            return getattr(self.actor, name)

    def forward(self, td):
        self.calls.append(td.batch_size.numel())
        return self.actor(td)


@pytest.mark.parametrize("variant", VARIANTS)
def test_every_variant_runs_in_a_collector(variant, tiny_policy):
    policy = ReplanningPolicy(tiny_policy(variant))
    env = _env((2,))
    collector = Collector(env, policy, frames_per_batch=6, total_frames=6)
    for batch in collector:
        assert batch[keys.ACTION].shape == (2, 3, 3)
        assert batch[keys.ACTION_CHUNK].shape == (2, 3, 4, 3)
        assert torch.isfinite(batch[keys.ACTION]).all()
    collector.shutdown()


def test_unbatched_rollout_has_no_spurious_batch_dim(tiny_policy):
    policy = ReplanningPolicy(tiny_policy("rgb_only"), replan_every=2)
    out = _env().rollout(5, policy, break_when_any_done=False)
    assert out.batch_size == (5,)
    assert out[keys.ACTION].shape == (5, 3) and out[keys.ACTION_CHUNK].shape == (5, 4, 3)
    # actions are read off the cached chunk: step k executes chunk[k % replan_every]
    chunk = out[keys.ACTION_CHUNK]
    torch.testing.assert_close(out[keys.ACTION][1], chunk[1, 1])
    assert torch.equal(chunk[0], chunk[1]) and not torch.equal(chunk[1], chunk[2])  # replanned at step 2


def test_partial_resets_replan_only_the_reset_sub_envs(tiny_policy):
    actor = tiny_policy("rgb_only")
    counting = _CountingActor(actor)
    policy = ReplanningPolicy(actor, replan_every=4)
    policy.wrapper.actor = counting
    # sub-env 0 ends after 3 steps, sub-env 1 after 4: sub-env 0 replans alone at step 3
    out = _env((2,)).rollout(4, policy, break_when_any_done=False)
    assert counting.calls == [2, 1]
    chunk = out[keys.ACTION_CHUNK]  # [2 envs, 4 steps, H, A]
    assert torch.equal(chunk[1, 2], chunk[1, 3]) and not torch.equal(chunk[0, 2], chunk[0, 3])
    with pytest.raises(ValueError, match="replan_every"):
        ReplanningPolicy(actor, replan_every=5)


def test_unbatched_env_in_a_collector(tiny_policy):
    collector = Collector(_env(), ReplanningPolicy(tiny_policy("rgb_only")), frames_per_batch=5, total_frames=5)
    for batch in collector:
        assert batch.batch_size == (5,) and batch[keys.ACTION].shape == (5, 3)
        assert batch["is_init"].squeeze(-1).tolist() == [True, False, False, True, False]  # 3-step episodes
    collector.shutdown()
