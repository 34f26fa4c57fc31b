"""Train a G1 perceptive-locomotion policy with PPO (paper: "Training Details").

With no flags: a small demo on the CPU (4 envs, 5 iterations, flat ground) that writes runs/demo. A run
directory that already holds a checkpoint is refused: continue it with --resume, or pick another --out.

Paper scale on one GPU (4096 envs, 10,000 iterations per stage, seed 42), stage 1 then stage 2:

    python recipes/ppo_glad.py --paper-scale --backend warp --device cuda --encoder glad --stage 1 \\
        --out runs/glad_s1
    python recipes/ppo_glad.py --paper-scale --backend warp --device cuda --encoder glad --stage 2 \\
        --init-from runs/glad_s1/checkpoints/last.pt --out runs/glad_s2

Several GPUs of a host (one process per GPU, ``--num-envs`` per GPU; NCCL, or gloo with ``--device cpu``):

    torchrun --standalone --nproc-per-node 2 recipes/ppo_glad.py --distributed --paper-scale \\
        --backend warp --device cuda --out runs/glad_s1

Continue an interrupted run exactly with ``--resume RUN/checkpoints/last.pt``: it writes into RUN (the
folder above the checkpoint's ``checkpoints/``) unless ``--out`` is given, ``--iterations`` is the run's
total, and a distributed run's checkpoint resumes on any number of ranks. Logs:
``RUN/logs/scalars/*.csv`` (or TensorBoard under ``RUN/tb``); plot with ``recipes/plot_training.py RUN ...``.
Ctrl-C, SIGINT and SIGTERM stop the run after saving its last finished iteration (exit status 128 + the
signal's number, 130 for Ctrl-C).
"""

from __future__ import annotations

import signal
import sys

PROG = "ppo_glad.py"
#: The signal that stopped the run (it sets the exit status), None while none came.
_stopped_by: list[int] = []


def _stop_on_signal(signum, frame) -> None:
    """SIGINT (Ctrl-C, ``timeout -s INT``) and SIGTERM (``timeout``, schedulers, ``kill``) stop the run
    like Ctrl-C: the trainer keeps a checkpoint of the last finished iteration."""
    _stopped_by.append(signum)
    raise KeyboardInterrupt(f"signal {signum}")


def _install_stop_handlers() -> None:
    """Explicitly, for SIGINT too: a background job of a shell script inherits SIGINT as ignored, and
    Python then installs no Ctrl-C handler of its own."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _stop_on_signal)


def _exit_status(status: str) -> int:
    """0 for a finished run, 128 + the signal's number for one a signal stopped, 1 otherwise."""
    if status == "interrupted":
        return 128 + (_stopped_by[0] if _stopped_by else signal.SIGINT)
    return 0 if status == "done" else 1


if __name__ == "__main__":
    _install_stop_handlers()  # before the imports: Ctrl-C during them ends in one line too

try:
    import argparse
    import contextlib
    import dataclasses
    import os
    import shutil
    import tempfile
    from pathlib import Path

    from glad_rl.cli import OneLineErrorParser, fail, parse_bool, plural, quiet_warp
    from glad_rl.collectors import COLLECTORS
    from glad_rl.envs.backends import BACKEND_NAMES
    from glad_rl.envs.config import COURSE_NAMES, ENV_PRESETS
    from glad_rl.modules import ENCODER_NAMES
    from glad_rl.training.config import LOGGER_NAMES, ConfigError, PPOConfig, TrainConfig, small_demo_config
except KeyboardInterrupt:
    if __name__ != "__main__":
        raise
    print(f"{PROG}: interrupted while starting: nothing saved", file=sys.stderr)
    sys.exit(_exit_status("interrupted"))

