"""Frames of a short rollout of env 0 (random actions or a policy), MuJoCo offscreen.

MuJoCo picks its GL platform when it is first imported, so ``MUJOCO_GL`` must be set before that (headless:
EGL, a GPU's or Mesa's, or OSMesa); :func:`glad_rl.envs.gl.choose_gl` sets the one that works here.
``recipes/render_policy.py`` (``glad-render``) writes these frames as PNGs, a strip and a video.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import mujoco
import numpy as np
import torch
from tqdm.auto import tqdm

from glad_rl.envs.locomotion import make_env

__all__ = ["rollout_frames"]


def rollout_frames(terrain: str | None = "flat", stage: int | None = None, steps: int = 100, seed: int = 0,
                   action_std: float = 0.3, every: int = 2, width: int = 640, height: int = 480,
                   policy: Callable | None = None, device: str = "cpu", progress: bool = False,
                   **env_overrides) -> Iterator[np.ndarray]:
    """Step one robot for ``steps`` policy steps and yield every ``every``-th frame, (height, width, 3)
    uint8 RGB from the tracking camera.

    Actions come from ``policy`` (a TensorDict module writing ``"action"``, e.g.
    ``glad_rl.training.trained_policy.load_policy(ckpt)``) when given, else from N(0, action_std) of a
    generator seeded with ``seed``. ``stage`` and ``env_overrides`` (``config=`` a checkpoint's env config,
    ``preset=``, fields) go to :func:`~glad_rl.envs.locomotion.make_env`. ``progress``: a tqdm bar of the
    policy steps (on stderr).
    """
    if steps < 1 or every < 1:
        raise ValueError(f"steps and every must be >= 1, got {steps}, {every}")
    env = make_env(num_envs=1, stage=stage, terrain=terrain, seed=seed, device=device, **env_overrides)
    try:
        model = env.backend.model
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
        data = mujoco.MjData(model)
        gen = torch.Generator().manual_seed(seed)
        with mujoco.Renderer(model, height, width) as renderer:
            td = env.reset()
            for k in tqdm(range(steps), desc="rendering", unit="step", disable=not progress, leave=False):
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
                yield renderer.render()
    finally:
        env.close()
