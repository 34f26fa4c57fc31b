import pytest
import torch

from glad_rl.modules import fill_map_holes, inject_map_holes


def _map(batch=(2,), rows=33, cols=21, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.linspace(-0.8, 0.8, rows)[:, None].expand(rows, cols)
    y = torch.linspace(-0.5, 0.5, cols)[None, :].expand(rows, cols)
    z = -0.75 + 0.1 * torch.rand(*batch, rows, cols, generator=g)
    return torch.stack([x.expand_as(z), y.expand_as(z), z], -1)


def test_valid_cells_untouched_and_every_hole_filled_from_valid_range():
    m = _map(batch=(3, 2))
    g = torch.Generator().manual_seed(1)
    holed, valid = inject_map_holes(m, 0.4, g)
    assert holed[..., 2].isnan().any() and (~valid).any()
    filled = fill_map_holes(holed, valid)
    assert filled.shape == m.shape
    assert torch.equal(filled[valid], m[valid])  # bit for bit
    assert torch.equal(filled[..., :2], m[..., :2])  # xy (grid positions) kept
    assert torch.isfinite(filled).all()
    z, zf = m[..., 2], filled[..., 2]
    for idx in torch.cartesian_prod(torch.arange(3), torch.arange(2)):
        i, j = idx.tolist()
        vals = z[i, j][valid[i, j]]
        holes = zf[i, j][~valid[i, j]]
        assert (holes >= vals.min() - 1e-6).all() and (holes <= vals.max() + 1e-6).all()


def test_isolated_hole_gets_mean_of_its_valid_neighbours():
    m = _map(batch=(1,), rows=5, cols=4)
    valid = torch.ones(1, 5, 4, dtype=torch.bool)
    valid[0, 2, 1] = False
    valid[0, 0, 0] = False  # corner: 3 neighbours, one of which (0,1) etc. are valid
    holed = m.clone()
    holed[~valid] = float("nan")
    with pytest.raises(ValueError, match="finite"):
        fill_map_holes(holed, valid)  # xy NaN at holes but only z is filled
    holed = m.clone()
    holed[..., 2][~valid] = float("nan")
    out = fill_map_holes(holed, valid)
    z = m[0, ..., 2]
    torch.testing.assert_close(out[0, 2, 1, 2], z[1:4, 0:3].sum().sub(z[2, 1]).div(8))
    torch.testing.assert_close(out[0, 0, 0, 2], (z[0, 1] + z[1, 0] + z[1, 1]) / 3)


def test_large_hole_fills_outside_in_and_single_valid_cell_floods():
    m = _map(batch=(1,), rows=9, cols=7)
    valid = torch.zeros(1, 9, 7, dtype=torch.bool)
    valid[0, 8, 6] = True  # one valid cell in a corner: the farthest hole is 8 passes away
    out = fill_map_holes(m, valid)
    torch.testing.assert_close(out[..., 2], m[0, 8, 6, 2].expand(1, 9, 7))
    # a block of holes on a flat step: holes next to the upper part take upper heights
    step = _map(batch=(1,), rows=9, cols=7)
    step[..., 2] = torch.where(torch.arange(9)[:, None] < 4, 0.0, 0.2).expand(1, 9, 7)
    valid = torch.ones(1, 9, 7, dtype=torch.bool)
    valid[0, 1:3, 1:6] = False
    out = fill_map_holes(step, valid, channels=(0, 1, 2))  # filling all channels works too
    torch.testing.assert_close(out[0, 1:3, 1:6, 2], torch.zeros(2, 5))


def test_channels_and_batch_shapes():
    m = _map(batch=(), rows=6, cols=5)
    valid = torch.ones(6, 5, dtype=torch.bool)
    valid[3, 3] = False
    assert fill_map_holes(m, valid).shape == (6, 5, 3)


def test_bad_input_raises():
    m = _map(batch=(2,), rows=6, cols=5)
    valid = torch.ones(2, 6, 5, dtype=torch.bool)
    with pytest.raises(ValueError, match="valid_mask must have shape"):
        fill_map_holes(m, valid[:, :5])
    with pytest.raises(ValueError, match="bool"):
        fill_map_holes(m, valid.float())
    with pytest.raises(ValueError, match="channels"):
        fill_map_holes(m, valid, channels=(3,))
    empty = valid.clone()
    empty[1] = False
    with pytest.raises(ValueError, match=r"no valid cell"):
        fill_map_holes(m, empty)
    with pytest.raises(ValueError, match="fraction"):
        inject_map_holes(m, 1.0, torch.Generator())


def test_injection_is_seeded_and_keeps_a_valid_cell():
    m = _map(batch=(4,), rows=6, cols=5)
    a = inject_map_holes(m, 0.99, torch.Generator().manual_seed(3))[1]
    b = inject_map_holes(m, 0.99, torch.Generator().manual_seed(3))[1]
    c = inject_map_holes(m, 0.5, torch.Generator().manual_seed(4))[1]
    assert torch.equal(a, b)
    assert a.flatten(1).any(1).all()
    assert not torch.equal(c, inject_map_holes(m, 0.5, torch.Generator().manual_seed(5))[1])
    frac = 1 - inject_map_holes(_map(batch=(64,)), 0.3, torch.Generator().manual_seed(0))[1].float().mean()
    assert abs(frac.item() - 0.3) < 0.02
