"""Every encoder's output against a forward pass built here from the paper's equations.

The reference pass uses only the encoder's parameter tensors and plain torch: ``F.conv2d`` with the paper's
kernel, stride and padding ("Network Hyperparameters"), BatchNorm written out with the running statistics,
the global branch ``u_i = v.k_i + b_u``, ``beta = softmax(u)``, ``c = sum_i beta_i k_i`` and the local branch
``s_i = w.k_i + b_s``, top-K, ``q = Linear(concat(c, Linear(proprio)))`` and ``nn.MultiheadAttention`` (loaded
with the encoder's attention weights) over the kept features ("Global-Local Attention Decomposition").
Every parameter, bias and BatchNorm statistic is drawn at random first, so no term vanishes by its init.
"""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from glad_rl.envs.config import MapConfig
from glad_rl.modules import AMEEncoder, AMEGCEncoder, FeatureCNN, GLADEncoder, sample_gumbel
from glad_rl.modules.actor_critic import update_batchnorm_stats

P, D, HEADS = 5, 64, 16
MAP = MapConfig()  # 33 x 21 points, 0.05 m
L, W = 33, 21


def _randomise(module: nn.Module, seed: int = 0) -> nn.Module:
    """Every parameter ~ N(0, 0.3^2) and every BatchNorm's running statistics drawn too (var > 0)."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(0.3 * torch.randn(p.shape, generator=gen))
        for m in module.modules():
            if isinstance(m, nn.BatchNorm2d):
                m.running_mean.copy_(0.2 * torch.randn(m.running_mean.shape, generator=gen))
                m.running_var.copy_(0.5 + torch.rand(m.running_var.shape, generator=gen))
    return module


def _inputs(batch=2, seed=1, proprio_dim=P):
    gen = torch.Generator().manual_seed(seed)
    return torch.randn(batch, L, W, 3, generator=gen), torch.randn(batch, proprio_dim, generator=gen)


def _bn(x, bn):
    """BatchNorm2d with running statistics: (x - mean) / sqrt(var + eps) * gamma + beta, per channel."""
    shape = (1, -1, 1, 1)
    return ((x - bn.running_mean.view(shape)) / torch.sqrt(bn.running_var.view(shape) + 1e-5)
            * bn.weight.view(shape) + bn.bias.view(shape))


def _cnn(cnn: FeatureCNN, hmap, stride=2):
    """The paper's CNN: conv k5 (stride 2, pad 2) -> ReLU -> BN -> conv k3 (pad 1) -> ReLU -> BN, features
    flattened row-major over the output grid: feature a * W' + b is output cell (a, b)."""
    x = hmap.permute(0, 3, 1, 2) if cnn.in_channels == 3 else hmap[..., 2][:, None]
    x = _bn(torch.relu(F.conv2d(x, cnn.conv1.weight, cnn.conv1.bias, stride=stride, padding=2)), cnn.bn1)
    x = _bn(torch.relu(F.conv2d(x, cnn.conv2.weight, cnn.conv2.bias, stride=1, padding=1)), cnn.bn2)
    return x.flatten(2).transpose(1, 2)  # (B, C, L', W') -> (B, L' W', C)


def _mha(attention, query, feats):
    """``nn.MultiheadAttention`` with the encoder's weights: output (B, D), head-averaged weights (B, M)."""
    ref = nn.MultiheadAttention(D, HEADS, batch_first=True)
    ref.load_state_dict(attention.state_dict())
    out, weights = ref(query[:, None], feats, feats, need_weights=True, average_attn_weights=True)
    return out[:, 0], weights[:, 0]


def _close(a, b):
    torch.testing.assert_close(a, b, atol=2e-5, rtol=1e-4)


def test_feature_cnn_is_the_papers_two_conv_layers_with_running_statistics():
    cnn = _randomise(FeatureCNN(MAP))
    hmap, _ = _inputs()
    feats = cnn(hmap)
    assert feats.shape == (2, 17 * 11, D)
    _close(feats, _cnn(cnn, hmap))
    _close(cnn(hmap[None]), feats[None])  # leading dims are flattened and restored


