"""Train a G1 perceptive-locomotion policy with PPO (paper: "Training Details").

With no flags: a small demo on the CPU (4 envs, 5 iterations, flat ground) that writes runs/demo. It
takes about 10 s on 2 idle cores and over a minute when other jobs keep them busy. A run directory
that already holds a run is refused: continue it with --resume, or pick another --out.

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
from pathlib import Path

from glad_rl.cli import OneLineErrorParser, fail, parse_bool, plural, quiet_warp
from glad_rl.collectors import COLLECTORS
from glad_rl.envs.backends import BACKEND_NAMES
from glad_rl.envs.config import COURSE_NAMES, ENV_PRESETS
from glad_rl.modules import ENCODER_NAMES
from glad_rl.training.config import LOGGER_NAMES, ConfigError, PPOConfig, TrainConfig, small_demo_config

# Flags that may differ from the checkpoint's config when resuming (they do not change the numbers).
RESUME_OVERRIDES = ("iterations", "out", "checkpoint_every", "keep_last", "keep_every", "logger")
PPO_FLAGS = {f.name: f.type for f in dataclasses.fields(PPOConfig)}
PPO_HELP = {
    "steps_per_env": "env steps per robot per iteration (the rollout length)",
    "epochs": "passes over each rollout",
    "minibatches": "minibatches per epoch; the rollout's num-envs x steps-per-env samples split evenly",
    "clip_epsilon": "PPO's clip of the probability ratio",
    "gamma": "discount factor",
    "lmbda": "GAE lambda",
    "lr": "Adam learning rate (the start value under --adaptive-lr)",
    "lr_min": "lower bound of the adaptive learning rate",
    "lr_max": "upper bound of the adaptive learning rate",
    "desired_kl": "KL divergence per update the adaptive learning rate aims at",
    "adaptive_lr": "adapt the learning rate to the KL divergence (rsl_rl's schedule)",
    "max_grad_norm": "gradient-norm clip",
    "entropy_coeff": "weight of the entropy bonus",
    "value_coeff": "weight of the value loss",
    "clip_value": "clip the value loss as the ratio is clipped",
    "normalize_advantage": "normalise the advantages over the whole rollout",
    "collector": "rollout collector: torchrl (torchrl's Collector) or lean (glad_rl's RolloutCollector)",
    "amp": "terrain encoders in bf16 under autocast (MLPs, action distribution, log-probs stay float32)",
    "compile": "torch.compile the CNNs, attention blocks and MLPs (glad_rl.modules.compile_networks)",
}
PROG = "ppo_glad.py"


def _spell(value) -> str:
    """A config value as the flag spells it (None terrain: curriculum; bools: true / false)."""
    if value is None:
        return "curriculum"
    return str(value).lower() if isinstance(value, bool) else str(value)


def _defaults(name: str) -> str:
    """``(default X)``, or ``(demo X, --paper-scale Y)`` where the two starting points differ."""
    demo, paper = small_demo_config(), TrainConfig()
    if name in PPO_FLAGS:
        demo, paper = demo.ppo, paper.ppo
    d, q = getattr(demo, name), getattr(paper, name)
    return f"(default {_spell(d)})" if d == q else f"(demo {_spell(d)}, --paper-scale {_spell(q)})"


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line (flags not given are None, so only given ones override the config)."""
    p = OneLineErrorParser(prog=PROG, description=__doc__, argument_default=None,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--paper-scale", action="store_true",
                   help="start from the paper's settings, not the demo's (the --paper-scale values below)")
    p.add_argument("--encoder", choices=ENCODER_NAMES, help=f"terrain encoder {_defaults('encoder')}")
    p.add_argument("--backend", choices=BACKEND_NAMES,
                   help=f"physics: cpu (MuJoCo C on threads) or warp (MuJoCo-Warp) {_defaults('backend')}")
    p.add_argument("--device", type=str, help=f"torch device: cpu, cuda or cuda:N {_defaults('device')}")
    p.add_argument("--num-envs", type=int,
                   help=f"robots (per rank with --distributed) {_defaults('num_envs')}")
    p.add_argument("--stage", type=int, choices=(1, 2),
                   help=f"1: perfect perception; 2: noise and randomisation {_defaults('stage')}")
    p.add_argument("--terrain", choices=("curriculum", "flat", *COURSE_NAMES),
                   help=f"curriculum (the stage's ten-level layout), flat, or test course a-d "
                        f"{_defaults('terrain')}")
    p.add_argument("--preset", choices=sorted(ENV_PRESETS),
                   help="named set of reward / command / layout choices (glad_rl.envs.config.ENV_PRESETS): "
                        "paper (legged_gym terms) or walk (mjlab's G1 velocity task) (default paper)")
    p.add_argument("--iterations", type=int,
                   help=f"total PPO iterations of the run {_defaults('iterations')}")
    p.add_argument("--seed", type=int, help=f"seed of everything random {_defaults('seed')}")
    p.add_argument("--out", type=str,
                   help=f"run directory (logs, checkpoints); one holding a run is refused {_defaults('out')}")
    p.add_argument("--checkpoint-every", type=int,
                   help=f"iterations between checkpoints {_defaults('checkpoint_every')}")
    p.add_argument("--keep-last", type=int,
                   help=f"iteration checkpoints kept besides last.pt: the N newest {_defaults('keep_last')}")
    p.add_argument("--keep-every", type=int,
                   help=f"and each at a multiple of N iterations, 0: none {_defaults('keep_every')}")
    p.add_argument("--logger", choices=LOGGER_NAMES,
                   help=f"csv (RUN/logs/scalars/*.csv) or tensorboard (RUN/tb) {_defaults('logger')}")
    p.add_argument("--init-from", type=str,
                   help="policy checkpoint to start from (fresh optimiser), e.g. stage 1's last.pt")
    p.add_argument("--resume", type=str,
                   help=f"checkpoint of this run to continue; only {', '.join(map(_flag, RESUME_OVERRIDES))} "
                        "and --compile-math may change")
    p.add_argument("--exact-resume", action="store_true", default=None,
                   help="restart all episodes after each checkpoint so --resume continues bit-exactly "
                        "(default off: episodes run on; a resumed run is exact except for fresh episodes)")
    p.add_argument("--compile-math", action="store_true", default=None,
                   help="torch.compile the env's step math (EnvConfig.compile_math): +5-7%% env steps/s "
                        "measured on an H200, a few seconds of compile before the first step (default off)")
    p.add_argument("--no-progress", action="store_true", help="no tqdm progress bar")
    p.add_argument("--distributed", action="store_true",
                   help="be one rank of a torchrun launch (torch.distributed: NCCL for cuda, gloo for cpu); "
                        "--num-envs is per rank, rank 0 logs and checkpoints")
    ppo = p.add_argument_group("PPO (defaults: legged_gym / rsl_rl)")
    for name, typ in PPO_FLAGS.items():
        help_text = f"{PPO_HELP[name]} {_defaults(name)}"
        if typ in (bool, "bool"):
            ppo.add_argument(_flag(name), type=parse_bool, metavar="BOOL", help=help_text)
        elif name == "collector":
            ppo.add_argument(_flag(name), choices=COLLECTORS, help=help_text)
        else:
            ppo.add_argument(_flag(name), type=float if typ in (float, "float") else int, help=help_text)
    return p.parse_args(argv)


