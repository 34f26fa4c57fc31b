"""The training command line (``recipes/ppo_glad.py``): its flags and the one TrainConfig they build.

Imports without torch, so ``--help`` stays fast. Flags not given parse to None, so only the given ones
override the starting config: the small demo, ``--paper-scale``'s paper settings, or a resumed
checkpoint's own config (:mod:`.resume` says which flags may change then).
"""

from __future__ import annotations

import argparse
import dataclasses

from glad_rl.cli import OneLineErrorParser, parse_bool, parse_field_value
from glad_rl.collectors import COLLECTORS
from glad_rl.envs.backends import BACKEND_NAMES
from glad_rl.envs.config import COURSE_NAMES, ENV_PRESETS
from glad_rl.modules import ENCODER_NAMES
from glad_rl.training.config import LOGGER_NAMES, PPOConfig, TrainConfig, small_demo_config
from glad_rl.training.resume import RESUME_FLAGS, RESUME_OVERRIDES, new_run_of, run_of_checkpoint

#: What ``--out`` may be, as --help and the README say it.
OUT_RULE = ("new, empty, or a run that saved no checkpoint (a folder holding anything else is refused, so a "
            "run never deletes a file it did not write)")
#: What --compile-math prints before its compile, the one silent pause of a run.
COMPILE_MATH_NOTE = ("--compile-math: torch.compile compiles the env's step math (state read, observations, "
                     "rewards, terminations) before the first iteration, for about a minute on 2 CPU cores "
                     "(longer on a busy machine, less once inductor's cache holds it; docs/BENCHMARKS.md)")
#: Flags of how the process runs, not of the config.
LAUNCH_FLAGS = ("paper_scale", "no_progress", "distributed", "rewind")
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
    "init_action_std": "action std the policy starts from (policy units; rsl_rl init_noise_std)",
    "collector": "rollout collector: torchrl (torchrl's Collector) or lean (glad_rl's RolloutCollector)",
    "amp": "terrain encoders in bf16 under autocast (MLPs, action distribution, log-probs stay float32)",
    "compile": "torch.compile the CNNs, attention blocks and MLPs (glad_rl.modules.compile_networks)",
}


def flag(name: str) -> str:
    """A config field as its flag: ``num_envs`` -> ``--num-envs``."""
    return "--" + name.replace("_", "-")


def spell(value) -> str:
    """A config value as the flag spells it (None terrain: curriculum; bools: true / false)."""
    if value is None:
        return "curriculum"
    return str(value).lower() if isinstance(value, bool) else str(value)


def defaults(name: str) -> str:
    """``(default X)``, or ``(demo X, --paper-scale Y)`` where the two starting points differ."""
    demo, paper = small_demo_config(), TrainConfig()
    if name in PPO_FLAGS:
        demo, paper = demo.ppo, paper.ppo
    d, q = getattr(demo, name), getattr(paper, name)
    return f"(default {spell(d)})" if d == q else f"(demo {spell(d)}, --paper-scale {spell(q)})"


