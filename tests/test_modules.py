"""Terrain encoders: shapes, attention invariants, Gumbel top-K, BatchNorm policy, input errors (their values
against a hand-built pass: test_encoder_values.py)."""

import pytest
import torch
from torch import nn

from glad_rl.envs.config import MapConfig
from glad_rl.modules import (
    ENCODERS,
    AMEEncoder,
    AMEGCEncoder,
    FeatureCNN,
    GLADEncoder,
    MapGeometry,
    OneQueryAttention,
    make_encoder,
    replay_gumbel_noise,
    straight_through_topk,
)

P = 96
MAP = MapConfig()  # the G1 env's map, the one owner of the paper's 33 x 21 at 0.05 m
OUTPUT_DIMS = {"glad": 128, "ame": 64, "ame_gc": 192, "glad_no_global": 64, "glad_no_local": 64}


def _inputs(batch=(3,), seed=0):
    gen = torch.Generator().manual_seed(seed)
    return torch.randn(*batch, 33, 21, 3, generator=gen), torch.randn(*batch, P, generator=gen)


def _encoder(name, **kw):
    torch.manual_seed(0)
    return make_encoder(name, P, MAP, **kw)


@pytest.mark.parametrize("name", sorted(ENCODERS))
@pytest.mark.parametrize("train", [True, False])
def test_shapes_every_encoder_both_modes(name, train):
    enc = _encoder(name).train(train)
    hmap, proprio = _inputs(batch=(2, 3))
    out, att = enc(hmap, proprio, return_attention=True)
    assert out.shape == (2, 3, OUTPUT_DIMS[name]) == (2, 3, enc.output_dim)
    assert torch.isfinite(out).all()
    n = enc.num_features
    if "global_weights" in att:
        assert att["global_weights"].shape == (2, 3, n)
    assert ("global_weights" in att) == (name in ("glad", "glad_no_local"))
    if name == "glad_no_local":
        assert "local_indices" not in att
    else:
        m = enc.k if name.startswith("glad") else n
        assert att["local_indices"].shape == att["local_weights"].shape == (2, 3, m)
        assert att["local_indices"].dtype == torch.int64
        torch.testing.assert_close(att["local_weights"].sum(-1), torch.ones(2, 3))
    assert enc(hmap, proprio).shape == out.shape


def test_feature_counts_follow_the_paper():
    assert GLADEncoder(P, MAP).num_features == 187  # 17 x 11
    assert AMEEncoder(P, MAP).num_features == 187  # the paper's shared strided CNN
    assert AMEEncoder(P, MAP, stride=1, convolve_coordinates=False).num_features == 33 * 21  # original AME


def test_global_weights_sum_to_one_and_context_in_convex_hull():
    enc = _encoder("glad").eval()
    hmap, proprio = _inputs(batch=(4,))
    out, att = enc(hmap, proprio, return_attention=True)
    beta = att["global_weights"]
    assert (beta >= 0).all()
    torch.testing.assert_close(beta.sum(-1), torch.ones(4))
    feats = enc.cnn(hmap)
    context = out[:, :64]
    torch.testing.assert_close(context, torch.einsum("bn,bnd->bd", beta, feats))
    assert (context <= feats.amax(1) + 1e-6).all() and (context >= feats.amin(1) - 1e-6).all()


@pytest.mark.parametrize("name", sorted(ENCODERS))
def test_eval_mode_is_deterministic(name):
    enc = _encoder(name).eval()
    hmap, proprio = _inputs()
    a, att_a = enc(hmap, proprio, return_attention=True)
    b, att_b = enc(hmap, proprio, return_attention=True)
    assert torch.equal(a, b)
    for key in att_a:
        assert torch.equal(att_a[key], att_b[key])