# TrainConfig fields that may differ from the checkpoint's config when resuming (they do not change the
# numbers); --compile-math (an env option, a speed knob) may change too.
RESUME_OVERRIDES = ("iterations", "out", "checkpoint_every", "keep_last", "keep_every", "logger")
#: The flags a resume may change, as --help, the errors and the README list them.
RESUME_FLAGS = (*("--" + name.replace("_", "-") for name in RESUME_OVERRIDES), "--compile-math")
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
                   help="start from the paper's settings, not the demo's (the --paper-scale values below); "
                        "needs an explicit --backend")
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
                   help="the env config's preset (glad_rl.envs.config.ENV_PRESETS): paper (legged_gym "
                        "terms), walk (mjlab's G1 velocity task) or stand (walk, every command zero) "
                        "(default paper)")
    p.add_argument("--iterations", type=int,
                   help=f"total PPO iterations of the run {_defaults('iterations')}")
    p.add_argument("--seed", type=int, help=f"seed of everything random {_defaults('seed')}")
    p.add_argument("--out", type=str,
                   help="run directory (logs, checkpoints); one holding a checkpoint is refused; with "
                        f"--resume default: the checkpoint's own run {_defaults('out')}")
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
                   help=f"checkpoint of the run to continue; only {', '.join(RESUME_FLAGS)} may change")
    p.add_argument("--exact-resume", action="store_true", default=None,
                   help="restart all episodes after each checkpoint so --resume continues bit-exactly "
                        "(default off: episodes run on; a resumed run is exact except for fresh episodes)")
    p.add_argument("--compile-math", action="store_true", default=None,
                   help="torch.compile the env's step math (EnvConfig.compile_math): faster env steps after "
                        "a compile before the first one; docs/BENCHMARKS.md has both (default off)")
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
    from glad_rl.envs.config import make_config, with_overrides
    from glad_rl.training.checkpoint import load_checkpoint
    from glad_rl.training.trained_policy import checkpoint_train_config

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
        cfg = checkpoint_train_config(state)
        saved_preset = cfg.env.preset
        if preset is not None and preset != saved_preset:
            raise ValueError(f"--preset {preset} conflicts with the resumed run's {saved_preset!r}")
        for k, v in {**given, **ppo_given}.items():
            current = getattr(cfg.ppo if k in PPO_FLAGS else cfg, k, None)
            if k not in (*RESUME_OVERRIDES, "resume", "encoder") and v != current:
                raise ValueError(f"{_flag(k)} {_spell(v)} conflicts with the resumed run's "
                                 f"{_spell(current)}; only {', '.join(RESUME_FLAGS)} may change on --resume")
        for k in RESUME_OVERRIDES:
            if k in given:
                setattr(cfg, k, given[k])
        if "out" not in given:
            cfg.out = run_of_checkpoint(args.resume)
        done = int(state["iteration"])
        if cfg.iterations <= done:
            told = f"{'' if 'iterations' in given else 'its '}--iterations {cfg.iterations}"
            raise ValueError(f"--resume {args.resume} is at iteration {done}, so {told} leaves nothing to "
                             f"train; pass --iterations N with N > {done}")
        cfg.resume, cfg.init_from = args.resume, None
        cfg.env = with_overrides(cfg.env, **env_given)
        return cfg, False
    demo = not args.paper_scale
    cfg = small_demo_config() if demo else TrainConfig()
    cfg.env = make_config(given.pop("stage", cfg.stage), preset or cfg.env.preset, **env_given)
    for k, v in given.items():
        setattr(cfg, k, v)
    cfg.ppo = dataclasses.replace(cfg.ppo, **ppo_given)
    return cfg, demo


def run_of_checkpoint(path: str) -> str:
    """The run directory a checkpoint belongs to: the folder above its ``checkpoints/``."""
    p = Path(path)
    if p.resolve().parent.name != "checkpoints":
        raise ValueError(f"--resume {path} is not inside a run's checkpoints/ folder, so its run directory "
                         "is unknown; pass --out RUN_DIR")
    return str(p.parent.parent if p.parent.name == "checkpoints" else p.resolve().parent.parent)


def _checkpoints_in(out: Path) -> Path | None:
    """A checkpoint file of ``out``'s ``checkpoints/`` (last.pt, or an iteration's), or None."""
    from glad_rl.training.checkpoint import checkpoint_dir, last_checkpoint_path

    last = last_checkpoint_path(out)
    if last.is_file():
        return last
    return next(iter(sorted(checkpoint_dir(out).glob("iter_*.pt"))), None)


