"""Train a G1 perceptive-locomotion policy with PPO (paper: "Training Details").

With no flags: a small demo on the CPU (4 envs, 5 iterations, flat ground) that writes runs/demo. --out
must be new, empty, or a run that saved no checkpoint; one that holds a checkpoint is refused (continue it
with --resume, or pick another --out), and so is a run another process is training.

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
total, and a distributed run's checkpoint resumes on any number of ranks. A checkpoint that is not part of
a run (a shipped one, e.g. checkpoints/g1_stand_cpu.pt) starts a new run: in ``--out``, else in a new
folder runs/<its name>. A checkpoint older than the run's newest resumes only with ``--rewind``, which
moves the later checkpoints aside. Logs: ``RUN/logs/scalars/*.csv`` (or TensorBoard under ``RUN/tb``);
plot with ``recipes/plot_training.py RUN ...``. Ctrl-C, SIGINT and SIGTERM stop the run after saving its
last finished iteration (exit status 128 + the signal's number, 130 for Ctrl-C).
"""

from __future__ import annotations

import signal
import sys

PROG = "glad-train"
RECIPE = "recipes/ppo_glad.py"
#: The signal that stopped the run (it sets the exit status), None while none came.
_stopped_by: list[int] = []


def _stop_on_signal(signum, frame) -> None:
    """SIGINT (Ctrl-C, ``timeout -s INT``) and SIGTERM (``timeout``, schedulers, ``kill``) stop the run
    like Ctrl-C: the trainer keeps a checkpoint of the last finished iteration."""
    _stopped_by.append(signum)
    raise KeyboardInterrupt(f"signal {signum}")


def install_stop_handlers() -> None:
    """Explicitly, for SIGINT too: a background job of a shell script inherits SIGINT as ignored, and
    Python then installs no Ctrl-C handler of its own."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _stop_on_signal)


def exit_status(status: str) -> int:
    """0 for a finished run, 128 + the signal's number for one a signal stopped, 1 otherwise."""
    if status == "interrupted":
        return 128 + (_stopped_by[0] if _stopped_by else signal.SIGINT)
    return 0 if status == "done" else 1


def _interrupted(err: BaseException) -> bool:
    """Whether ``err`` is a stop signal's doing: the KeyboardInterrupt it raised, or whatever an import it
    landed in made of it (MuJoCo's start-up turns it into ``ImportError: initialization failed``)."""
    return isinstance(err, KeyboardInterrupt) or (bool(_stopped_by) and isinstance(err, Exception))


def parse_args(argv: list[str] | None = None, prog: str = PROG):
    """The command line (:func:`glad_rl.training.flags.parse_args`)."""
    from glad_rl.commands import describe
    from glad_rl.training import flags

    return flags.parse_args(argv, prog, describe(__doc__, RECIPE, prog))


def train(argv: list[str] | None = None, prog: str = PROG) -> str:
    """Run the command; returns ``"done"``, ``"interrupted"`` or ``"nan"`` (bad flags: SystemExit 2)."""
    _stopped_by.clear()
    install_stop_handlers()  # before the imports: Ctrl-C during them ends in one line too
    try:
        import contextlib

        from glad_rl.training import flags  # noqa: F401  (the imports a stop may land in)
    except BaseException as err:
        if not _interrupted(err):
            raise
        print(f"{prog}: interrupted while starting: nothing saved", file=sys.stderr)
        return "interrupted"
    args = parse_args(argv, prog)
    with contextlib.ExitStack() as owned:  # the locked run directory, the process group
        try:
            trainer, dist = _start(args, owned, prog)
        except BaseException as err:
            if not _interrupted(err):
                raise
            print(f"{prog}: interrupted before training started: nothing saved", file=sys.stderr, flush=True)
            return "interrupted"
        return _run_training(trainer, args, dist, prog)


def main(argv: list[str] | None = None, prog: str = PROG) -> int:
    """The console script ``glad-train``: :func:`train`'s status as the exit status."""
    return exit_status(train(argv, prog))


def _start(args, owned, prog: str):
    """Check every flag, take the run directory, build the trainer and load its checkpoint: everything
    before the first iteration. One line and exit status 2 for anything known to fail."""
    import os

    from glad_rl.cli import fail, plural, quiet_warp
    from glad_rl.training import flags
    from glad_rl.training.preflight import check_config, check_launch
    from glad_rl.training.resume import checkpoint_iteration, rewind_to, run_of_checkpoint
    from glad_rl.training.run_dir import RunDirectory

    try:
        cfg, demo = flags.config_from_args(args)
        check_launch(prog, args.distributed, args.paper_scale, args.backend is not None, cfg)
        check_config(cfg)
        writes = not args.distributed or os.environ["RANK"] == "0"  # rank 0 alone writes into the run
        if writes and cfg.resume and args.out is None and run_of_checkpoint(cfg.resume) is None:
            print(f"{cfg.resume} is not part of a run: resuming it as a new run in {cfg.out}", flush=True)
        if writes:
            owned.enter_context(RunDirectory(cfg.out))
        if writes and cfg.resume:
            done = rewind_to(cfg.out, cfg.resume, checkpoint_iteration(cfg.resume), args.rewind)
            if done:
                print(f"resuming {cfg.resume}: {done}", flush=True)
    except ValueError as err:
        fail(prog, str(err))
    if cfg.backend == "warp":
        quiet_warp(cfg.device)
    from glad_rl.training import Distributed, build_trainer, init_distributed

    dist = init_distributed(cfg.device) if args.distributed else Distributed()
    owned.callback(dist.close)
    if demo and dist.is_main:
        print(f"Small CPU demo ({plural(cfg.num_envs, 'env')}, {plural(cfg.iterations, 'iteration')}, "
              f"terrain {flags.spell(cfg.terrain)}) into {cfg.out}; paper scale: --paper-scale --backend "
              "warp --device cuda (see --help).")
    if args.paper_scale and cfg.device == "cpu" and dist.is_main:
        print(f"Paper scale on the CPU: {plural(cfg.num_envs, 'env')} on the {cfg.backend} backend, "
              f"{cfg.num_envs * cfg.ppo.steps_per_env:,} env steps per iteration; the progress bar shows "
              "the time per iteration after the first.", flush=True)
    if cfg.env.compile_math and dist.is_main:
        print(flags.COMPILE_MATH_NOTE, flush=True)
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
    return trainer, dist


def _run_training(trainer, args, dist, prog: str) -> str:
    from glad_rl.cli import plural
    from glad_rl.training.resume import checkpoint_iteration

    try:
        status = trainer.train(progress=not args.no_progress)
    except KeyboardInterrupt:  # a second Ctrl-C while the first one's checkpoint was being written
        last = trainer.last_path
        kept = f"{last} (iteration {checkpoint_iteration(last)}) is the newest complete checkpoint" \
            if last.is_file() else "nothing saved"
        print(f"{prog}: interrupted again while writing the checkpoint: {kept}", file=sys.stderr, flush=True)
        return "interrupted"
    if dist.is_main and status == "done":  # the trainer has said what an interrupt or a NaN saved
        print(f"done: {plural(trainer.iteration, 'iteration')}, checkpoint {trainer.last_path}")
    return status


if __name__ == "__main__":
    sys.exit(main())