def test_update_running_stats_is_one_momentum_step_per_layer():
    """torch's BatchNorm rule with momentum m: new = (1 - m) old + m batch, the variance unbiased; the
    second layer's batch statistics are of its input after the first layer is normalised by the *new*
    running statistics (BN in training mode normalises with the batch statistics, which become them at
    m = 1 only)."""
    cnn = _randomise(FeatureCNN(MAP, bn_momentum=0.25))
    hmap, _ = _inputs(batch=3)
    m = 0.25
    old1 = cnn.bn1.running_mean.clone(), cnn.bn1.running_var.clone()
    old2 = cnn.bn2.running_mean.clone(), cnn.bn2.running_var.clone()
    h1 = torch.relu(F.conv2d(hmap.permute(0, 3, 1, 2), cnn.conv1.weight, cnn.conv1.bias, stride=2, padding=2))
    mean1, var1 = h1.mean((0, 2, 3)), h1.var((0, 2, 3), unbiased=True)
    # in training mode BN normalises its batch with the batch's own (biased) statistics
    x1 = ((h1 - mean1.view(1, -1, 1, 1)) / torch.sqrt(h1.var((0, 2, 3), unbiased=False).view(1, -1, 1, 1)
                                                      + 1e-5) * cnn.bn1.weight.view(1, -1, 1, 1)
          + cnn.bn1.bias.view(1, -1, 1, 1))
    h2 = torch.relu(F.conv2d(x1, cnn.conv2.weight, cnn.conv2.bias, stride=1, padding=1))
    mean2, var2 = h2.mean((0, 2, 3)), h2.var((0, 2, 3), unbiased=True)
    cnn.update_running_stats(hmap)
    _close(cnn.bn1.running_mean, (1 - m) * old1[0] + m * mean1)
    _close(cnn.bn1.running_var, (1 - m) * old1[1] + m * var1)
    _close(cnn.bn2.running_mean, (1 - m) * old2[0] + m * mean2)
    _close(cnn.bn2.running_var, (1 - m) * old2[1] + m * var2)
    assert not cnn.bn1.training and not cnn.bn2.training
    _close(cnn(hmap), _cnn(cnn, hmap))  # and the forward then reads the new statistics


def test_update_batchnorm_stats_uses_evenly_strided_samples():
    """At most ``max_samples`` rows, every (rows // max_samples)-th from the flattened leading dims."""
    torch.manual_seed(0)
    enc = _randomise(GLADEncoder(P, MAP))
    twin = _randomise(GLADEncoder(P, MAP))
    gen = torch.Generator().manual_seed(3)
    hmap = torch.randn(3, 3, L, W, 3, generator=gen)  # 9 rows: stride 9 // 4 = 2 -> rows 0, 2, 4, 6
    update_batchnorm_stats(enc, hmap, max_samples=4)
    twin.cnn.update_running_stats(hmap.reshape(9, L, W, 3)[[0, 2, 4, 6]])
    for name in ("running_mean", "running_var"):
        for bn in ("bn1", "bn2"):
            torch.testing.assert_close(getattr(getattr(enc.cnn, bn), name),
                                       getattr(getattr(twin.cnn, bn), name), atol=0, rtol=0)


def _glad_by_hand(enc: GLADEncoder, hmap, proprio, noise=None, tau=1.0):
    """The paper's GLAD pass: (output, beta, kept indices, MHA weights)."""
    feats = _cnn(enc.cnn, hmap)
    parts, beta = [], None
    query_in = enc.proprio_proj(proprio) if enc.local_branch else None
    if enc.global_branch:
        u = feats @ enc.global_logit.weight[0] + enc.global_logit.bias
        beta = torch.softmax(u, dim=-1)
        c = (beta[..., None] * feats).sum(1)
        parts.append(c)
        if enc.local_branch:
            query_in = torch.cat([c, query_in], dim=-1)
    idx = weights = None
    if enc.local_branch:
        s = feats @ enc.saliency.weight[0] + enc.saliency.bias
        perturbed = s if noise is None else s + noise
        idx = perturbed.topk(enc.k, dim=-1).indices
        kept = torch.stack([feats[b, idx[b]] for b in range(feats.shape[0])])
        if noise is not None:  # straight-through: value 1, gradient of softmax((s + g) / tau)
            soft = torch.softmax(perturbed / tau, dim=-1).gather(-1, idx)
            kept = kept * (soft - soft.detach() + 1.0)[..., None]
        f, weights = _mha(enc.attention, enc.query(query_in), kept)
        parts.append(f)
    return torch.cat(parts, dim=-1), beta, idx, weights


@pytest.mark.parametrize("branches", [(True, True), (False, True), (True, False)],
                         ids=["glad", "glad_no_global", "glad_no_local"])