def config_from_args(args: argparse.Namespace) -> tuple[TrainConfig, bool]:
    """The run's config and whether it is the small demo.

    Raises ValueError, naming the flag, where flags contradict each other or the resumed checkpoint, or
    would be ignored (``--init-from`` or ``--paper-scale`` with ``--resume``, a resume with no iteration
    left to train).
    """
    from glad_rl.training.checkpoint import load_checkpoint

    launch_flags = ("paper_scale", "no_progress", "distributed")
    given = {k: v for k, v in vars(args).items() if v is not None and k not in launch_flags}
    ppo_given = {k: given.pop(k) for k in list(given) if k in PPO_FLAGS}
    env_given = {"compile_math": True} if given.pop("compile_math", None) else {}  # a speed knob, resumable
    preset = given.pop("preset", None)
    if given.get("terrain") == "curriculum":
        given["terrain"] = None  # TrainConfig's spelling of the stage's curriculum layout
    if args.resume is not None:
        if args.init_from is not None:
            raise ValueError("--init-from cannot be combined with --resume: a resumed run continues its own "
                             "weights")
        if args.paper_scale:
            raise ValueError("--paper-scale cannot be combined with --resume: a resumed run keeps its config")
        try:
            state = load_checkpoint(args.resume, encoder=args.encoder)
        except (FileNotFoundError, ValueError) as err:
            raise ValueError(f"--resume: {err}") from None
        cfg = TrainConfig.from_dict(state["config"])
        saved_preset = cfg.env_overrides.get("preset", "paper")
        if preset is not None and preset != saved_preset:
            raise ValueError(f"--preset {preset} conflicts with the resumed run's {saved_preset!r}")
        for k, v in {**given, **ppo_given}.items():
            current = getattr(cfg.ppo if k in PPO_FLAGS else cfg, k, None)
            if k not in (*RESUME_OVERRIDES, "resume", "encoder") and v != current:
                raise ValueError(f"{_flag(k)} {_spell(v)} conflicts with the resumed run's "
                                 f"{_spell(current)}; only {', '.join(map(_flag, RESUME_OVERRIDES))} may "
                                 "change on --resume")
        for k in RESUME_OVERRIDES:
            if k in given:
                setattr(cfg, k, given[k])
        done = int(state["iteration"])
        if cfg.iterations <= done:
            told = f"{'' if 'iterations' in given else 'its '}--iterations {cfg.iterations}"
            raise ValueError(f"--resume {args.resume} is at iteration {done}, so {told} leaves nothing to "
                             f"train; pass --iterations N with N > {done}")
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


