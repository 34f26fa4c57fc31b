"""Train a G1 perceptive-locomotion policy with PPO (paper: "Training Details").

With no flags: a small demo on the CPU (4 envs, 5 iterations, flat ground), a few minutes on 2 cores.
Paper scale on one GPU (4096 envs, 10,000 iterations per stage, seed 42), stage 1 then stage 2:

    python recipes/ppo_glad.py --paper-scale --backend warp --device cuda --encoder glad --stage 1 \\
        --out runs/glad_s1
    python recipes/ppo_glad.py --paper-scale --backend warp --device cuda --encoder glad --stage 2 \\
        --init-from runs/glad_s1/checkpoints/last.pt --out runs/glad_s2

Several GPUs of a host (one process per GPU, ``--num-envs`` per GPU; NCCL, or gloo with ``--device cpu``):

    torchrun --standalone --nproc-per-node 2 recipes/ppo_glad.py --distributed --paper-scale \\
        --backend warp --device cuda --out runs/glad_s1

Continue an interrupted run exactly with ``--resume RUN/checkpoints/last.pt`` (``--iterations`` is the
run's total; a distributed run's checkpoint resumes on any number of ranks). Logs:
``RUN/logs/scalars/*.csv`` (or TensorBoard under ``RUN/tb``); plot with ``recipes/plot_training.py RUN ...``.
"""

from __future__ import annotations

import argparse
import dataclasses
import signal
import sys

from glad_rl.collectors import COLLECTORS
from glad_rl.envs.config import ENV_PRESETS
from glad_rl.modules import ENCODERS
from glad_rl.training import (
    BACKEND_NAMES,
    LOGGER_NAMES,
    Distributed,
    PPOConfig,
    TrainConfig,
    build_trainer,
    init_distributed,
    load_checkpoint,
    small_demo_config,
)

# Flags that may differ from the checkpoint's config when resuming (they do not change the numbers).
RESUME_OVERRIDES = ("iterations", "out", "checkpoint_every", "logger")
PPO_FLAGS = {f.name: f.type for f in dataclasses.fields(PPOConfig)}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                                argument_default=None)
    p.add_argument("--paper-scale", action="store_true",
                   help="start from the paper's settings (4096 envs, 10,000 iterations, curriculum terrain)")
    p.add_argument("--encoder", choices=sorted(ENCODERS))
    p.add_argument("--backend", choices=BACKEND_NAMES)
    p.add_argument("--device", type=str)
    p.add_argument("--num-envs", type=int)
    p.add_argument("--stage", type=int, choices=(1, 2))
    p.add_argument("--terrain", type=str, help="curriculum (the stage's layout), flat, or a..d (test course)")
    p.add_argument("--preset", choices=sorted(ENV_PRESETS),
                   help="named set of reward / command / layout choices (glad_rl.envs.config.ENV_PRESETS; "
                        "default paper: legged_gym terms; walk: mjlab's G1 velocity task)")
    p.add_argument("--iterations", type=int, help="total PPO iterations of the run")
    p.add_argument("--seed", type=int)
    p.add_argument("--out", type=str, help="run directory (logs, checkpoints)")
    p.add_argument("--checkpoint-every", type=int)
    p.add_argument("--logger", choices=LOGGER_NAMES)
    p.add_argument("--init-from", type=str, help="policy checkpoint to start from (stage 2)")
    p.add_argument("--resume", type=str, help="checkpoint of this run to continue (see --exact-resume)")
    p.add_argument("--exact-resume", action="store_true", default=None,
                   help="restart all episodes after each checkpoint so --resume continues bit-exactly "
                        "(default: episodes run on; a resumed run is exact except for fresh episodes)")
    p.add_argument("--compile-math", action="store_true", default=None,
                   help="torch.compile the env's step math (EnvConfig.compile_math): +5-7%% env steps/s "
                        "measured on an H200, a few seconds of compile before the first step")
    p.add_argument("--no-progress", action="store_true", help="no tqdm progress bar")
    p.add_argument("--distributed", action="store_true",
                   help="be one rank of a torchrun launch (torch.distributed: NCCL for cuda, gloo for cpu); "
                        "--num-envs is per rank, rank 0 logs and checkpoints")
    ppo = p.add_argument_group("PPO (defaults: legged_gym / rsl_rl)")
    for name, typ in PPO_FLAGS.items():
        flag = "--" + name.replace("_", "-")
        if typ in (bool, "bool"):
            ppo.add_argument(flag, type=lambda s: s.lower() in ("1", "true", "yes"), metavar="BOOL")
        elif name == "collector":
            ppo.add_argument(flag, choices=COLLECTORS)
        else:
            ppo.add_argument(flag, type=float if typ in (float, "float") else int)
    return p.parse_args(argv)


