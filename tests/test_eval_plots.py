from pathlib import Path

import numpy as np
import pytest
import torch

from glad_rl.envs.config import MapConfig
from glad_rl.eval.plots import AttentionPanel, panel_from_attention, plot_attention
from glad_rl.modules import GLADEncoder


def test_plot_attention_from_a_fresh_encoder(tmp_path):
    enc = GLADEncoder(96, MapConfig()).eval()
    g = torch.Generator().manual_seed(0)
    xs = torch.linspace(-0.8, 0.8, 33)[:, None].expand(33, 21)
    ys = torch.linspace(-0.5, 0.5, 21)[None, :].expand(33, 21)
    z = torch.where(xs > 0.3, -0.6, -0.75)  # a step up ahead of the robot
    height_map = torch.stack([xs, ys, z], -1)[None]
    _, att = enc(height_map, torch.randn(1, 96, generator=g), return_attention=True)
    cell_xy = enc.cnn.cell_points(height_map)[0, :, :2]
    panels = [panel_from_attention("step", height_map[0], cell_xy, {k: v[0] for k, v in att.items()},
                                   torch.tensor([[0.1, 0.12], [-0.05, -0.12]])),
              AttentionPanel("global only", height_map[0].numpy(), cell_xy.numpy(),
                             global_weights=np.full(187, 1 / 187))]
    path = plot_attention(panels, tmp_path / "fig" / "attention.png", columns=2)
    assert path.is_file() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="no attention panels"):
        plot_attention([], tmp_path / "x.png")


@pytest.mark.parametrize("n_panels", [1, 2, 4])
def test_the_legend_fits_the_picture_below_the_panels(n_panels):
    """A single panel is narrower than the four legend entries in one row: the legend wraps instead of
    being clipped at the picture's edges, and sits below every panel."""
    import matplotlib.pyplot as plt

    from glad_rl.eval.plots import attention_figure

    xs = torch.linspace(-0.6, 1.0, 33)[:, None].expand(33, 21)
    ys = torch.linspace(-0.5, 0.5, 21)[None, :].expand(33, 21)
    map_b = torch.stack([xs, ys, torch.zeros(33, 21)], -1).numpy()
    panel = AttentionPanel("flat ground", map_b, map_b[::2, ::2, :2].reshape(-1, 2),
                           global_weights=np.full(187, 1 / 187), local_indices=np.arange(32),
                           local_weights=np.full(32, 1 / 32), feet_xy=np.array([[0.1, 0.12], [-0.05, -0.12]]))
    fig = attention_figure([panel] * n_panels)
    try:
        renderer = fig.canvas.get_renderer()
        (legend,) = fig.legends
        box = legend.get_window_extent(renderer)
        assert [t.get_text() for t in legend.get_texts()] == ["base", "global", "local", "feet"]
        assert box.x0 >= 0 and box.x1 <= fig.bbox.width and box.y0 >= 0
        assert all(box.y1 <= ax.get_window_extent(renderer).y0 for ax in fig.axes if ax.get_visible()
                   and ax.axison)
    finally:
        plt.close(fig)


@pytest.mark.slow
def test_plot_attention_recipe_smoke(tmp_path):
    import recipes.plot_attention as recipe

    out = tmp_path / "pictures" / "fig.png"
    path = recipe.main(["--encoder", "glad", "--terrains", "flat,b", "--steps", "2", "--stage", "1",
                        "--out", str(out)])
    assert path == str(out) and out.is_file() and out.stat().st_size > 10_000  # the file, not a directory
    with pytest.raises(SystemExit):
        recipe.parse_args(["--encoder", "glad", "--terrains", "moon"])
    for not_a_file in (str(tmp_path / "attention"), str(tmp_path)):  # no picture suffix / a directory
        with pytest.raises(SystemExit):
            recipe.parse_args(["--encoder", "glad", "--out", not_a_file])


def test_plot_attention_runs_a_checkpoint_in_the_env_it_was_trained_in(tmp_path, monkeypatch):
    """The shipped walker (the walk preset) is pictured in the walk preset's env, at --stage."""
    import glad_rl.envs as envs
    import recipes.plot_attention as recipe

    seen = []
    make_env = envs.make_env

    def spy(**kwargs):
        seen.append(kwargs.get("config"))
        return make_env(**kwargs)

    monkeypatch.setattr(envs, "make_env", spy)
    out = tmp_path / "walker.png"
    shipped = Path(__file__).resolve().parents[1] / "checkpoints" / "glad_s1_flat.pt"
    recipe.main(["--checkpoint", str(shipped), "--terrains", "flat", "--steps", "2",
                 "--stage", "2", "--out", str(out)])
    assert out.is_file() and len(seen) == 1
    assert seen[0].preset == "walk" and seen[0].stage == 2


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_render_recipe_writes_a_video_of_its_frames(tmp_path, suffix):
    import imageio.v3 as iio
    import matplotlib.image

    from glad_rl.commands import render as recipe

    frames = []
    for i in range(6):
        img = np.zeros((48, 64, 3), dtype=np.uint8)
        img[:, i * 10:(i + 1) * 10] = 255  # a bar moving right
        frames.append(tmp_path / f"frame_{i:05d}.png")
        matplotlib.image.imsave(frames[-1], img)
    video = tmp_path / f"walk{suffix}"
    recipe.write_video(frames, video, fps=10.0)
    back = iio.imread(video)
    assert back.shape[0] == 6 and back.shape[1:3] == (48, 64)
    assert back[3, :, 35].mean() > 200 and back[3, :, 5].mean() < 50  # frame 3 shows the bar at x 30-40
    with pytest.raises(ValueError, match=".mp4 or .gif"):
        recipe.write_video(frames, tmp_path / "walk.avi", fps=10.0)