def test_glad_eval_pass_matches_the_papers_equations(branches):
    torch.manual_seed(0)
    enc = _randomise(GLADEncoder(P, MAP, k=8, global_branch=branches[0], local_branch=branches[1])).eval()
    hmap, proprio = _inputs()
    out, att = enc(hmap, proprio, return_attention=True)
    want, beta, idx, weights = _glad_by_hand(enc, hmap, proprio)
    assert out.shape == want.shape == (2, D * sum(branches))
    _close(out, want)
    if beta is not None:
        _close(att["global_weights"], beta)
    if idx is not None:
        assert torch.equal(att["local_indices"], idx)  # descending saliency
        _close(att["local_weights"], weights)


def test_glad_training_pass_keeps_the_top_k_of_the_perturbed_scores_with_straight_through_gradients():
    """Given Gumbel noise: the forward value is the hard pass over the top-K of s + g (the weights are
    exactly 1) and every parameter's gradient is the straight-through one, at a temperature tau != 1."""
    torch.manual_seed(0)
    enc = _randomise(GLADEncoder(P, MAP, k=8, tau=0.5)).train()
    hmap, proprio = _inputs()
    noise = sample_gumbel((2, enc.num_features), torch.Generator().manual_seed(5), torch.device("cpu"))
    out, att = enc(hmap, proprio, return_attention=True, gumbel_noise=noise)
    want, _, idx, _ = _glad_by_hand(enc, hmap, proprio, noise=noise, tau=0.5)
    _close(out, want)
    assert torch.equal(att["local_indices"], idx)
    params = [enc.saliency.weight, enc.saliency.bias, enc.global_logit.weight, enc.cnn.conv1.weight]
    probe = torch.randn(out.shape, generator=torch.Generator().manual_seed(6))
    got = torch.autograd.grad((out * probe).sum(), params)
    ref = torch.autograd.grad((want * probe).sum(), params)
    for g, r in zip(got, ref, strict=True):
        torch.testing.assert_close(g, r, atol=1e-5, rtol=1e-3)
    assert enc.saliency.weight.grad is None and got[0].abs().sum() > 0  # the saliency does learn


def test_gumbel_noise_is_minus_log_minus_log_of_uniforms_from_the_generator():
    got = sample_gumbel((3, 7), torch.Generator().manual_seed(2), torch.device("cpu"))
    u = torch.rand(3, 7, generator=torch.Generator().manual_seed(2))
    torch.testing.assert_close(got, -torch.log(-torch.log(u)))


def test_glad_draws_the_gumbel_noise_it_uses_from_its_seeded_generator():
    torch.manual_seed(0)
    enc = _randomise(GLADEncoder(P, MAP, k=8, seed=7)).train()
    hmap, proprio = _inputs()
    out, noise = enc.encode(hmap, proprio)
    drawn = sample_gumbel((2, enc.num_features), torch.Generator().manual_seed(7), torch.device("cpu"))
    torch.testing.assert_close(noise, drawn, atol=0, rtol=0)
    _close(out, _glad_by_hand(enc, hmap, proprio, noise=drawn)[0])


def test_ame_is_attention_over_every_feature_with_a_proprio_query():
    torch.manual_seed(0)
    enc = _randomise(AMEEncoder(P, MAP)).eval()
    hmap, proprio = _inputs()
    out, att = enc(hmap, proprio, return_attention=True)
    feats = _cnn(enc.cnn, hmap)
    want, weights = _mha(enc.attention, enc.query(enc.proprio_proj(proprio)), feats)
    _close(out, want)
    _close(att["local_weights"], weights)
    assert torch.equal(att["local_indices"], torch.arange(187).expand(2, -1))


def test_original_ame_convolves_heights_and_appends_each_features_scan_point():
    """``stride=1, convolve_coordinates=False``: a height-only CNN, one feature per scan point, the point's
    xyz appended and mapped back to D by a linear layer."""
    torch.manual_seed(0)
    enc = _randomise(AMEEncoder(P, MAP, stride=1, convolve_coordinates=False)).eval()
    hmap, proprio = _inputs()
    feats = _cnn(enc.cnn, hmap, stride=1)
    feats = enc.position_proj(torch.cat([feats, hmap.reshape(2, L * W, 3)], dim=-1))
    want, _ = _mha(enc.attention, enc.query(enc.proprio_proj(proprio)), feats)
    _close(enc(hmap, proprio), want)


