"""Render a trained policy walking: PNG frames plus one frame-strip PNG for the docs.

    MUJOCO_GL=egl python recipes/render_policy.py --checkpoint runs/glad_s1/checkpoints/last.pt \
        --terrain flat --steps 150 --out runs/glad_s1/render

Runs one robot on the CPU backend with the policy's mean action (deterministic) and writes
``frame_XXXXX.png`` and ``strip.png`` (``--strip`` frames side by side) to ``--out``.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.image  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
from torchrl.envs.utils import ExplorationType, set_exploration_type  # noqa: E402

from glad_rl.envs.view import render_rollout  # noqa: E402
from glad_rl.training.policy import load_policy  # noqa: E402


def write_strip(frames: list[Path], path: Path, count: int, dt_s: float) -> None:
    """``count`` evenly spaced frames side by side, each titled with its time in seconds."""
    picks = [frames[round(i * (len(frames) - 1) / max(count - 1, 1))] for i in range(min(count, len(frames)))]
    fig, axes = plt.subplots(1, len(picks), figsize=(2.6 * len(picks), 2.4), squeeze=False)
    for ax, frame in zip(axes[0], picks, strict=True):
        ax.imshow(matplotlib.image.imread(frame))
        ax.set_title(f"t = {frames.index(frame) * dt_s:.1f} s", fontsize=9)
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--terrain", default="flat", help="'flat', 'a'..'d', or 'layout' (the stage's curriculum)")
    p.add_argument("--stage", type=int, default=1)
    p.add_argument("--steps", type=int, default=150)
    p.add_argument("--every", type=int, default=3, help="write every n-th policy step")
    p.add_argument("--strip", type=int, default=8, help="frames in strip.png")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, type=Path)
    a = p.parse_args(argv)
    if "MUJOCO_GL" not in os.environ:
        raise SystemExit("set MUJOCO_GL (egl or osmesa on a headless machine), e.g. MUJOCO_GL=egl python ...")
    policy = load_policy(a.checkpoint)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        frames = render_rollout(a.out, None if a.terrain == "layout" else a.terrain, a.stage, a.steps, a.seed,
                                every=a.every, policy=policy)
    write_strip(frames, a.out / "strip.png", a.strip, dt_s=a.every * 0.02)
    print(f"wrote {len(frames)} frames and strip.png to {a.out}")


if __name__ == "__main__":
    main()
