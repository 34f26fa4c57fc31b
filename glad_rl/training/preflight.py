"""What can be known to fail before a training run builds anything: each check raises ValueError naming the
flag, so the command line stops in one line."""

from __future__ import annotations

import os
from pathlib import Path

from glad_rl.cli import importable, plural
from glad_rl.training.config import ConfigError, TrainConfig
from glad_rl.training.flags import flag
from glad_rl.training.memory import available_memory_bytes, check_memory
from glad_rl.training.run_dir import check_out


def check_config(cfg: TrainConfig) -> None:
    """Field values (:meth:`TrainConfig.validate`), the ``--init-from`` checkpoint (exists, same encoder),
    the ``--out`` directory (:func:`.run_dir.check_out`: resuming writes into the run's own), the
    ``--logger``'s package, the ``--device``, that the warp backend's packages import, and that a CPU run
    fits this machine's memory (:func:`.memory.check_memory`)."""
    try:
        cfg.validate()
    except ConfigError as err:
        raise ValueError(err.spelled(flag)) from None
    from glad_rl.training.checkpoint import load_checkpoint

    if cfg.init_from is not None:
        try:
            load_checkpoint(cfg.init_from, encoder=cfg.encoder)
        except (FileNotFoundError, ValueError) as err:
            raise ValueError(f"--init-from: {err}") from None
    out = Path(cfg.out)
    check_out(out, resuming_it=cfg.resume is not None and Path(cfg.resume).resolve().parent.parent
              == out.resolve())
    if cfg.logger == "tensorboard" and not importable("tensorboard"):
        raise ValueError("--logger tensorboard: the tensorboard package is not installed; pip install "
                         "tensorboard (or pip install -e '.[tensorboard]'), or use --logger csv")
    import torch

    try:
        device = torch.device(cfg.device)
    except RuntimeError:
        raise ValueError(f"--device {cfg.device!r} is not a torch device (cpu, cuda, cuda:N)") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"--device {cfg.device}: torch sees no CUDA device here; use --device cpu")
    if cfg.backend == "warp":
        try:
            import glad_rl.envs.backends.mjwarp  # noqa: F401
        except ImportError as err:
            raise ValueError(f"--backend warp: {err}") from None
    if device.type == "cpu":
        check_memory(cfg.num_envs, cfg.ppo.steps_per_env, available_memory_bytes())


def check_launch(prog: str, distributed: bool, paper_scale: bool, backend_given: bool,
                 cfg: TrainConfig) -> None:
    """How the process was started: ``--distributed`` under torchrun, ``--paper-scale`` with a backend
    chosen on purpose."""
    if distributed:
        from glad_rl.training.distributed import TORCHRUN_VARS

        missing = [v for v in TORCHRUN_VARS if v not in os.environ]
        if missing:
            raise ValueError(f"--distributed: this process was not started by torchrun (no "
                             f"{', '.join(missing)} in its environment); launch it with torchrun "
                             f"--nproc-per-node N recipes/{prog} --distributed ..., or drop --distributed")
    if paper_scale and not backend_given:
        import torch

        where = ("torch sees a GPU here: pass --backend warp --device cuda" if torch.cuda.is_available()
                 else "torch sees no GPU here: pass --backend warp --device cuda on a GPU machine")
        raise ValueError(f"--paper-scale without --backend would run {plural(cfg.num_envs, 'env')} on the "
                         f"{cfg.backend} backend on {cfg.device}; {where}, or --backend cpu to run them on "
                         "this CPU anyway")