def test_eval_topk_is_hard_topk_of_saliency():
    enc = _encoder("glad").eval()
    hmap, proprio = _inputs()
    _, att = enc(hmap, proprio, return_attention=True)
    scores = enc.saliency(enc.cnn(hmap)).squeeze(-1)
    expected = scores.topk(enc.k, dim=-1).indices
    assert torch.equal(att["local_indices"].sort(-1).values, expected.sort(-1).values)


def test_k_equal_n_attends_over_every_feature():
    enc = _encoder("glad", k=187).eval()
    hmap, proprio = _inputs()
    _, att = enc(hmap, proprio, return_attention=True)
    for row in att["local_indices"]:
        assert torch.equal(row.sort().values, torch.arange(187))
    assert (att["local_weights"] > 0).all()


def test_train_mode_selection_varies_with_gumbel_noise():
    enc = _encoder("glad").train()
    hmap, proprio = _inputs(batch=(4,))
    _, first = enc(hmap, proprio, return_attention=True)
    _, second = enc(hmap, proprio, return_attention=True)
    assert not torch.equal(first["local_indices"].sort(-1).values, second["local_indices"].sort(-1).values)


def test_given_gumbel_noise_reproduces_the_selection_and_output():
    enc = _encoder("glad").train()
    hmap, proprio = _inputs(batch=(4,))
    noise = enc.draw_gumbel(torch.Size([4]), torch.device("cpu"))
    a, att_a = enc(hmap, proprio, return_attention=True, gumbel_noise=noise)
    b, att_b = enc(hmap, proprio, return_attention=True, gumbel_noise=noise)
    assert torch.equal(a, b) and torch.equal(att_a["local_indices"], att_b["local_indices"])
    _, fresh = enc.encode(hmap, proprio, noise)
    assert not torch.equal(fresh, noise)  # the TensorDict entry point replays only on request
    with replay_gumbel_noise(enc):
        emb, used = enc.encode(hmap, proprio, noise)
    assert torch.equal(used, noise) and torch.equal(emb, a)
    with pytest.raises(ValueError, match=r"gumbel_noise.*\(4, 186\)"):
        enc(hmap, proprio, gumbel_noise=noise[:, 1:])
    with replay_gumbel_noise(enc):
        emb_eval, used_eval = enc.eval().encode(hmap, proprio, noise)
    assert torch.equal(used_eval, torch.zeros(4, 187))  # eval: hard top-K, the stored noise is ignored
    assert torch.equal(emb_eval, enc(hmap, proprio))


def test_gumbel_generator_is_seeded():
    a, b = GLADEncoder(P, MAP, seed=3), GLADEncoder(P, MAP, seed=3)
    shape, cpu = torch.Size([2]), torch.device("cpu")
    assert torch.equal(a.draw_gumbel(shape, cpu), b.draw_gumbel(shape, cpu))
    assert not torch.equal(a.draw_gumbel(shape, cpu), GLADEncoder(P, MAP, seed=4).draw_gumbel(shape, cpu))


def test_gumbel_generator_state_travels_with_the_state_dict():
    enc = GLADEncoder(P, MAP, seed=1)
    shape, cpu = torch.Size([2]), torch.device("cpu")
    enc.draw_gumbel(shape, cpu)
    state = enc.state_dict()
    expected = enc.draw_gumbel(shape, cpu)
    resumed = GLADEncoder(P, MAP, seed=99)
    resumed.load_state_dict(state)
    assert torch.equal(resumed.draw_gumbel(shape, cpu), expected)


def test_state_dict_of_a_cuda_run_loads_without_cuda(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)  # simulated: runs on GPU machines too
    enc = GLADEncoder(P, MAP, seed=1)
    enc.draw_gumbel(torch.Size([2]), torch.device("cpu"))
    state = enc.state_dict()
    extra = next(k for k in state if k.endswith("_extra_state"))
    cpu_state = state[extra]["cpu"]
    state[extra] = {"cuda:0": cpu_state.clone(), "cpu": cpu_state}  # as a GPU run's checkpoint holds
    resumed = GLADEncoder(P, MAP, seed=99)
    resumed.load_state_dict(state)
    shape, cpu = torch.Size([2]), torch.device("cpu")
    assert torch.equal(resumed.draw_gumbel(shape, cpu), enc.draw_gumbel(shape, cpu))