def parse_args(argv: list[str] | None = None, prog: str = "ppo_glad.py",
               description: str | None = None) -> argparse.Namespace:
    """The command line (flags not given are None, so only given ones override the config)."""
    p = OneLineErrorParser(prog=prog, description=description, argument_default=None,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--paper-scale", action="store_true",
                   help="start from the paper's settings, not the demo's (the --paper-scale values below); "
                        "needs an explicit --backend")
    p.add_argument("--encoder", choices=ENCODER_NAMES, help=f"terrain encoder {defaults('encoder')}")
    p.add_argument("--backend", choices=BACKEND_NAMES,
                   help=f"physics: cpu (MuJoCo C on threads) or warp (MuJoCo-Warp) {defaults('backend')}")
    p.add_argument("--device", type=str, help=f"torch device: cpu, cuda or cuda:N {defaults('device')}")
    p.add_argument("--num-envs", type=int,
                   help=f"robots (per rank with --distributed) {defaults('num_envs')}")
    p.add_argument("--stage", type=int, choices=(1, 2),
                   help=f"1: perfect perception; 2: noise and randomisation {defaults('stage')}")
    p.add_argument("--terrain", choices=("curriculum", "flat", *COURSE_NAMES),
                   help=f"curriculum (the stage's ten-level layout), flat, or test course a-d "
                        f"{defaults('terrain')}")
    p.add_argument("--preset", choices=sorted(ENV_PRESETS),
                   help="the env config's preset (glad_rl.envs.config.ENV_PRESETS): paper (legged_gym "
                        "terms), walk (mjlab's G1 velocity task) or stand (walk, every command zero) "
                        "(default paper)")
    p.add_argument("--env", type=parse_field_value, action="append", metavar="FIELD=VALUE",
                   help="an env config override of a new run, repeatable: a field of the preset's config by "
                        "its dotted path, its name where unique, or a reward term's name for its weight "
                        "(glad_rl.envs.config.override_names), VALUE as JSON; e.g. --env track_ang_vel=0 "
                        "--env track_ang_vel_z=2.0 --env track_ang_vel_z.sigma=0.5")
    p.add_argument("--iterations", type=int,
                   help=f"total PPO iterations of the run, a resumed one included {defaults('iterations')}")
    p.add_argument("--seed", type=int, help=f"seed of everything random {defaults('seed')}")
    p.add_argument("--out", type=str,
                   help=f"run directory (logs, checkpoints): {OUT_RULE}; with --resume default: the "
                        "checkpoint's own run, or a new runs/<its name> for a checkpoint that is part of no "
                        f"run {defaults('out')}")
    p.add_argument("--checkpoint-every", type=int,
                   help=f"iterations between checkpoints {defaults('checkpoint_every')}")
    p.add_argument("--keep-last", type=int,
                   help=f"iteration checkpoints kept besides last.pt: the N newest {defaults('keep_last')}")
    p.add_argument("--keep-every", type=int,
                   help=f"and each at a multiple of N iterations, 0: none {defaults('keep_every')}")
    p.add_argument("--logger", choices=LOGGER_NAMES,
                   help=f"csv (RUN/logs/scalars/*.csv) or tensorboard (RUN/tb) {defaults('logger')}")
    p.add_argument("--init-from", type=str,
                   help="policy checkpoint to start from (fresh optimiser), e.g. stage 1's last.pt")
    p.add_argument("--resume", type=str,
                   help=f"checkpoint of the run to continue; only {', '.join(RESUME_FLAGS)} may change")
    p.add_argument("--rewind", action="store_true",
                   help="let --resume continue from a checkpoint older than the run's newest: the later "
                        "checkpoints move to RUN/checkpoints/rewound_to_N/, their CSV log rows are dropped")
    p.add_argument("--exact-resume", action="store_true", default=None,
                   help="restart all episodes after each checkpoint so --resume continues bit-exactly "
                        "(default off: episodes run on; a resumed run is exact except for fresh episodes)")
    p.add_argument("--init-at-random-ep-len", type=parse_bool, metavar="true|false",
                   help="start each episode clock at a random step when all envs (re)start, so their "
                        "time-outs spread out (rsl_rl's init_at_random_ep_len, on in legged_gym) (default "
                        "true)")
    p.add_argument("--compile-math", action="store_true", default=None,
                   help="torch.compile the env's step math (EnvConfig.compile_math): faster env steps after "
                        "a compile before the first one; docs/BENCHMARKS.md has both (default off)")
    p.add_argument("--no-progress", action="store_true", help="no tqdm progress bar")
    p.add_argument("--distributed", action="store_true",
                   help="be one rank of a torchrun launch (torch.distributed: NCCL for cuda, gloo for cpu); "
                        "--num-envs is per rank, rank 0 logs and checkpoints")
    ppo = p.add_argument_group("PPO (defaults: legged_gym / rsl_rl)")
    for name, typ in PPO_FLAGS.items():
        help_text = f"{PPO_HELP[name]} {defaults(name)}"
        if typ in (bool, "bool"):
            ppo.add_argument(flag(name), type=parse_bool, metavar="BOOL", help=help_text)
        elif name == "collector":
            ppo.add_argument(flag(name), choices=COLLECTORS, help=help_text)
        else:
            ppo.add_argument(flag(name), type=float if typ in (float, "float") else int, help=help_text)
    return p.parse_args(argv)


