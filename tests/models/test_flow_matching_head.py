"""Flow math and the GR00T-style FlowMatchingHead: sampler, time buckets, Euler, masks, DiT layout."""

from __future__ import annotations

import pytest
import torch

from geoalign_rl.models import flow
from geoalign_rl.models.dit import DiT
from geoalign_rl.models.flow_matching_head import FlowHeadConfig, FlowMatchingHead

CFG = FlowHeadConfig(width=16, depth=3, num_heads=2, output_dim=16, num_future_tokens=2)


def _head(**kw):
    torch.manual_seed(0)
    return FlowMatchingHead(CFG.replace(**kw), state_dim=4, action_dim=3, horizon=5, context_dim=8).eval()


def test_euler_integrates_constant_velocity_exactly():
    x0 = torch.randn(2, 5, 3)
    v = torch.randn(2, 5, 3)
    for steps in (1, 4, 7):
        torch.testing.assert_close(flow.euler_integrate(lambda x, t: v, x0, steps), x0 + v)
    times = []
    flow.euler_integrate(lambda x, t: times.append(t) or torch.zeros_like(x), x0, 4)
    assert times == [0.0, 0.25, 0.5, 0.75]  # GR00T's inference times


def test_beta_time_sampler_matches_groot():
    g = torch.Generator().manual_seed(0)
    tau = flow.sample_beta_time(40000, alpha=1.5, beta=1.0, s=0.999, generator=g)
    # u ~ Beta(1.5, 1): E[u] = 0.6, so E[tau] = (0.999 - 0.6) / 0.999
    assert abs(tau.mean().item() - (0.999 - 0.6) / 0.999) < 0.01
    assert tau.min() >= (0.999 - 1) / 0.999 - 1e-6 and tau.max() <= 1.0
    # P(u <= x) = x^1.5  =>  P(tau >= 1 - 0.5 / 0.999 * ...) : check one quantile of u directly
    u = 0.999 - 0.999 * tau
    assert abs((u <= 0.5).float().mean().item() - 0.5**1.5) < 0.01
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    assert torch.equal(flow.sample_beta_time(5, generator=g1), flow.sample_beta_time(5, generator=g2))


def test_discretization_has_1000_buckets():
    t = torch.tensor([-0.001, 0.0, 0.0015, 0.5, 1.0])
    assert flow.discretize_time(t, 1000).tolist() == [0, 0, 1, 500, 999]


def test_interpolation_and_masked_loss_by_hand():
    eps, a = torch.zeros(2, 2, 1), torch.ones(2, 2, 1)
    x = flow.interpolate(eps, a, torch.tensor([0.25, 1.0]))
    assert x[:, :, 0].tolist() == [[0.25, 0.25], [1.0, 1.0]]
    assert torch.equal(flow.target_velocity(eps, a), a)
    v = torch.tensor([[[1.0], [3.0]], [[0.0], [10.0]]])
    mask = torch.tensor([[True, True], [True, False]])
    # (1 + 9 + 0) / 3 over the three unmasked entries; the padded 100 does not count
    assert flow.masked_flow_loss(v, torch.zeros_like(v), mask).item() == pytest.approx(10 / 3)
    with pytest.raises(ValueError, match="no entry"):
        flow.masked_flow_loss(v, v, torch.zeros(2, 2, dtype=torch.bool))


def test_sampling_uses_the_given_noise_and_four_steps():
    head = _head()
    s, c, m = torch.randn(2, 4), torch.randn(2, 6, 8), torch.ones(2, 6, dtype=torch.bool)
    noise = torch.randn(2, 5, 3)
    out = head(s, c, m, noise=noise)
    assert out.shape == (2, 5, 3)
    assert torch.equal(out, head(s, c, m, noise=noise.clone()))
    assert not torch.allclose(out, head(s, c, m, noise=noise + 1))
    calls = []
    head.velocity = lambda x, t, *a: calls.append(t.tolist()) or torch.zeros_like(x)
    head(s, c, m, noise=noise)
    assert calls == [[0, 0], [250, 250], [500, 500], [750, 750]]
    with pytest.raises(ValueError, match="initial noise"):
        _head()(s, c, m, noise=torch.zeros(2, 4, 3))