def test_changing_k_at_inference():
    enc = _encoder("glad").eval()
    hmap, proprio = _inputs()
    scores = enc.saliency(enc.cnn(hmap)).squeeze(-1)
    outs = {}
    for k in (1, 16, 64, 187):
        enc.k = k
        out, att = enc(hmap, proprio, return_attention=True)
        assert out.shape == (3, 128) and enc.top_k == k
        assert torch.equal(att["local_indices"], scores.topk(k, dim=-1).indices)  # the k most salient
        outs[k] = out
    torch.testing.assert_close(outs[1][:, :64], outs[187][:, :64])  # K leaves the global context alone
    assert not torch.allclose(outs[1][:, 64:], outs[16][:, 64:])


def test_top_k_is_set_only_where_features_are_selected():
    tops = {name: _encoder(name).top_k for name in ENCODERS}
    assert tops == {"ame": None, "ame_gc": None, "glad": 32, "glad_no_global": 32, "glad_no_local": None}


@pytest.mark.parametrize("k", [0, -1, 188])
def test_bad_k_raises_naming_k_and_n(k):
    with pytest.raises(ValueError, match=f"K={k}.*N=187"):
        GLADEncoder(P, MAP, k=k)
    enc = GLADEncoder(P, MAP)
    with pytest.raises(ValueError, match=f"K={k}.*N=187"):
        enc.k = k


@pytest.mark.parametrize("name", sorted(ENCODERS))
def test_bad_map_shape_raises_naming_shape(name):
    enc = _encoder(name)
    with pytest.raises(ValueError, match=r"\(2, 32, 21, 3\)"):
        enc(torch.zeros(2, 32, 21, 3), torch.zeros(2, P))
    with pytest.raises(ValueError, match=r"\(2, 33, 21, 2\)"):
        enc(torch.zeros(2, 33, 21, 2), torch.zeros(2, P))


def test_bad_proprio_shape_raises():
    with pytest.raises(ValueError, match=r"\(2, 95\)"):
        GLADEncoder(P, MAP)(torch.zeros(2, 33, 21, 3), torch.zeros(2, 95))


def test_unknown_encoder_lists_valid_names():
    with pytest.raises(ValueError, match="ame_gc.*glad_no_global"):
        make_encoder("transformer", P, MAP)


def test_ablations_drop_their_branch():
    no_global = GLADEncoder(P, MAP, global_branch=False)
    no_local = GLADEncoder(P, MAP, local_branch=False)
    assert no_global.global_logit is None and no_global.uses_gumbel
    assert (
        no_local.saliency is None
        and not hasattr(no_local, "attention")
        and no_local.proprio_proj is None
        and not no_local.uses_gumbel
    )
    hmap, proprio = _inputs()
    out, att = no_local.eval()(hmap, proprio, return_attention=True)
    torch.testing.assert_close(out, torch.einsum("bn,bnd->bd", att["global_weights"], no_local.cnn(hmap)))
    with pytest.raises(ValueError, match="^GLADEncoder needs at least one of global_branch / local_branch$"):
        GLADEncoder(P, MAP, global_branch=False, local_branch=False)


