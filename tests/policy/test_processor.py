"""PolicyProcessor: statistics, relative arm deltas with absolute grippers, round trips."""

from __future__ import annotations

import pytest
import torch

from geoalign_rl.config import ConfigError
from geoalign_rl.policy.processor import ALOHA_RELATIVE_DIMS, PolicyProcessor, ProcessorConfig


def test_aloha_layout_deltas_for_arms_absolute_grippers():
    proc = PolicyProcessor(ProcessorConfig(relative_action_dims=ALOHA_RELATIVE_DIMS, normalization="none"), 14, 14)
    state = torch.arange(14.0).unsqueeze(0)
    target = torch.full((1, 16, 14), 20.0)
    enc = proc.encode_actions(target, state)
    assert torch.equal(enc[0, :, 6], torch.full((16,), 20.0)) and torch.equal(enc[0, :, 13], torch.full((16,), 20.0))
    assert torch.equal(enc[0, 0, :6], 20.0 - torch.arange(6.0))
    torch.testing.assert_close(proc.decode_actions(enc, state), target)


def test_fit_normalizes_to_zero_mean_unit_std():
    torch.manual_seed(0)
    proc = PolicyProcessor(ProcessorConfig(relative_action_dims=(0,)), 3, 2)
    states = torch.randn(64, 3) * 4 + 2
    actions = torch.randn(64, 5, 2) * 3 - 1
    proc.fit(states, actions)
    assert bool(proc.fitted)
    z = proc.encode_actions(actions, states).reshape(-1, 2)
    torch.testing.assert_close(z.mean(0), torch.zeros(2), atol=1e-5, rtol=0)
    torch.testing.assert_close(z.std(0, unbiased=False), torch.ones(2), atol=1e-4, rtol=0)
    torch.testing.assert_close(proc.normalize_state(states).mean(0), torch.zeros(3), atol=1e-5, rtol=0)
    torch.testing.assert_close(proc.decode_actions(proc.encode_actions(actions, states), states), actions)


def test_custom_reference_index_and_errors():
    proc = PolicyProcessor(ProcessorConfig(relative_action_dims=(0,), relative_state_index=(2,), normalization="none"), 3, 1)
    assert proc.encode_actions(torch.ones(1, 1, 1), torch.tensor([[0.0, 0.0, 0.25]])).item() == 0.75
    with pytest.raises(ConfigError, match="relative_action_dims"):
        PolicyProcessor(ProcessorConfig(relative_action_dims=(5,)), 3, 2)
    with pytest.raises(ConfigError, match="one state index per relative action dim"):
        ProcessorConfig(relative_action_dims=(0, 1), relative_state_index=(0,))
    with pytest.raises(ValueError, match="expected \\[N, 3\\]"):
        PolicyProcessor(ProcessorConfig(), 3, 2).fit(torch.zeros(4, 2), torch.zeros(4, 1, 2))
