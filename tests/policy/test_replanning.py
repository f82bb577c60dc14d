"""ReplanningPolicy and TemporalEnsemble against a stub chunk actor whose chunks say who made them.

The stub's chunk for row ``b`` of its ``c``-th call holds ``(c, k, 0)`` at chunk step ``k``, so every
executed action tells which call planned it and how far into that chunk the env is.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector
from torchrl.envs import InitTracker, SerialEnv, TransformedEnv

from geoalign_rl import keys
from geoalign_rl.policy.replanning import ReplanningPolicy
from toy_env import MultiCamToyEnv

H = 4  # chunk length of the stub


class StubChunkActor(TensorDictModuleBase):
    """Writes ``ACTION_CHUNK [n, H, 3]`` with ``chunk[b, k] = (call index, k, 0)``; records each call's batch size."""

    def __init__(self):
        super().__init__()
        self.config = SimpleNamespace(horizon=H, replan_every=H, ensemble_decay=None)
        self.in_keys, self.out_keys = [keys.STATE], [keys.ACTION_CHUNK]
        self.calls: list[int] = []

    def forward(self, td):
        n = td.batch_size[0]
        chunk = torch.zeros(n, H, 3)
        chunk[..., 0] = len(self.calls)
        chunk[..., 1] = torch.arange(H, dtype=torch.float32)
        self.calls.append(n)
        td.set(keys.ACTION_CHUNK, chunk)
        return td


def test_partial_reset_mid_chunk_starts_a_new_chunk_for_that_env_only():
    """SerialEnv of episodes of 3 and 5 steps, open loop (replan every H=4) in a Collector."""
    env = TransformedEnv(SerialEnv(2, [lambda: MultiCamToyEnv(episode_length=3), lambda: MultiCamToyEnv(episode_length=5)]),
                         InitTracker())
    actor = StubChunkActor()
    collector = Collector(env, ReplanningPolicy(actor), frames_per_batch=16, total_frames=16)
    calls_before = len(actor.calls)  # a collector may probe the policy once when it is built
    batch = next(iter(collector))
    collector.shutdown()
    assert batch.batch_size == (2, 8)
    call, step = batch[keys.ACTION][..., 0].long() - calls_before, batch[keys.ACTION][..., 1].long()
    is_init = batch["is_init"].squeeze(-1)
    assert is_init.tolist() == [[True, False, False, True, False, False, True, False],
                                [True, False, False, False, False, True, False, False]]
    # env 0 ends after 3 steps: at t=3, mid-chunk, it starts its new episode with a new chunk (call 1)
    # while env 1 goes on executing step 3 of the first chunk; env 1 replans at t=4 (interval) and
    # t=5 (its reset), env 0 again at t=6 (its reset).
    assert call.tolist() == [[0, 0, 0, 1, 1, 1, 4, 4], [0, 0, 0, 0, 2, 3, 3, 3]]
    assert step.tolist() == [[0, 1, 2, 0, 1, 2, 0, 1], [0, 1, 2, 3, 0, 0, 1, 2]]
    assert actor.calls[calls_before:] == [2, 1, 1, 1, 1]  # only the env that needs a chunk is queried


def _ensemble_steps(policy, is_init_rows):
    """Runs ``policy`` on a batch of 2 for each row of ``is_init`` flags; returns the executed actions ``[T, 2, 3]``."""
    actions = []
    for flags in is_init_rows:
        td = TensorDict({keys.STATE: torch.zeros(2, 5), "is_init": torch.tensor(flags).reshape(2, 1)}, [2])
        actions.append(policy(td)[keys.ACTION].clone())
    return torch.stack(actions)


@pytest.mark.parametrize("decay", [0.0, 0.7, -0.7])
def test_temporal_ensemble_is_acts_weighted_mean_and_restarts_on_reset(decay):
    actor = StubChunkActor()
    policy = ReplanningPolicy(actor, ensemble_decay=decay)
    # both envs start at t=0; env 1 is reset again at t=3
    rows = [[True, True], [False, False], [False, False], [False, True], [False, False], [False, False]]
    actions = _ensemble_steps(policy, rows)
    assert actor.calls == [2] * len(rows)  # queried every step

    def expected(t, start):
        """ACT: chunks made at s in [max(start, t-H+1), t], chunk s predicting step t as chunk_s[t - s] = (s, t - s),
        weighted exp(-k s) (older chunks weigh more)."""
        made = range(max(start, t - H + 1), t + 1)
        w = torch.tensor([math.exp(-decay * s) for s in made])
        pred = torch.tensor([[s, t - s, 0.0] for s in made])
        return (w[:, None] * pred).sum(0) / w.sum()

    for t in range(len(rows)):
        torch.testing.assert_close(actions[t, 0], expected(t, start=0))
        torch.testing.assert_close(actions[t, 1], expected(t, start=0 if t < 3 else 3))
    assert torch.equal(actions[3, 1], torch.tensor([3.0, 0.0, 0.0]))  # reset: only the new chunk counts
    if decay > 0:  # not the plain mean: older chunks dominate
        assert actions[5, 0, 0] < sum(range(2, 6)) / 4
    if decay < 0:  # newer chunks dominate
        assert actions[5, 0, 0] > sum(range(2, 6)) / 4


def test_a_non_finite_ensemble_decay_is_refused():
    with pytest.raises(ValueError, match="ensemble_decay=inf is invalid"):
        ReplanningPolicy(StubChunkActor(), ensemble_decay=float("inf"))
    with pytest.raises(ValueError, match="ensemble_decay=-30.0 is invalid"):  # exp(30 (H - 1)) overflows float32
        ReplanningPolicy(StubChunkActor(), ensemble_decay=-30.0)


def test_temporal_ensemble_on_an_unbatched_env_is_reset_by_is_init():
    actor = StubChunkActor()
    policy = ReplanningPolicy(actor, ensemble_decay=0.0)
    out = []
    for init in (True, False, True):
        td = TensorDict({keys.STATE: torch.zeros(5), "is_init": torch.tensor([init])}, [])
        out.append(policy(td)[keys.ACTION])
    assert out[0].shape == (3,)
    torch.testing.assert_close(out[1], torch.tensor([0.5, 0.5, 0.0]))  # mean of (0, 1) and (1, 0)
    torch.testing.assert_close(out[2], torch.tensor([2.0, 0.0, 0.0]))  # fresh after the reset