def test_ame_gc_adds_a_max_pooled_elu_mlp_to_the_query_and_the_output():
    torch.manual_seed(0)
    enc = _randomise(AMEGCEncoder(P, MAP)).eval()
    hmap, proprio = _inputs()
    feats = _cnn(enc.cnn, hmap)
    first, second = (m for m in enc.global_mlp if isinstance(m, nn.Linear))
    assert (first.out_features, second.out_features) == (256, 128)
    g = F.elu(second(F.elu(first(feats)))).amax(dim=1)
    f, _ = _mha(enc.attention, enc.query(torch.cat([enc.proprio_proj(proprio), g], dim=-1)), feats)
    _close(enc(hmap, proprio), torch.cat([f, g], dim=-1))


def test_attention_scales_scores_by_the_root_of_the_head_width():
    """One head, one feature pair: weights softmax(q.k / sqrt(D)) by hand, with identity projections."""
    from glad_rl.modules import OneQueryAttention

    att = OneQueryAttention(4, 1)
    with torch.no_grad():
        att.in_proj_weight.copy_(torch.eye(4).repeat(3, 1))
        att.in_proj_bias.zero_()
        att.out_proj.weight.copy_(torch.eye(4))
        att.out_proj.bias.zero_()
    query = torch.tensor([[1.0, 2.0, 0.0, 0.0]])
    feats = torch.tensor([[[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]]])
    out, weights = att(query, feats)
    # scores 1 / 2 and 2 / 2 -> weights softmax(0.5, 1.0)
    a = math.exp(0.5) / (math.exp(0.5) + math.exp(1.0))
    torch.testing.assert_close(weights, torch.tensor([[a, 1 - a]]))
    torch.testing.assert_close(out, torch.tensor([[a, 1 - a, 0.0, 0.0]]))


def test_every_encoder_has_the_papers_hyperparameters():
    """The paper's "Network Hyperparameters": CNN 3 -> 16 (k5, s2, p2) -> 64 (k3, s1, p1), D = 64, 16 heads;
    GLAD K = 32, tau = 1; AME-GC's global MLP [256, 128]. The value tests above read whatever widths a module
    has, so the widths are pinned here."""
    glad, ame, ame_gc = GLADEncoder(P, MAP), AMEEncoder(P, MAP), AMEGCEncoder(P, MAP)
    cnn = FeatureCNN(MAP)  # its own defaults are the paper's too
    assert (cnn.conv1.out_channels, cnn.conv2.out_channels, cnn.stride, cnn.bn1.momentum) == (16, 64, 2, 0.1)
    assert "feature_xy" not in cnn.state_dict()  # derived from the geometry, not saved
    for enc in (glad, ame, ame_gc):
        for conv, want in ((enc.cnn.conv1, (3, 16, (5, 5), (2, 2), (2, 2))),
                           (enc.cnn.conv2, (16, 64, (3, 3), (1, 1), (1, 1)))):
            assert (conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride, conv.padding) == want
        assert (enc.cnn.bn1.momentum, enc.cnn.bn2.momentum) == (0.1, 0.1)
        assert (enc.attention.embed_dim, enc.attention.num_heads) == (64, 16)
        assert enc.proprio_proj.in_features == P and enc.proprio_proj.out_features == 64
    assert (glad.k, glad.tau, glad.query.in_features, glad.output_dim) == (32, 1.0, 128, 128)
    assert (ame.query.in_features, ame.output_dim, ame.position_proj) == (64, 64, None)
    assert (ame_gc.query.in_features, ame_gc.output_dim) == (64 + 128, 64 + 128)
    original = AMEEncoder(P, MAP, stride=1, convolve_coordinates=False)
    assert (original.cnn.conv1.in_channels, original.cnn.conv1.stride) == (1, (1, 1))
    assert (original.position_proj.in_features, original.position_proj.out_features) == (64 + 3, 64)
    for enc in (glad, GLADEncoder(P, MAP, local_branch=False)):
        assert enc.global_logit.out_features == 1  # u_i is one logit per feature
    assert glad.saliency.out_features == 1


def test_the_default_gumbel_seed_is_zero_and_a_proprio_dim_of_one_is_allowed():
    drawn = GLADEncoder(1, MAP).draw_gumbel(torch.Size([2]), torch.device("cpu"))
    torch.testing.assert_close(drawn, sample_gumbel((2, 187), torch.Generator().manual_seed(0),
                                                    torch.device("cpu")), atol=0, rtol=0)
    for bad in (0, -3):
        with pytest.raises(ValueError, match=f"^proprio_dim must be >= 1, got {bad}$"):
            GLADEncoder(bad, MAP)


