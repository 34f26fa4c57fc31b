"""Evaluate checkpoints on the test courses: success (Table I) and attention–foothold metrics (Table II).

Protocol (paper, "Unseen Terrain Performance"): per course and seed, ``--instances`` distinct course
instances and ``--robots`` robots in parallel, all starting facing +x with a fixed forward command
(1.0 m/s on a/b, 0.8 m/s on c/d, no lateral or yaw command); success = crossing the finish line,
10 m past the start line, without a fall or non-foot contact within the time limit (default 2 x the
course time at the commanded speed: 20 s on a/b, 25 s on c/d). GLAD-family checkpoints are run at
every K of ``--k`` (changed at inference only, as in Table II). The env is the one the checkpoints were
trained in (they must share it), with the randomisation of ``--env-stage``.

    python recipes/eval_glad.py --checkpoint runs/glad/checkpoints/last.pt --backend warp --device cuda \\
        --out runs/eval                                                        # paper scale, on a GPU
    python recipes/eval_glad.py --checkpoint CKPT --robots 32 --instances 8 --seeds 2 --out runs/eval_cpu
                                                                               # a laptop's CPU (~3.5 GiB)
    python recipes/eval_glad.py --checkpoint CKPT --robots 4 --instances 2 --seeds 1 --courses a \\
        --time-limit 2 --out /tmp/eval                                         # smoke test

On the CPU backend at --env-stage 2 every robot holds its own copy of the MuJoCo model, so memory grows
with --robots: a run the estimate says will not fit this machine is refused before anything is built.
Writes ``success.md`` / ``attention.md`` (markdown tables), ``success.csv`` / ``attention.csv`` and
``results.json`` under ``--out``, again as each course and seed finishes (``meta.runs_done`` of
``meta.runs_total``); an ``--out`` that holds them already is refused unless ``--force``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from glad_rl.cli import DefaultsHelpFormatter, OneLineErrorParser, fail, quiet_warp
from glad_rl.envs.config import COURSE_NAMES
from glad_rl.outputs import FORCE_HELP, refuse_existing
from glad_rl.training.memory import available_memory_bytes

PROG = "glad-eval"
RECIPE = "recipes/eval_glad.py"
#: The files written under --out.
OUTPUTS = ("success.md", "attention.md", "success.csv", "attention.csv", "results.json")


def parse_args(argv: list[str] | None = None, prog: str = PROG) -> argparse.Namespace:
    p = OneLineErrorParser(prog=prog, description=__doc__.split("\n\n")[0],
                           formatter_class=DefaultsHelpFormatter)
    p.add_argument("--checkpoint", nargs="+", required=True, help="one or more PPO checkpoints (.pt)")
    p.add_argument("--label", nargs="*", default=None, help="table row names, one per checkpoint")
    p.add_argument("--backend", default="cpu", choices=("cpu", "warp"),
                   help="physics: cpu (MuJoCo C on threads) or warp (MuJoCo-Warp)")
    p.add_argument("--device", default="cpu", help="torch device: cpu, cuda or cuda:N")
    p.add_argument("--courses", default=",".join(COURSE_NAMES), help="comma-separated test courses")
    p.add_argument("--seeds", type=int, default=5, help="number of evaluation seeds (paper: 5)")
    p.add_argument("--seed-base", type=int, default=0, help="first seed; seeds are seed_base .. +seeds-1")
    p.add_argument("--instances", type=int, default=64, help="course instances per seed (paper: 64)")
    p.add_argument("--robots", type=int, default=512, help="robots in parallel per course (paper: 512)")
    p.add_argument("--k", default=None,
                   help="comma-separated K values for GLAD-family encoders at inference (e.g. 16,32,187); "
                        "default: the K each checkpoint was trained with")
    p.add_argument("--time-limit", type=float, default=None,
                   help="seconds per course for every course (default: 2 x 10 m / commanded vx)")
    p.add_argument("--holes", type=float, default=0.0,
                   help="fraction of map cells knocked out each step and refilled by fill_map_holes")
    p.add_argument("--env-stage", type=int, default=2, choices=(1, 2),
                   help="env randomisation of this training stage (2: noise, drift, pushes, mass, friction)")
    p.add_argument("--no-attention", action="store_true", help="skip the attention–foothold metrics")
    p.add_argument("--out", required=True, help="output directory for the tables")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
    args = p.parse_args(argv)
    args.courses = tuple(c.strip() for c in args.courses.split(",") if c.strip())
    try:
        args.k = None if args.k is None else [int(v) for v in args.k.split(",") if v.strip()]
    except ValueError:
        p.error(f"--k must be comma-separated integers, got {args.k!r}")
    for name in ("seeds", "instances", "robots"):
        if getattr(args, name) < 1:
            p.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    if args.label is not None and len(args.label) != len(args.checkpoint):
        p.error(f"--label needs one name per checkpoint ({len(args.checkpoint)}), got {len(args.label)}")
    return args


def check_args(args: argparse.Namespace, cfg) -> list[dict]:
    """Everything known to fail before the envs are built (ValueError naming the flag): ``--out`` and the
    tables it may already hold (``--force`` overwrites them), the courses (``cfg``, an
    :class:`~glad_rl.eval.courses.EvalConfig`), each checkpoint and this machine's memory. Returns each
    checkpoint's :func:`training_budget`."""
    from glad_rl.eval.memory import check_eval_memory

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a directory; pass a directory")
    refuse_existing("--out", out, [out / name for name in OUTPUTS], args.force)
    cfg.validate()
    budgets = []
    for path in args.checkpoint:
        try:
            budgets.append(training_budget(path))
        except (FileNotFoundError, ValueError) as err:
            raise ValueError(f"--checkpoint: {err}") from None
    if args.device == "cpu":
        check_eval_memory(args.robots, args.instances, args.env_stage, args.backend, available_memory_bytes())
    return budgets