def _check_out(out: Path) -> None:
    """``--out`` is a directory this process may create and write into (checked by making and removing a
    temporary folder in it or in its nearest existing parent)."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a directory; pass a directory")
    existing = next(p for p in (out.absolute(), *out.absolute().parents) if p.exists())
    if not existing.is_dir():
        raise ValueError(f"--out {out}: {existing} is a file, not a directory; pass another --out")
    try:
        tempfile.TemporaryDirectory(dir=existing, prefix=".ppo_glad_probe_").cleanup()
    except OSError as err:
        raise ValueError(f"--out {out}: cannot write into {existing} ({err.strerror or err})") from None


def check_config(cfg: TrainConfig) -> None:
    """Everything that can be known to fail before the env is built: raises ValueError naming the flag.

    Field values (:meth:`TrainConfig.validate`), the ``--init-from`` checkpoint (exists, same encoder),
    the ``--out`` directory (a writable directory holding no other run's checkpoint: resuming writes into
    the run's own), the ``--logger``'s package, the ``--device``, that the warp backend's packages import,
    and that the run fits this machine's memory (:func:`check_memory`).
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
    _check_out(out)
    written = _checkpoints_in(out)
    own = cfg.resume is not None and Path(cfg.resume).resolve().parent.parent == out.resolve()
    if written is not None and not own:
        last = last_checkpoint_path(out)
        hint = f"continue it with --resume {last} --iterations N, or " if last.is_file() else ""
        raise ValueError(f"--out {out} already holds a run ({written}); {hint}pass another --out")
    if cfg.logger == "tensorboard" and not _importable("tensorboard"):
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
        check_memory(cfg, available_memory_bytes())


def _importable(name: str) -> bool:
    import importlib.util

    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):  # ValueError: a module in sys.modules without a spec (or None)
        return False


# Host memory of a CPU run: the model behind check_memory, fitted to peak resident sizes of the CPU
# backend on flat ground (docs/BENCHMARKS.md). The peak is GAE's critic pass over the whole rollout, so it
# grows with num_envs x steps_per_env and not with the minibatch size or the encoder.
MEMORY_BASE_BYTES = 0.8 * 2**30  # Python, torch, MuJoCo, the networks
MEMORY_PER_ENV_BYTES = 0.95 * 2**20  # each env's physics and observation buffers
MEMORY_PER_SAMPLE_BYTES = 360 * 2**10  # each stored env step, and GAE's pass over it


def memory_estimate_bytes(num_envs: int, steps_per_env: int) -> float:
    """Estimated peak host memory of a CPU run of ``num_envs`` envs and ``steps_per_env`` steps each."""
    per_env = MEMORY_PER_ENV_BYTES + steps_per_env * MEMORY_PER_SAMPLE_BYTES
    return MEMORY_BASE_BYTES + num_envs * per_env


def available_memory_bytes() -> int | None:
    """``MemAvailable`` of ``/proc/meminfo`` (Linux), None where it cannot be read."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def check_memory(cfg: TrainConfig, available: int | None) -> None:
    """ValueError naming ``--num-envs`` when the run's estimated peak (:func:`memory_estimate_bytes`)
    exceeds ``available`` bytes of host memory (None: unknown, not checked)."""
    if available is None:
        return
    steps = cfg.ppo.steps_per_env
    need = memory_estimate_bytes(cfg.num_envs, steps)
    if need <= available:
        return
    per_env = memory_estimate_bytes(1, steps) - MEMORY_BASE_BYTES
    fits = max(0, int((available - MEMORY_BASE_BYTES) // per_env))
    gib = 2**30
    raise ValueError(f"--num-envs {cfg.num_envs} needs about {need / gib:.1f} GiB of memory at "
                     f"--steps-per-env {steps} (an estimate), but {available / gib:.1f} GiB is available "
                     f"here; about {fits} envs fit")


def check_launch(args: argparse.Namespace, cfg: TrainConfig) -> None:
    """How the process was started: ``--distributed`` under torchrun, ``--paper-scale`` with a backend
    chosen on purpose. Raises ValueError naming the flag."""
    if args.distributed:
        from glad_rl.training.distributed import TORCHRUN_VARS

        missing = [v for v in TORCHRUN_VARS if v not in os.environ]
        if missing:
            raise ValueError(f"--distributed: this process was not started by torchrun (no "
                             f"{', '.join(missing)} in its environment); launch it with torchrun "
                             f"--nproc-per-node N recipes/{PROG} --distributed ..., or drop --distributed")
    if args.paper_scale and args.backend is None:
        import torch

        where = ("torch sees a GPU here: pass --backend warp --device cuda" if torch.cuda.is_available()
                 else "torch sees no GPU here: pass --backend warp --device cuda on a GPU machine")
        raise ValueError(f"--paper-scale without --backend would run {plural(cfg.num_envs, 'env')} on the "
                         f"{cfg.backend} backend on {cfg.device}; {where}, or --backend cpu to run them on "
                         "this CPU anyway")


def _missing_dirs(out: Path) -> list[Path]:
    """``out`` and those of its parents that do not exist yet, innermost first."""
    return [p for p in (out, *out.parents) if not p.exists()]


def _discard_empty_run(out: Path, created: list[Path]) -> None:
    """A run that saved no checkpoint leaves nothing behind: its logs go, and the folders it created."""
    if _checkpoints_in(out) is not None:
        return
    for sub in ("logs", "tb"):
        shutil.rmtree(out / sub, ignore_errors=True)
    with contextlib.suppress(OSError):  # a checkpoints/ whose first write was cut short; kept if not empty
        (out / "checkpoints").rmdir()
    for p in created:
        try:
            p.rmdir()
        except OSError:  # not empty (something else lives there) or gone
            break


def _clear_stale_logs(out: Path) -> None:
    """The logs of an earlier run in ``out`` that saved no checkpoint (killed before its first one): gone,
    so the new run's logs do not continue them."""
    stale = [out / sub for sub in ("logs", "tb") if (out / sub).exists()]
    if stale and _checkpoints_in(out) is None:
        print(f"{out} holds no checkpoint: removing the logs an earlier run left there "
              f"({', '.join(p.name + '/' for p in stale)})", flush=True)
        for p in stale:
            shutil.rmtree(p, ignore_errors=True)


