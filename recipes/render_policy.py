"""Render a trained policy (walking, or standing at ``--command 0``): PNG frames, a frame strip, a video.

    MUJOCO_GL=egl python recipes/render_policy.py --checkpoint runs/glad_s1/checkpoints/last.pt \
        --terrain flat --steps 150 --out runs/glad_s1/render --video walk.mp4
    MUJOCO_GL=osmesa python recipes/render_policy.py --checkpoint checkpoints/glad_s1_flat.pt \
        --command 1.0 --steps 200 --every 2 --width 320 --height 240 --out /tmp/r --video docs/img/walk.gif
    MUJOCO_GL=osmesa python recipes/render_policy.py --checkpoint checkpoints/g1_stand_cpu.pt \
        --command 0 --steps 250 --every 5 --width 320 --height 240 --out /tmp/s --video docs/img/stand_cpu.gif

Runs one robot on the CPU backend with the policy's mean action (deterministic), in the env config the
checkpoint holds, and writes ``frame_XXXXX.png`` and ``strip.png`` (``--strip`` frames
side by side) to ``--out``. ``--video`` also writes the frames as a video at the rollout's real speed
(``.mp4`` through imageio's ffmpeg wheel, ``.gif`` through Pillow; ``pip install -e ".[render]"``).
``--command VX`` holds a fixed forward command of VX m/s (no heading controller); without it the
training commands are sampled.
"""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.image  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
from torchrl.envs.utils import ExplorationType, set_exploration_type  # noqa: E402

from glad_rl.cli import DefaultsHelpFormatter, OneLineErrorParser, fail, importable  # noqa: E402
from glad_rl.envs.config import with_stage  # noqa: E402
from glad_rl.envs.render import render_rollout  # noqa: E402
from glad_rl.training.trained_policy import checkpoint_env_config, load_policy  # noqa: E402


def write_video(frames: list[Path], path: Path, fps: float) -> None:
    """The PNG ``frames`` as one video at ``fps``: MP4 (H.264 via imageio-ffmpeg) or looping GIF."""
    import imageio.v3 as iio

    images = [iio.imread(f)[..., :3] for f in frames]
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        iio.imwrite(path, images, duration=1000.0 / fps, loop=0)
    elif path.suffix.lower() == ".mp4":
        iio.imwrite(path, images, fps=fps, codec="libx264", macro_block_size=8)
    else:
        raise ValueError(f"--video must end in .mp4 or .gif, got {path}")


def strip_picks(num_frames: int, count: int) -> list[int]:
    """Indices of ``count`` evenly spaced frames of ``num_frames``, first and last included; every frame
    once where there are no more than ``count``."""
    n = min(count, num_frames)
    return [round(i * (num_frames - 1) / max(n - 1, 1)) for i in range(n)]


def write_strip(frames: list[Path], path: Path, count: int, dt_s: float) -> None:
    """``count`` evenly spaced frames side by side, each titled with its time in seconds."""
    picks = strip_picks(len(frames), count)
    fig, axes = plt.subplots(1, len(picks), figsize=(2.6 * len(picks), 2.4), squeeze=False)
    for ax, i in zip(axes[0], picks, strict=True):
        ax.imshow(matplotlib.image.imread(frames[i]))
        ax.set_title(f"t = {i * dt_s:.1f} s", fontsize=9)
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


PROG = "render_policy.py"
#: What writing each video format needs: (module, pip package).
VIDEO_NEEDS = {".mp4": (("imageio", "imageio"), ("imageio_ffmpeg", "imageio-ffmpeg")),
               ".gif": (("imageio", "imageio"), ("PIL", "Pillow"))}


def main(argv: list[str] | None = None) -> None:
    p = OneLineErrorParser(prog=PROG, description=__doc__.splitlines()[0],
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
    p.add_argument("--video", type=Path, default=None, help="also write the frames as .mp4 or .gif")
    p.add_argument("--out", required=True, type=Path, help="folder of the frames and strip.png")
    a = p.parse_args(argv)
    if a.video is not None:
        if a.video.suffix.lower() not in VIDEO_NEEDS:
            p.error(f"--video must end in .mp4 or .gif, got {a.video}")
        missing = [pip for module, pip in VIDEO_NEEDS[a.video.suffix.lower()] if not importable(module)]
        if missing:
            fail(PROG, f"--video {a.video} needs {' and '.join(missing)}: pip install {' '.join(missing)} "
                       "(or pip install -e '.[render]')")
    if "MUJOCO_GL" not in os.environ:
        fail(PROG, "set MUJOCO_GL (egl or osmesa on a headless machine), e.g. MUJOCO_GL=egl python ...")
    try:
        cfg = checkpoint_env_config(a.checkpoint)
    except (FileNotFoundError, ValueError) as err:
        fail(PROG, f"--checkpoint: {err}")
    cfg = with_stage(cfg, cfg.stage if a.stage is None else a.stage)
    overrides = {}
    if a.command is not None:
        overrides["fixed_command"] = (a.command, 0.0, 0.0)
    policy = load_policy(a.checkpoint)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        frames = render_rollout(a.out, None if a.terrain == "layout" else a.terrain, None, a.steps, a.seed,
                                every=a.every, width=a.width, height=a.height, policy=policy, config=cfg,
                                **overrides)
    dt_s = a.every * 0.02
    write_strip(frames, a.out / "strip.png", a.strip, dt_s=dt_s)
    if a.video is not None:
        write_video(frames, a.video, fps=1.0 / dt_s)
    print(f"wrote {len(frames)} frames and strip.png to {a.out}" + (f", video {a.video}" if a.video else ""))


if __name__ == "__main__":
    main()