def training_budget(path: str) -> dict:
    """What stands behind a checkpoint: encoder, stage, PPO iterations, robots and steps per iteration."""
    from glad_rl.training.checkpoint import load_checkpoint

    state = load_checkpoint(path)
    cfg = state["config"]
    return {"path": path, "encoder": state["encoder"], "stage": state["stage"],
            "iteration": state["iteration"], "num_envs": cfg.get("num_envs"),
            "steps_per_env": cfg.get("ppo", {}).get("steps_per_env"),
            "backend": cfg.get("backend"), "seed": cfg.get("seed")}


def evaluate_checkpoints(argv: list[str] | None = None, prog: str = PROG) -> dict[str, str]:
    """Run the command; returns the paths of the tables it wrote, by file name."""
    args = parse_args(argv, prog)
    if args.backend == "warp":
        quiet_warp(args.device)
    from glad_rl.envs.config import COURSE_VX, with_stage
    from glad_rl.eval.courses import EvalConfig, default_time_limit, evaluate
    from glad_rl.eval.eval_policies import load_eval_policies, shared_env_config
    from glad_rl.eval.tables import write_tables

    cfg = EvalConfig(courses=args.courses, seeds=tuple(range(args.seed_base, args.seed_base + args.seeds)),
                     time_limit_s=args.time_limit, hole_fraction=args.holes,
                     attention_metrics=not args.no_attention)
    try:
        budgets = check_args(args, cfg)
        policies = load_eval_policies(args.checkpoint, device=args.device, ks=args.k, labels=args.label)
        env_cfg = with_stage(shared_env_config(args.checkpoint), args.env_stage)
    except ValueError as err:
        fail(prog, str(err))

    from glad_rl.envs import make_env  # the env stack is heavy: import once the arguments are valid

    def course_env(course: str, seed: int):
        limit = cfg.time_limit_s or default_time_limit(course)
        return make_env(backend=args.backend, num_envs=args.robots, terrain=course, device=args.device,
                        seed=seed, config=env_cfg, course_seed=seed, course_instances=args.instances,
                        episode_length_s=limit + 1.0)  # the env commands COURSE_VX[course] forward

    meta = {"argv": sys.argv if argv is None else [prog, *argv],
            "checkpoints": budgets,
            "backend": args.backend, "device": args.device,
            "robots": args.robots, "instances": args.instances, "seeds": list(cfg.seeds),
            "env_stage": args.env_stage, "hole_fraction": args.holes,
            "command_vx": {c: COURSE_VX[c] for c in cfg.courses},
            "time_limit_s": {c: cfg.time_limit_s or default_time_limit(c) for c in cfg.courses},
            "success_rule": "base x >= finish_x during the first episode, no fall / non-foot contact / "
                            "termination before, within the time limit",
            "runs_total": len(cfg.courses) * len(cfg.seeds) * len(policies)}

    def write(runs):  # after each course and seed: what has finished is on disk
        return write_tables(runs, args.out, {**meta, "runs_done": len(runs)})

    paths = write(evaluate(policies, course_env, cfg, on_done=write))
    print(paths["success.md"].read_text())
    if not args.no_attention:
        print(paths["attention.md"].read_text())
    return {name: str(p) for name, p in paths.items()}


def main(argv: list[str] | None = None, prog: str = PROG) -> int:
    """The console script ``glad-eval``: 0 once the tables are written (bad input: SystemExit 2)."""
    evaluate_checkpoints(argv, prog)
    return 0


if __name__ == "__main__":
    sys.exit(main())