def test_key_padding_mask_hides_context_tokens():
    head = _head()
    s, c, x, t = torch.randn(2, 4), torch.randn(2, 6, 8), torch.randn(2, 5, 3), torch.tensor([10, 600])
    m = torch.ones(2, 6, dtype=torch.bool)
    m[:, 4:] = False
    c2 = c.clone()
    c2[:, 4:] = 100.0
    torch.testing.assert_close(head.velocity(x, t, s, c, m), head.velocity(x, t, s, c2, m))
    c3 = c.clone()
    c3[:, 0] = 3 * torch.randn(2, 8)  # (a constant shift would be removed by the context LayerNorm)
    assert not torch.allclose(head.velocity(x, t, s, c, m), head.velocity(x, t, s, c3, m))


def test_dit_interleaves_self_attention_and_uses_adaln():
    dit = DiT(width=16, depth=4, num_heads=2, context_dim=8, output_dim=4)
    assert [b.cross for b in dit.blocks] == [True, False, True, False]
    assert [b.cross for b in DiT(16, 2, 2, 8, 4, interleave_self_attention=False).blocks] == [True, True]
    with torch.no_grad():
        for p in dit.parameters():
            p.add_(0.1 * torch.randn_like(p))
    x, c = torch.randn(1, 3, 16), torch.randn(1, 2, 8)
    assert not torch.allclose(dit(x, torch.tensor([0]), c), dit(x, torch.tensor([900]), c))  # time conditions


def test_state_dropout_only_in_training():
    head = _head(state_dropout=0.99)
    s, c, m = torch.randn(2, 4), torch.randn(2, 6, 8), torch.ones(2, 6, dtype=torch.bool)
    x, t = torch.randn(2, 5, 3), torch.tensor([1, 2])
    torch.manual_seed(1)
    head.train()
    dropped = head.velocity(x, t, s, c, m)
    torch.manual_seed(1)
    torch.testing.assert_close(dropped, head.velocity(x, t, s * 7, c, m))  # state token zeroed
    head.eval()
    assert not torch.allclose(head.velocity(x, t, s, c, m), head.velocity(x, t, s * 7, c, m))


class _ConstantToken(torch.nn.Module):
    """Stands in for the state encoder: every sample's state token is ``token [1, D]``."""

    def __init__(self, token: torch.Tensor):
        super().__init__()
        self.token = token

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return self.token.reshape(1, -1).expand(state.shape[0], -1)  # [B, D]


def test_dropped_state_token_is_the_learned_mask_token_as_groot():
    head = _head(state_dropout=0.5)
    assert head.mask_token.shape == (1, 1, CFG.width) and head.mask_token.requires_grad
    assert _head().mask_token is None  # no state dropout, no extra parameter (cpu checkpoints unchanged)
    s, c, m = torch.randn(3, 4), torch.randn(3, 6, 8), torch.ones(3, 6, dtype=torch.bool)
    x, t = torch.randn(3, 5, 3), torch.tensor([1, 400, 990])
    with torch.no_grad():
        expected_kept = head.velocity(x, t, s, c, m)  # eval: no dropout
        encoder = head.state_encoder
        head.state_encoder = _ConstantToken(head.mask_token.detach())
        with_mask_token = head.velocity(x, t, s, c, m)  # every state token is the mask token
        head.state_encoder = _ConstantToken(torch.zeros(CFG.width))
        with_zero_token = head.velocity(x, t, s, c, m)
        head.state_encoder = encoder
        head.train()
        dropped = head.velocity(x, t, s, c, m, state_keep=torch.zeros(3, dtype=torch.bool))
        torch.testing.assert_close(dropped, head.velocity(x, t, s * 7 - 1, c, m, state_keep=torch.zeros(3, dtype=torch.bool)))
        torch.testing.assert_close(dropped, with_mask_token)
        assert not torch.allclose(dropped, with_zero_token)  # the old behaviour zeroed the dropped token
        mixed = head.velocity(x, t, s, c, m, state_keep=torch.tensor([True, False, True]))
    torch.testing.assert_close(mixed[[0, 2]], expected_kept[[0, 2]])
    torch.testing.assert_close(mixed[1], with_mask_token[1])