def _run_in(out: Path) -> Path | None:
    """The first of ``out``'s checkpoints/, logs/ and tb/ that a run has written into, or None."""
    for sub in ("checkpoints", "logs", "tb"):
        if (out / sub).is_dir() and any((out / sub).iterdir()):
            return out / sub
    return None


def check_config(cfg: TrainConfig) -> None:
    """Everything that can be known to fail before the env is built: raises ValueError naming the flag.

    Field values (:meth:`TrainConfig.validate`), the ``--init-from`` checkpoint (exists, same encoder),
    the ``--out`` directory (holds no other run: resuming writes into the run's own), the ``--device``,
    and that the warp backend's packages import.
    """
    try:
        cfg.validate()
    except ConfigError as err:
        raise ValueError(err.spelled(_flag)) from None
    from glad_rl.training.checkpoint import last_checkpoint_path, load_checkpoint

    if cfg.init_from is not None:
        try:
            load_checkpoint(cfg.init_from, encoder=cfg.encoder)
        except (FileNotFoundError, ValueError) as err:
            raise ValueError(f"--init-from: {err}") from None
    out = Path(cfg.out)
    written = _run_in(out)
    own = cfg.resume is not None and Path(cfg.resume).resolve().parent.parent == out.resolve()
    if written is not None and not own:
        last = last_checkpoint_path(out)
        hint = f"continue it with --resume {last} --iterations N, or " if last.is_file() else ""
        raise ValueError(f"--out {out} already holds a run ({written}); {hint}pass another --out")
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


def _interrupt_on_sigterm(signum, frame) -> None:
    """SIGTERM (``timeout``, schedulers, ``kill``) stops the run like Ctrl-C: it keeps a checkpoint."""
    raise KeyboardInterrupt(f"signal {signum}")


def main(argv: list[str] | None = None) -> str:
    args = parse_args(argv)
    signal.signal(signal.SIGTERM, _interrupt_on_sigterm)
    try:
        cfg, demo = config_from_args(args)
        check_config(cfg)
    except ValueError as err:
        fail(PROG, str(err))
    if cfg.backend == "warp":
        quiet_warp()
    from glad_rl.training import Distributed, build_trainer, init_distributed

    dist = init_distributed(cfg.device) if args.distributed else Distributed()
    try:
        if demo and dist.is_main:
            print(f"Small CPU demo ({plural(cfg.num_envs, 'env')}, {plural(cfg.iterations, 'iteration')}, "
                  f"terrain {_spell(cfg.terrain)}) into {cfg.out}; paper scale: --paper-scale --backend warp "
                  "--device cuda (see --help).")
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
        if dist.is_main and status == "done":  # the trainer has said what an interrupt or a NaN saved
            print(f"done: {plural(trainer.iteration, 'iteration')}, checkpoint {trainer.last_path}")
    finally:
        dist.close()
    return status


if __name__ == "__main__":
    sys.exit(0 if main() == "done" else 1)
