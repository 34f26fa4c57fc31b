"""Render a short rollout of env 0 (random actions or a policy) to PNG frames, MuJoCo offscreen.

``MUJOCO_GL=egl python -m glad_rl.envs.render --out frames/ --terrain flat --steps 100``

MuJoCo picks its GL platform when it is first imported, so ``MUJOCO_GL`` must be set in the shell.
Headless machines need an offscreen GL: EGL (GPU or Mesa's libEGL) or OSMesa (``MUJOCO_GL=osmesa``,
Debian package ``libosmesa6``). Frames are written as ``frame_00000.png`` ... via matplotlib (no video
encoder is a dependency; ``ffmpeg -i frame_%05d.png out.mp4`` turns them into a video).
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable
from pathlib import Path

import matplotlib.image
import mujoco
import torch

from glad_rl.envs.locomotion import make_env


def render_rollout(out_dir: str | Path, terrain: str | None = "flat", stage: int | None = None,
                   steps: int = 100, seed: int = 0, action_std: float = 0.3, every: int = 2, width: int = 640,
                   height: int = 480, policy: Callable | None = None, device: str = "cpu",
                   **env_overrides) -> list[Path]:
    """Step one robot and write every ``every``-th frame; return the paths.

    Actions come from ``policy`` (a TensorDict module writing ``"action"``, e.g.
    ``glad_rl.training.trained_policy.load_policy(ckpt)``) when given, else from N(0, action_std).
    ``stage`` and ``env_overrides`` (``config=`` a checkpoint's env config, ``preset=``, fields) go to
    :func:`~glad_rl.envs.locomotion.make_env`.
    """
    if steps < 1 or every < 1:
        raise ValueError(f"steps and every must be >= 1, got {steps}, {every}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    env = make_env(num_envs=1, stage=stage, terrain=terrain, seed=seed, device=device, **env_overrides)
    model = env.backend.model
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    data = mujoco.MjData(model)
    gen = torch.Generator().manual_seed(seed)
    paths = []
    with mujoco.Renderer(model, height, width) as renderer:
        td = env.reset()
        for k in range(steps):
            if policy is None:
                td["action"] = action_std * torch.randn(1, model.nu, generator=gen).to(td.device)
            else:
                td = policy(td)
            td = env.step(td)["next"]
            if td["done"].any():
                td = env.reset(td.exclude("done", "terminated", "truncated").set("_reset", td["done"]))
            if k % every:
                continue
            data.qpos[:] = env.backend.qpos[0].double().cpu().numpy()
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera="track")
            path = out / f"frame_{len(paths):05d}.png"
            matplotlib.image.imsave(path, renderer.render())
            paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="output folder for PNG frames")
    p.add_argument("--terrain", default="flat", help="'flat', 'a'..'d', or 'layout' (the stage's curriculum)")
    p.add_argument("--stage", type=int, default=1)
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--action-std", type=float, default=0.3)
    p.add_argument("--every", type=int, default=2, help="write every n-th policy step")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    a = p.parse_args(argv)
    if "MUJOCO_GL" not in os.environ:
        raise SystemExit("set MUJOCO_GL (egl or osmesa on a headless machine, glfw with a display) before "
                         "running, e.g. MUJOCO_GL=egl python -m glad_rl.envs.render --out frames/")
    terrain = None if a.terrain == "layout" else a.terrain
    paths = render_rollout(a.out, terrain, a.stage, a.steps, a.seed, a.action_std, a.every, a.width, a.height)
    print(f"wrote {len(paths)} frames to {a.out}")


if __name__ == "__main__":
    main()