def test_a_twin_for_another_proprio_size_shares_the_terrain_modules_in_their_dtype():
    torch.manual_seed(0)
    enc = GLADEncoder(P, MAP, k=8).double()
    twin = enc.with_proprio_dim(7, gumbel=True)
    assert twin.uses_gumbel is True and enc.with_proprio_dim(7, gumbel=False).uses_gumbel is False
    assert twin.proprio_proj.weight.dtype == torch.float64 and twin.proprio_proj.in_features == 7
    assert twin.cnn is enc.cnn and twin.attention is enc.attention and twin.query is enc.query
    assert twin.proprio_proj is not enc.proprio_proj and enc.proprio_proj.in_features == P


def test_float16_autocast_is_float16_not_the_devices_default():
    """Under ``set_autocast(float16)`` the encoder computes in float16: its output is the float16 pass,
    not the bfloat16 one CPU autocast defaults to."""
    from glad_rl.modules import set_autocast

    torch.manual_seed(0)
    enc = _randomise(AMEEncoder(P, MAP)).eval()
    hmap, proprio = _inputs()
    with torch.autocast("cpu", dtype=torch.float16):
        want = enc(hmap, proprio)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        bf16 = enc(hmap, proprio)
    set_autocast(enc, torch.float16)
    got = enc(hmap, proprio)
    torch.testing.assert_close(got, want, atol=0, rtol=0)
    assert not torch.equal(got, bf16)


def test_heads_must_divide_the_width():
    from glad_rl.modules import OneQueryAttention

    with pytest.raises(ValueError, match="^embed_dim=64 must be divisible by num_heads=5$"):
        OneQueryAttention(64, 5)


def test_bad_cnn_settings_are_refused_naming_the_value():
    with pytest.raises(ValueError, match=r"^in_channels must be 1 \(heights\) or 3 \(xyz\), got 2$"):
        FeatureCNN(MAP, in_channels=2)
    with pytest.raises(ValueError, match="^stride must be >= 1, got 0$"):
        FeatureCNN(MAP, stride=0)
    assert FeatureCNN(MAP, stride=1).num_features == 33 * 21
    assert FeatureCNN(MAP, in_channels=1).conv1.in_channels == 1


def test_feature_positions_follow_the_stride():
    """Stride 3 over a 33 x 21 map: 11 x 7 features on scan points (3a, 3b), x forward from -0.6 m (centre
    0.2 m ahead, 33 points at 0.05 m) and y from -0.4 m (centre 0.1 m to the left)."""
    from glad_rl.modules import MapGeometry

    cnn = FeatureCNN(MapGeometry((33, 21), 0.05, (0.2, 0.1)), stride=3)  # a scan centred 0.1 m to the left
    assert cnn.grid_shape == (11, 7) and cnn.num_features == 77
    xs, ys = -0.6 + 0.15 * torch.arange(11), -0.4 + 0.15 * torch.arange(7)
    want = torch.stack(torch.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)
    torch.testing.assert_close(cnn.feature_xy, want)
    hmap, _ = _inputs()
    torch.testing.assert_close(cnn.cell_points(hmap), hmap[:, ::3, ::3].reshape(2, 77, 3))


def test_ame_gc_passes_ames_arguments_on_and_its_global_width_is_the_last_layers():
    enc = AMEGCEncoder(P, MAP, 32, 4, global_hidden=(16, 8, 4))  # embed_dim 32, 4 heads, positionally
    assert (enc.embed_dim, enc.attention.num_heads, enc.output_dim, enc.query.in_features) == (32, 4, 36, 36)
    assert AMEGCEncoder(P, MAP, stride=1, convolve_coordinates=False).num_features == 33 * 21  # by keyword
    out = enc.eval()(*_inputs())
    assert out.shape == (2, 36)


@pytest.mark.parametrize("name", ["glad", "ame"])
def test_the_attention_internals_come_back_as_float32_under_bf16(name):
    from glad_rl.modules import make_encoder, set_autocast

    enc = make_encoder(name, P, MAP).eval()
    set_autocast(enc, torch.bfloat16)
    _, att = enc(*_inputs(), return_attention=True)
    assert att["local_weights"].dtype == torch.float32 and att["local_indices"].dtype == torch.int64
    if name == "glad":
        assert att["global_weights"].dtype == torch.float32
        emb, noise = enc.train().encode(*_inputs())  # the tensordict entry point computes in bf16 too
        assert emb.dtype == torch.float32
        torch.testing.assert_close(emb, enc(*_inputs(), gumbel_noise=noise), atol=0, rtol=0)