def config_from_args(args: argparse.Namespace) -> tuple[TrainConfig, bool]:
    """The run's config and whether it is the small demo."""
    launch_flags = ("paper_scale", "no_progress", "distributed")
    given = {k: v for k, v in vars(args).items() if v is not None and k not in launch_flags}
    ppo_given = {k: given.pop(k) for k in list(given) if k in PPO_FLAGS}
    env_given = {"compile_math": True} if given.pop("compile_math", None) else {}  # a speed knob, resumable
    preset = given.pop("preset", None)
    if given.get("terrain") == "curriculum":
        given["terrain"] = None  # TrainConfig's spelling of the stage's curriculum layout
    if args.resume is not None:
        cfg = TrainConfig.from_dict(load_checkpoint(args.resume, encoder=args.encoder)["config"])
        saved_preset = cfg.env_overrides.get("preset", "paper")
        if preset is not None and preset != saved_preset:
            raise ValueError(f"--preset {preset} conflicts with the resumed run's {saved_preset!r}")
        for k, v in {**given, **ppo_given}.items():
            current = getattr(cfg.ppo if k in PPO_FLAGS else cfg, k, None)
            if k not in (*RESUME_OVERRIDES, "resume", "init_from", "encoder") and v != current:
                raise ValueError(f"--{k.replace('_', '-')} {v} conflicts with the resumed run's {current!r}; "
                                 f"only {', '.join(RESUME_OVERRIDES)} may change on --resume")
        for k in RESUME_OVERRIDES:
            if k in given:
                setattr(cfg, k, given[k])
        cfg.resume, cfg.init_from = args.resume, None
        cfg.env_overrides = {**cfg.env_overrides, **env_given}
        return cfg, False
    demo = not args.paper_scale
    cfg = small_demo_config() if demo else TrainConfig()
    for k, v in given.items():
        setattr(cfg, k, v)
    cfg.ppo = dataclasses.replace(cfg.ppo, **ppo_given)
    if preset is not None:
        env_given["preset"] = preset
    cfg.env_overrides = {**cfg.env_overrides, **env_given}
    return cfg, demo


def _interrupt_on_sigterm(signum, frame) -> None:
    """SIGTERM (``timeout``, schedulers, ``kill``) stops the run like Ctrl-C: it keeps a checkpoint."""
    raise KeyboardInterrupt(f"signal {signum}")


def main(argv: list[str] | None = None) -> str:
    args = parse_args(argv)
    signal.signal(signal.SIGTERM, _interrupt_on_sigterm)
    cfg, demo = config_from_args(args)
    cfg.validate()
    dist = init_distributed(cfg.device) if args.distributed else Distributed()
    try:
        if demo and dist.is_main:
            print(f"Small CPU demo ({cfg.num_envs} envs, {cfg.iterations} iterations, "
                  f"terrain={cfg.terrain}); paper scale: --paper-scale --backend warp --device cuda "
                  "(see this script's docstring).")
        trainer = build_trainer(cfg, dist=dist)
        if dist.active:
            # A rank cannot leave mid-iteration (the others would wait in a collective): Ctrl-C and SIGTERM
            # ask for a stop, and all ranks stop together after the iteration, with a checkpoint.
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, lambda signum, frame: trainer.request_stop())
        if cfg.resume:
            trainer.resume(cfg.resume)
        elif cfg.init_from:
            trainer.init_from(cfg.init_from)
        if trainer.logger is not None:
            trainer.logger.log_hparams({k: str(v) for k, v in cfg.to_dict().items()})
        status = trainer.train(progress=not args.no_progress)
        if dist.is_main:
            print(f"{status}: {trainer.iteration} iterations, checkpoint {trainer.last_path}")
    finally:
        dist.close()
    return status


if __name__ == "__main__":
    sys.exit(0 if main() == "done" else 1)