def config_from_args(args: argparse.Namespace) -> tuple[TrainConfig, bool]:
    """The run's config and whether it is the small demo.

    Raises ValueError, naming the flag, where flags contradict each other or the resumed checkpoint, or
    would be ignored (``--init-from`` or ``--paper-scale`` with ``--resume``, ``--rewind`` without it, a
    resume with no iteration left to train).
    """
    given = {k: v for k, v in vars(args).items() if v is not None and k not in LAUNCH_FLAGS}
    ppo_given = {k: given.pop(k) for k in list(given) if k in PPO_FLAGS}
    env_given = {"compile_math": True} if given.pop("compile_math", None) else {}  # a speed knob, resumable
    env_flags = dict(given.pop("env", None) or ())
    preset = given.pop("preset", None)
    if given.get("terrain") == "curriculum":
        given["terrain"] = None  # TrainConfig's spelling of the stage's curriculum layout
    if args.resume is not None:
        if env_flags:
            raise ValueError("--env cannot be combined with --resume: a resumed run keeps its env config")
        return _resumed_config(args, given, ppo_given, env_given, preset), False
    if args.rewind:
        raise ValueError("--rewind needs --resume: it rewinds the run a resumed checkpoint belongs to")
    from glad_rl.envs.config import make_config

    demo = not args.paper_scale
    cfg = small_demo_config() if demo else TrainConfig()
    stage = given.pop("stage", cfg.stage)
    try:
        cfg.env = make_config(stage, preset or cfg.env.preset, **env_flags, **env_given)
    except ValueError as err:
        raise ValueError(f"--env: {err}") from None
    for k, v in given.items():
        setattr(cfg, k, v)
    cfg.ppo = dataclasses.replace(cfg.ppo, **ppo_given)
    return cfg, demo


def _resumed_config(args: argparse.Namespace, given: dict, ppo_given: dict, env_given: dict,
                    preset: str | None) -> TrainConfig:
    """The resumed checkpoint's config with the flags that may change on a resume."""
    from glad_rl.envs.config import with_overrides
    from glad_rl.training.checkpoint import load_checkpoint
    from glad_rl.training.trained_policy import checkpoint_train_config

    if args.init_from is not None:
        raise ValueError("--init-from cannot be combined with --resume: a resumed run continues its own "
                         "weights")
    if args.paper_scale:
        raise ValueError("--paper-scale cannot be combined with --resume: a resumed run keeps its config")
    try:
        state = load_checkpoint(args.resume, encoder=args.encoder)
    except (FileNotFoundError, ValueError) as err:
        raise ValueError(f"--resume: {err}") from None
    cfg = checkpoint_train_config(state)
    saved_preset = cfg.env.preset
    if preset is not None and preset != saved_preset:
        raise ValueError(f"--preset {preset} conflicts with the resumed run's {saved_preset!r}")
    for k, v in {**given, **ppo_given}.items():
        current = getattr(cfg.ppo if k in PPO_FLAGS else cfg, k, None)
        if k not in (*RESUME_OVERRIDES, "resume", "encoder") and v != current:
            raise ValueError(f"{flag(k)} {spell(v)} conflicts with the resumed run's {spell(current)}; only "
                             f"{', '.join(RESUME_FLAGS)} may change on --resume")
    for k in RESUME_OVERRIDES:
        if k in given:
            setattr(cfg, k, given[k])
    if "out" not in given:
        cfg.out = run_of_checkpoint(args.resume) or new_run_of(args.resume)
    done = int(state["iteration"])
    if cfg.iterations <= done:
        told = f"{'' if 'iterations' in given else 'its '}--iterations {cfg.iterations}"
        raise ValueError(f"--resume {args.resume} is at iteration {done}, so {told} leaves nothing to "
                         f"train; pass --iterations N with N > {done}")
    cfg.resume, cfg.init_from = args.resume, None
    cfg.env = with_overrides(cfg.env, **env_given)
    return cfg