def main(argv: list[str] | None = None) -> str:
    """Run the recipe; returns ``"done"``, ``"interrupted"`` or ``"nan"`` (bad flags: SystemExit 2)."""
    args = parse_args(argv)
    _install_stop_handlers()
    try:
        try:
            cfg, demo = config_from_args(args)
            check_launch(args, cfg)
            check_config(cfg)
        except ValueError as err:
            fail(PROG, str(err))
        return _train(args, cfg, demo)
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted before training started: nothing saved", file=sys.stderr, flush=True)
        return "interrupted"


def _train(args: argparse.Namespace, cfg: TrainConfig, demo: bool) -> str:
    if cfg.backend == "warp":
        quiet_warp()
    from glad_rl.training import Distributed, build_trainer, init_distributed

    dist = init_distributed(cfg.device) if args.distributed else Distributed()
    out = Path(cfg.out)
    created = _missing_dirs(out)
    if dist.is_main:
        _clear_stale_logs(out)
    try:
        if demo and dist.is_main:
            print(f"Small CPU demo ({plural(cfg.num_envs, 'env')}, {plural(cfg.iterations, 'iteration')}, "
                  f"terrain {_spell(cfg.terrain)}) into {cfg.out}; paper scale: --paper-scale --backend warp "
                  "--device cuda (see --help).")
        if args.paper_scale and cfg.device == "cpu" and dist.is_main:
            print(f"Paper scale on the CPU: {plural(cfg.num_envs, 'env')} on the {cfg.backend} backend, "
                  f"{cfg.num_envs * cfg.ppo.steps_per_env:,} env steps per iteration; the progress bar shows "
                  "the time per iteration after the first.", flush=True)
        trainer = build_trainer(cfg, dist=dist)
        if dist.active:
            # A rank cannot leave mid-iteration (the others would wait in a collective): Ctrl-C and SIGTERM
            # ask for a stop, and all ranks stop together after the iteration, with a checkpoint.
            def ask_stop(signum, frame):
                _stopped_by.append(signum)
                trainer.request_stop()

            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, ask_stop)
        if cfg.resume:
            trainer.resume(cfg.resume)
            if dist.is_main:
                print(f"resumed {cfg.resume} at iteration {trainer.iteration}; training to iteration "
                      f"{cfg.iterations} into {cfg.out}", flush=True)
        elif cfg.init_from:
            trainer.init_from(cfg.init_from)
        if trainer.logger is not None:
            trainer.logger.log_hparams({k: str(v) for k, v in cfg.to_dict().items()})
        return _run_training(trainer, args, dist)
    finally:
        if dist.is_main:
            _discard_empty_run(out, created)
        dist.close()


def _run_training(trainer, args: argparse.Namespace, dist) -> str:
    try:
        status = trainer.train(progress=not args.no_progress)
    except KeyboardInterrupt:  # a second Ctrl-C while the first one's checkpoint was being written
        last = trainer.last_path
        kept = f"{last} (iteration {_iteration_of(last)}) is the newest complete checkpoint" \
            if last.is_file() else "nothing saved"
        print(f"{PROG}: interrupted again while writing the checkpoint: {kept}", file=sys.stderr, flush=True)
        return "interrupted"
    if dist.is_main and status == "done":  # the trainer has said what an interrupt or a NaN saved
        print(f"done: {plural(trainer.iteration, 'iteration')}, checkpoint {trainer.last_path}")
    return status


def _iteration_of(path: Path) -> int | str:
    from glad_rl.training.checkpoint import load_checkpoint

    try:
        return load_checkpoint(path)["iteration"]
    except (ValueError, OSError):
        return "unknown"


if __name__ == "__main__":
    sys.exit(_exit_status(main()))
