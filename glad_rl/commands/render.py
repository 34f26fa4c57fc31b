"""Render a trained policy (walking, or standing at ``--command 0``): PNG frames, a frame strip, a video.

    python recipes/render_policy.py --checkpoint checkpoints/g1_stand_cpu.pt --command 0 --steps 250 \\
        --every 5 --width 320 --height 240 --out runs/render_stand --video stand.gif
    python recipes/render_policy.py --checkpoint runs/glad_s1/checkpoints/last.pt --terrain flat \\
        --command 1.0 --steps 150 --out runs/glad_s1_render --video walk.mp4

Runs one robot on the CPU backend with the policy's mean action (deterministic), in the env config the
checkpoint holds, and writes ``frame_XXXXX.png`` and ``strip.png`` (``--strip`` frames side by side) to
``--out``; ``--video NAME`` also writes the frames as the video ``--out``/NAME at the rollout's real speed
(``.mp4`` through imageio's ffmpeg wheel, ``.gif`` through Pillow; ``pip install -e ".[render]"``).
``--command VX`` holds a fixed forward command of VX m/s (no heading controller); without it the
training commands are sampled. --out is this command's own folder: new, empty, or an earlier render,
which is refused unless ``--force`` (then only the files that render wrote are replaced); a render that
fails leaves nothing. The offscreen OpenGL is the ``MUJOCO_GL`` set, else the first of EGL and OSMesa
that renders on this machine (no GPU needed).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from glad_rl.cli import DefaultsHelpFormatter, OneLineErrorParser, fail, importable, one_line_errors
from glad_rl.outputs import OwnedFolder

PROG = "glad-render"
RECIPE = "recipes/render_policy.py"
#: What writing each video format needs: (module, pip package).
VIDEO_NEEDS = {".mp4": (("imageio", "imageio"), ("imageio_ffmpeg", "imageio-ffmpeg")),
               ".gif": (("imageio", "imageio"), ("PIL", "Pillow"))}
POLICY_DT_S = 0.02  # the G1 env's control period (50 Hz)


def write_video(frames: list[Path], path: Path, fps: float) -> None:
    """The PNG ``frames`` as one video at ``fps``: MP4 (H.264 via imageio-ffmpeg) or looping GIF."""
    import imageio.v3 as iio

    if path.suffix.lower() not in VIDEO_NEEDS:
        raise ValueError(f"--video must end in .mp4 or .gif, got {path}")
    images = [iio.imread(f)[..., :3] for f in frames]
    if path.suffix.lower() == ".gif":
        iio.imwrite(path, images, duration=1000.0 / fps, loop=0)
    else:
        iio.imwrite(path, images, fps=fps, codec="libx264", macro_block_size=8)


def strip_picks(num_frames: int, count: int) -> list[int]:
    """Indices of ``count`` evenly spaced frames of ``num_frames``, first and last included; every frame
    once where there are no more than ``count``."""
    n = min(count, num_frames)
    return [round(i * (num_frames - 1) / max(n - 1, 1)) for i in range(n)]


def write_strip(frames: list[Path], path: Path, count: int, dt_s: float) -> None:
    """``count`` evenly spaced frames side by side, each titled with its time in seconds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.image
    import matplotlib.pyplot as plt

    picks = strip_picks(len(frames), count)
    fig, axes = plt.subplots(1, len(picks), figsize=(2.6 * len(picks), 2.4), squeeze=False)
    for ax, i in zip(axes[0], picks, strict=True):
        ax.imshow(matplotlib.image.imread(frames[i]))
        ax.set_title(f"t = {i * dt_s:.1f} s", fontsize=9)
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def parse_args(argv: list[str] | None = None, prog: str = PROG) -> argparse.Namespace:
    p = OneLineErrorParser(prog=prog, description=__doc__.splitlines()[0],
                           formatter_class=DefaultsHelpFormatter)
    p.add_argument("--checkpoint", required=True, help="PPO checkpoint (.pt)")
    p.add_argument("--terrain", default="flat", help="'flat', 'a'..'d', or 'layout' (the stage's curriculum)")
    p.add_argument("--stage", type=int, default=None, choices=(1, 2),
                   help="env randomisation of this training stage (default: the checkpoint's)")
    p.add_argument("--steps", type=int, default=150, help="policy steps of the rollout")
    p.add_argument("--every", type=int, default=3, help="write every n-th policy step")
    p.add_argument("--strip", type=int, default=8, help="frames in strip.png")
    p.add_argument("--seed", type=int, default=0, help="seed of the env's draws")
    p.add_argument("--command", type=float, default=None,
                   help="fixed forward command (m/s); default: the training commands, sampled")
    p.add_argument("--width", type=int, default=640, help="frame width in pixels")
    p.add_argument("--height", type=int, default=480, help="frame height in pixels")
    p.add_argument("--video", type=Path, default=None,
                   help="also write the frames as this .mp4 or .gif file inside --out")
    p.add_argument("--out", required=True, type=Path,
                   help="this render's folder (frames, strip.png, the video): new, empty, or an earlier "
                        "render (see --force)")
    p.add_argument("--force", action="store_true", help="replace an earlier render in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    a = p.parse_args(argv)
    if a.video is not None:
        if a.video.name != str(a.video):
            p.error(f"--video names the video file inside --out, e.g. --video {a.video.name}; got {a.video}")
        if a.video.suffix.lower() not in VIDEO_NEEDS:
            p.error(f"--video must end in .mp4 or .gif, got {a.video}")
    for name in ("steps", "every", "strip", "width", "height"):
        if getattr(a, name) < 1:
            p.error(f"--{name} must be >= 1, got {getattr(a, name)}")
    return a


def main(argv: list[str] | None = None, prog: str = PROG) -> int:
    a = parse_args(argv, prog)
    if a.video is not None:
        missing = [pip for module, pip in VIDEO_NEEDS[a.video.suffix.lower()] if not importable(module)]
        if missing:
            fail(prog, f"--video {a.video} needs {' and '.join(missing)}: pip install {' '.join(missing)} "
                       "(or pip install -e '.[render]')")
    folder = OwnedFolder(a.out, "render", force=a.force)
    with one_line_errors(prog, FileNotFoundError):
        folder.check()
        from glad_rl.training.checkpoint import load_checkpoint  # torch, not yet MuJoCo

        state = load_checkpoint(a.checkpoint)
        from glad_rl.envs.gl import choose_gl

        choose_gl()  # before MuJoCo is imported, which binds the GL platform
    from glad_rl.envs.config import with_stage
    from glad_rl.training.trained_policy import checkpoint_env_config

    cfg = checkpoint_env_config(state)
    cfg = with_stage(cfg, cfg.stage if a.stage is None else a.stage)
    written = render(a, cfg, folder)
    print(f"wrote {len(written)} frames and strip.png" + (f" and {a.video}" if a.video else "") +
          f" to {a.out}")
    return 0


def render(a: argparse.Namespace, cfg, folder: OwnedFolder) -> list[Path]:
    """Roll out the checkpoint in env config ``cfg`` and write the frames, strip and video into
    ``folder``; returns the frames' paths."""
    import matplotlib.image
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from glad_rl.envs.render import rollout_frames
    from glad_rl.training.trained_policy import load_policy

    overrides = {} if a.command is None else {"fixed_command": (a.command, 0.0, 0.0)}
    policy = load_policy(a.checkpoint)
    frames = []
    with folder, set_exploration_type(ExplorationType.DETERMINISTIC):
        for image in rollout_frames(None if a.terrain == "layout" else a.terrain, None, a.steps, a.seed,
                                    every=a.every, width=a.width, height=a.height, policy=policy,
                                    config=cfg, progress=not a.no_progress, **overrides):
            frames.append(folder.file(f"frame_{len(frames):05d}.png"))
            matplotlib.image.imsave(frames[-1], image)
        dt_s = a.every * POLICY_DT_S
        write_strip(frames, folder.file("strip.png"), a.strip, dt_s=dt_s)
        if a.video is not None:
            write_video(frames, folder.file(a.video.name), fps=1.0 / dt_s)
    return frames