def test_one_query_attention_matches_nn_multihead_attention():
    torch.manual_seed(0)
    ref = nn.MultiheadAttention(64, 16, batch_first=True)
    nn.init.normal_(ref.in_proj_bias)  # non-zero biases exercise the folded key/value bias terms
    ours = OneQueryAttention(64, 16)
    ours.load_state_dict(ref.state_dict())
    query, feats = torch.randn(5, 64), torch.randn(5, 40, 64)
    expected, expected_w = ref(query.unsqueeze(1), feats, feats, need_weights=True)
    out, weights = ours(query, feats)
    torch.testing.assert_close(out, expected.squeeze(1), atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(weights, expected_w.squeeze(1), atol=1e-6, rtol=1e-4)


def test_feature_cnn_grid_alignment_and_positions():
    cnn = FeatureCNN(MAP)
    assert cnn.grid_shape == (17, 11) and cnn.feature_xy.shape == (187, 2)
    torch.testing.assert_close(cnn.feature_xy[0], torch.tensor([-0.6, -0.5]))
    torch.testing.assert_close(cnn.feature_xy[-1], torch.tensor([1.0, 0.5]))
    xs = torch.linspace(-0.6, 1.0, 33)
    ys = torch.linspace(-0.5, 0.5, 21)
    grid = torch.stack([*torch.meshgrid(xs, ys, indexing="ij"), torch.zeros(33, 21)], dim=-1)
    torch.testing.assert_close(cnn.cell_points(grid[None])[0, :, :2], cnn.feature_xy)


@pytest.mark.parametrize("map_cfg", [MapConfig(), MapConfig(length_points=17, width_points=11, resolution=0.1,
                                                                x_offset=0.4)])
def test_feature_xy_matches_the_env_map_grid(map_cfg):
    """The encoder reads the env's MapConfig itself: a changed map changes the features' positions."""
    from glad_rl.envs.elevation_map import ElevationMap

    grid = ElevationMap(map_cfg, terrain=None, device=torch.device("cpu")).grid_xy_b
    cnn = FeatureCNN(map_cfg)
    assert cnn.map_geometry == MapGeometry((map_cfg.length_points, map_cfg.width_points), map_cfg.resolution,
                                           (map_cfg.x_offset, 0.0))
    torch.testing.assert_close(cnn.feature_xy, grid[::2, ::2].reshape(-1, 2))


def test_an_encoder_built_by_hand_for_another_scan():
    """A GLAD encoder for a scan that is not the env's: 17 x 11 points at 0.1 m, 0.4 m ahead."""
    enc = GLADEncoder(3, MapGeometry((17, 11), 0.1, (0.4, 0.0)), k=16).eval()
    assert enc.num_features == 9 * 6 and enc.map_geometry.shape == (17, 11)
    out = enc(torch.randn(2, 17, 11, 3), torch.randn(2, 3))
    assert out.shape == (2, 128)
    with pytest.raises(ValueError, match=r"17, 11, 3\).*MapGeometry\(shape=\(17, 11\).*got \(2, 33, 21, 3\)"):
        enc(torch.randn(2, 33, 21, 3), torch.randn(2, 3))


def test_the_map_geometry_has_no_default_and_bad_ones_name_the_value():
    for build in (FeatureCNN, lambda: GLADEncoder(P), lambda: make_encoder("ame", P)):
        with pytest.raises(TypeError, match="map_geometry"):
            build()
    with pytest.raises(TypeError, match="got 33"):
        GLADEncoder(P, 33)
    for bad, match in [({"shape": (33,)}, r"\(33,\)"), ({"shape": (0, 21)}, r"\(0, 21\)"),
                       ({"resolution": -0.05}, "-0.05"), ({"center_xy": (float("nan"), 0.0)}, "nan")]:
        with pytest.raises(ValueError, match=match):
            MapGeometry(**{"shape": (33, 21), "resolution": 0.05, "center_xy": (0.2, 0.0), **bad})


def test_feature_cnn_is_spatially_aligned():
    cnn = FeatureCNN(MAP).eval()
    base = torch.randn(1, 33, 21, 3, generator=torch.Generator().manual_seed(1))
    bumped = base.clone()
    a, b = 8, 5
    bumped[0, 2 * a, 2 * b, 2] += 1.0  # a bump on the scan point under feature (a, b)
    change = (cnn(bumped) - cnn(base)).abs().sum(-1).reshape(17, 11)
    rows, cols = torch.nonzero(change > 0, as_tuple=True)
    assert change[a, b] > 0
    # receptive field: conv1 (k5, s2) reaches +-1 cell, conv2 (k3) one more
    assert (rows - a).abs().max() <= 2 and (cols - b).abs().max() <= 2


def test_batchnorm_uses_running_stats_in_train_mode_until_updated():
    cnn = FeatureCNN(MAP).train()
    hmap = torch.randn(6, 33, 21, 3, generator=torch.Generator().manual_seed(2)) + 2.0
    full = cnn(hmap)
    torch.testing.assert_close(cnn(hmap[:2]), full[:2])  # no batch statistics: rows are independent
    assert cnn.training and not cnn.bn1.training and not cnn.bn2.training
    before = cnn.bn1.running_mean.clone()
    cnn.update_running_stats(hmap)
    assert not torch.equal(before, cnn.bn1.running_mean)
    assert not cnn.bn1.training and not cnn.bn2.training
    assert not torch.allclose(cnn(hmap), full)


def test_ame_gc_global_feature_is_max_pooled_mlp():
    enc = AMEGCEncoder(P, MAP).eval()
    hmap, proprio = _inputs()
    out = enc(hmap, proprio)
    feats, _ = enc._local_features(hmap, proprio)
    torch.testing.assert_close(out[:, 64:], enc.global_mlp(feats).amax(1))


def test_straight_through_weights_are_exactly_one_with_softmax_gradient():
    gen = torch.Generator().manual_seed(4)
    scores = torch.randn(3, 187, generator=gen, requires_grad=True)
    noise = torch.randn(3, 187, generator=gen)
    indices, weights = straight_through_topk(scores, 32, noise)
    assert torch.equal(weights, torch.ones(3, 32))
    weights.sum().backward()
    # d/ds_i sum_{j kept} p_j = p_i (1[i kept] - P_kept) with p = softmax(s + g)
    p = torch.softmax(scores.detach() + noise, -1)
    kept = torch.zeros(3, 187).scatter_(-1, indices, 1.0)
    expected = p * (kept - (p * kept).sum(-1, keepdim=True))
    torch.testing.assert_close(scores.grad, expected, atol=1e-7, rtol=1e-5)
    with torch.no_grad():
        same, none = straight_through_topk(scores, 32, noise)
    assert torch.equal(same, indices) and none is None


@pytest.mark.parametrize("name", sorted(ENCODERS))
def test_bf16_autocast_runs_and_stays_close_to_fp32(name):
    enc = _encoder(name).eval()
    hmap, proprio = _inputs(batch=(8,))
    ref = enc(hmap, proprio)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = enc(hmap, proprio)
        enc.train()
        enc(hmap, proprio).float().square().sum().backward()
    assert out.dtype == torch.float32 and out.shape == ref.shape  # consumers get float32
    torch.testing.assert_close(out, ref, atol=0.05, rtol=0.05)
    assert not torch.equal(out, ref)  # it did compute in bf16
    assert all(p.grad is None or torch.isfinite(p.grad).all() for p in enc.parameters())


@pytest.mark.parametrize("name", sorted(ENCODERS))
def test_set_autocast_computes_the_encoder_in_bf16_and_returns_float32(name):
    from glad_rl.modules import set_autocast

    enc = _encoder(name).eval()
    hmap, proprio = _inputs(batch=(8,))
    ref = enc(hmap, proprio)
    set_autocast(enc, torch.bfloat16)
    out = enc(hmap, proprio)
    assert out.dtype == torch.float32 and not torch.equal(out, ref)
    torch.testing.assert_close(out, ref, atol=0.05, rtol=0.05)
    set_autocast(enc, None)
    assert torch.equal(enc(hmap, proprio), ref)
    with pytest.raises(ValueError, match="autocast dtype"):
        set_autocast(enc, torch.int8)
