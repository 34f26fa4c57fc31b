import math

import pytest
import torch

from glad_rl.eval.attention_metrics import METRIC_NAMES, attention_metrics, mean_std


def _grid_xy(n: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(0)
    return torch.rand(n, 2, generator=g) * 2 - 1


@pytest.mark.parametrize("n", [1, 4, 32, 187])
def test_uniform_weights_give_log_n_entropy(n):
    w = torch.full((3, n), 1.0 / n)
    xy = _grid_xy(n).expand(3, -1, -1)
    m = attention_metrics(w, xy, torch.zeros(3, 2))
    torch.testing.assert_close(m["H"], torch.full((3,), math.log(n)), atol=1e-5, rtol=0)
    torch.testing.assert_close(m["N_eq"], torch.full((3,), float(n)), atol=1e-3 * n, rtol=0)
    torch.testing.assert_close(m["A_peak"], torch.full((3,), 1.0 / n))


def test_one_hot_on_foothold_is_perfectly_aligned():
    n = 187
    xy = _grid_xy(n)
    idx = torch.tensor([0, 50, 186])
    w = torch.nn.functional.one_hot(idx, n).float()
    m = attention_metrics(w, xy.expand(3, -1, -1), xy[idx])
    for key in ("D_attn", "D_peak", "H"):
        torch.testing.assert_close(m[key], torch.zeros(3))  # 0 log 0 = 0: no NaN from zero weights
    torch.testing.assert_close(m["A_peak"], torch.ones(3))
    torch.testing.assert_close(m["N_eq"], torch.ones(3))


def test_hand_computed_two_point_case():
    xy = torch.tensor([[[0.0, 0.0], [0.3, 0.4]]])  # second point 0.5 m from the first
    w = torch.tensor([[0.25, 0.75]])
    m = attention_metrics(w, xy, torch.tensor([[0.0, 0.0]]))
    torch.testing.assert_close(m["D_attn"], torch.tensor([0.375]))
    torch.testing.assert_close(m["D_peak"], torch.tensor([0.5]))
    torch.testing.assert_close(m["A_peak"], torch.tensor([0.75]))
    h = -(0.25 * math.log(0.25) + 0.75 * math.log(0.75))
    torch.testing.assert_close(m["H"], torch.tensor([h]))


def test_batched_equals_per_sample_loop_and_shared_xy_broadcasts():
    g = torch.Generator().manual_seed(1)
    b, n = 17, 32
    w = torch.softmax(3 * torch.randn(b, n, generator=g), -1)
    xy = torch.randn(b, n, 2, generator=g)
    foot = torch.randn(b, 2, generator=g)
    batched = attention_metrics(w, xy, foot)
    assert set(batched) == set(METRIC_NAMES)
    for i in range(b):
        single = attention_metrics(w[i:i + 1], xy[i:i + 1], foot[i:i + 1])
        for key in METRIC_NAMES:
            assert batched[key].shape == (b,)
            torch.testing.assert_close(batched[key][i:i + 1], single[key])
    shared = attention_metrics(w, xy[0], foot)
    expanded = attention_metrics(w, xy[0].expand(b, -1, -1), foot)
    for key in METRIC_NAMES:
        torch.testing.assert_close(shared[key], expanded[key])


def test_bad_input_raises():
    w = torch.full((2, 4), 0.25)
    xy = torch.zeros(2, 4, 2)
    foot = torch.zeros(2, 2)
    with pytest.raises(ValueError, match="weights must be"):
        attention_metrics(w[0], xy, foot)
    with pytest.raises(ValueError, match="feature_xy"):
        attention_metrics(w, torch.zeros(2, 5, 2), foot)
    with pytest.raises(ValueError, match="foothold_xy"):
        attention_metrics(w, xy, torch.zeros(3, 2))
    with pytest.raises(ValueError, match="sum to 1"):
        attention_metrics(w * 2, xy, foot)
    with pytest.raises(ValueError, match="non-negative"):
        attention_metrics(torch.tensor([[1.5, -0.5, 0.0, 0.0]] * 2), xy, foot)


def test_mean_std():
    stats = mean_std({"H": torch.tensor([1.0, 3.0]), "N_eq": torch.tensor([])})
    assert stats["H"] == (2.0, 1.0)
    assert all(math.isnan(v) for v in stats["N_eq"])
