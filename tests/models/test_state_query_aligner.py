"""StateQueryAligner: the paper's equations, state-dependent attention, and the ablation modes."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from geoalign_rl.models.state_query_aligner import AlignerConfig, StateQueryAligner

CFG = AlignerConfig(num_queries=3, num_heads=2, state_hidden=8)


def _aligner(source="state", seed=0):
    torch.manual_seed(seed)
    a = StateQueryAligner(CFG, state_dim=4, d_g=6, d_v=5, num_views=2, grid_size=(2, 3), query_source=source)
    with torch.no_grad():  # non-trivial values everywhere (LN affines, biases, query slots)
        for p in a.parameters():
            p.add_(0.3 * torch.randn_like(p))
    return a.eval()


def _ln(x, norm):
    return F.layer_norm(x, x.shape[-1:], norm.weight, norm.bias, norm.eps)


def test_matches_hand_written_equations():
    a = _aligner()
    phi, s = torch.randn(2, 12, 6), torch.randn(2, 4)
    z, attn = a(phi, s)
    # h = LN(E_s(s)); Q = reshape(W_q h, K, d_g) + P_q
    e = a.state_encoder
    h = _ln(e[2](F.gelu(e[0](s))), a.state_norm)
    q = (h @ a.query_proj.weight.T + a.query_proj.bias).view(2, 3, 6) + a.query_pos
    # G_bar = Q + MHA(LN(Q), LN(Phi), LN(Phi)) with 2 heads of width 3
    wq, wk, wv = a.attn.in_proj_weight.chunk(3)
    bq, bk, bv = a.attn.in_proj_bias.chunk(3)
    qn, kvn = _ln(q, a.norm_q), _ln(phi, a.norm_kv)
    heads, weights = [], []
    for i in range(2):
        sl = slice(3 * i, 3 * i + 3)
        qi = qn @ wq[sl].T + bq[sl]
        ki = kvn @ wk[sl].T + bk[sl]
        vi = kvn @ wv[sl].T + bv[sl]
        w = torch.softmax(qi @ ki.transpose(1, 2) / 3**0.5, dim=-1)  # [B, K, L]
        weights.append(w)
        heads.append(w @ vi)
    mha = torch.cat(heads, -1) @ a.attn.out_proj.weight.T + a.attn.out_proj.bias
    g_bar = q + mha
    f = a.ffn
    g = g_bar + f[2](F.gelu(f[0](_ln(g_bar, a.norm_ffn))))
    z_ref = _ln(g, a.norm_out) @ a.out_proj.weight.T + a.out_proj.bias
    torch.testing.assert_close(z, z_ref, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(attn, torch.stack(weights, 1).view(2, 2, 3, 2, 2, 3), rtol=1e-5, atol=1e-6)


def test_attention_follows_the_state_only_with_state_queries():
    phi = torch.randn(1, 12, 6).expand(2, -1, -1)
    s = torch.randn(2, 4)
    _, attn = _aligner("state")(phi, s)
    assert (attn[0] - attn[1]).abs().max() > 1e-3
    z, attn = _aligner("learned")(phi, s)
    torch.testing.assert_close(attn[0], attn[1])
    torch.testing.assert_close(z[0], z[1])


def test_pooled_tokens_are_static_and_uniform():
    a = _aligner("pooled")
    phi = torch.randn(2, 12, 6)
    z1, attn = a(phi, torch.randn(2, 4))
    z2, _ = a(phi, torch.randn(2, 4))
    torch.testing.assert_close(z1, z2)  # no dependence on the state
    torch.testing.assert_close(attn, torch.full_like(attn, 1 / 12))
    # global average pooling: permuting the grid does not change the tokens
    torch.testing.assert_close(a(phi[:, torch.randperm(12)], torch.zeros(2, 4))[0], z1, rtol=1e-5, atol=1e-5)


def test_bad_inputs_are_named():
    with pytest.raises(ValueError, match="query_source"):
        StateQueryAligner(CFG, 4, 6, 5, 2, (2, 3), query_source="nope")
    with pytest.raises(ValueError, match="expected num_views"):
        _aligner()(torch.randn(1, 10, 6), torch.randn(1, 4))


@pytest.mark.parametrize("training", [False, True])
def test_cross_attention_is_multihead_attention(training):
    """The folded projections (StateQueryAligner.cross_attention) give nn.MultiheadAttention's output,
    weights and gradients, up to float round-off."""
    torch.manual_seed(1)
    a = StateQueryAligner(AlignerConfig(num_queries=4, num_heads=4, state_hidden=8), state_dim=4, d_g=16, d_v=5,
                          num_views=2, grid_size=(3, 3))
    with torch.no_grad():
        for p in a.attn.parameters():
            p.add_(0.3 * torch.randn_like(p))
    a.train(training)
    q, kv = torch.randn(3, 4, 16, requires_grad=True), torch.randn(3, 18, 16, requires_grad=True)
    out, attn = a.cross_attention(q, kv)
    ref, ref_attn = a.attn(q, kv, kv, need_weights=True, average_attn_weights=False)
    torch.testing.assert_close(out, ref, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(attn, ref_attn, rtol=1e-5, atol=1e-7)
    weights = torch.randn_like(out)
    grads = torch.autograd.grad((out * weights).sum(), [q, kv, *a.attn.parameters()])
    ref_grads = torch.autograd.grad((ref * weights).sum(), [q, kv, *a.attn.parameters()])
    for g, r in zip(grads, ref_grads):
        torch.testing.assert_close(g, r, rtol=1e-4, atol=1e-5)
