"""Turn a training checkpoint into a shipped one: optimiser state stripped, plus a provenance sidecar.

    python recipes/ship_checkpoint.py --checkpoint RUN/checkpoints/last.pt --run RUN --name glad_s1_flat \\
        --card "NVIDIA H100 80GB HBM3" --command "python recipes/ppo_glad.py ..." --walk runs/walk/walk.json

Writes ``checkpoints/<name>.pt`` (loadable by ``glad_rl.training.load_policy``,
``recipes/eval_glad.py``, ``recipes/export_policy.py`` and ``--init-from``; no optimiser moments, so a
``--resume`` of it restarts Adam's) and ``checkpoints/<name>.json``: commit, command(s), iterations,
env steps, training wall time (the run's logged ``iteration_time_s``, also as ``train_minutes``), the
machine (``--card``, else this machine's CPU and core count), and the quality-check numbers of ``--walk``
(a ``recipes/eval_walk.py`` ``walk.json``) and ``--stand`` (a ``recipes/eval_stand.py`` JSON) when given.
A checkpoint trained as a chain of GPU jobs (``recipes/chain_piece.py``) takes ``--chain`` instead of
``--run``: each chain's provenance JSON, oldest first (a chain started ``--init-from`` another's checkpoint
follows it), goes into the sidecar under ``chains``; the wall time is the last chain's, ``total`` sums
iterations, env steps and wall time over all of them, and the pieces' commands are the commands.
Either file existing already is refused unless ``--force``.
"""

from __future__ import annotations

import csv
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

from glad_rl.cli import OneLineErrorParser, error
from glad_rl.outputs import FORCE_HELP, refuse_existing

PROG = "ship_checkpoint.py"
MAX_BYTES = 8 * 2**20  # the repository's limit for a shipped checkpoint


def logged_sum(run: Path, name: str, through: int | None = None) -> float | None:
    """Sum of the run's logged scalar ``name`` (``iteration,value`` rows under a header row) over the
    iterations up to ``through`` (None: all), an iteration logged twice (a resumed run) counted once with
    its last value; None without the file."""
    path = run / "logs" / "scalars" / f"{name}.csv"
    if not path.is_file():
        return None
    with path.open() as f:
        rows = [row for row in csv.reader(f) if len(row) == 2 and row[0] != "iteration"]
    values = {int(i): float(v) for i, v in rows}
    return sum(v for i, v in values.items() if through is None or i <= through)


def git_commit() -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
                              cwd=Path(__file__).resolve().parents[1]).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def this_machine() -> str:
    """This machine's CPU model and core count, e.g. ``"Intel(R) Xeon(R) Processor @ 2.00GHz, 2 cores"``."""
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            names = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
        model = names[0] if names else model
    except OSError:
        pass  # no /proc (not Linux): platform's name stays
    return f"{model}, {os.cpu_count()} cores"


def read_chains(paths: list[str], iterations: int) -> list[dict]:
    """The chains' provenance JSONs, oldest first; the last is the checkpoint's own (``iterations`` long),
    each later one started ``--init-from`` a checkpoint. Raises ValueError naming the file that is not."""
    chains = []
    for i, name in enumerate(paths):
        try:
            chain = json.loads(Path(name).read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise ValueError(f"--chain {name}: not a readable chain JSON ({err})") from None
        if not isinstance(chain, dict) or not chain.get("pieces"):
            raise ValueError(f"--chain {name}: no pieces (not a recipes/chain_piece.py JSON)")
        if i > 0 and not chain.get("init_from"):
            raise ValueError(f"--chain {name}: trained from scratch, so it does not follow {paths[i - 1]}")
        chains.append(chain)
    if chains and chains[-1]["iterations"] != iterations:
        raise ValueError(f"--chain {paths[-1]}: ends at iteration {chains[-1]['iterations']}, the checkpoint "
                         f"is at {iterations}")
    return chains


def main(argv: list[str] | None = None) -> int:
    p = OneLineErrorParser(prog=PROG, description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, help="training checkpoint (.pt)")
    p.add_argument("--name", required=True, help="shipped file stem, e.g. glad_s1_flat")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--run", default=None, help="the run directory (its logs give the wall time)")
    src.add_argument("--chain", action="append", default=[],
                     help="a chain's provenance JSON (checkpoints/wip/<name>.json), oldest first "
                          "(repeatable)")
    p.add_argument("--command", action="append", default=[], help="a command that made it (repeatable)")
    p.add_argument("--card", default=None, help="the accelerator it trained on")
    p.add_argument("--walk", default=None, help="walk.json of recipes/eval_walk.py on this checkpoint")
    p.add_argument("--stand", default=None, help="the JSON of recipes/eval_stand.py on this checkpoint")
    p.add_argument("--note", default=None, help="free text for the sidecar")
    p.add_argument("--out", default="checkpoints", help="output directory")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
    args = p.parse_args(argv)
    out = Path(args.out)
    try:
        refuse_existing("--name", args.name, [out / f"{args.name}.pt", out / f"{args.name}.json"], args.force)
    except ValueError as err:
        return error(PROG, str(err))

    from glad_rl.training.checkpoint import load_checkpoint, save_checkpoint

    try:
        state = load_checkpoint(args.checkpoint)
    except (ValueError, FileNotFoundError) as err:
        return error(PROG, str(err))
    cfg = state["config"]
    iterations = int(state["iteration"])
    try:
        chains = read_chains(args.chain, iterations)
    except ValueError as err:
        return error(PROG, str(err))
    opt = state["optimizer"]
    state["optimizer"] = {"state": {}, "param_groups": opt["param_groups"]}  # Adam moments dropped
    # Written beside the target and moved over it only once it fits, so a refusal leaves what was there.
    part = save_checkpoint({k: v for k, v in state.items() if k not in ("format", "version")},
                           out / f"{args.name}.part.pt")
    size = part.stat().st_size
    if size > MAX_BYTES:
        part.unlink()
        return error(PROG, f"{out / args.name}.pt would be {size / 2**20:.1f} MB, over the "
                           f"{MAX_BYTES / 2**20:.0f} MB limit")
    path = part.replace(out / f"{args.name}.pt")
    run = Path(args.run) if args.run else None
    wall = logged_sum(run, "iteration_time_s", through=iterations) if run else None
    commands = args.command
    if chains:
        wall = sum(piece["wall_time_s"] for piece in chains[-1]["pieces"])
        commands = commands or [piece["command"] for chain in chains for piece in chain["pieces"]]
    meta = {
        "name": args.name, "file": path.name, "bytes": size, "commit": git_commit(),
        "commands": commands, "encoder": state["encoder"], "stage": state["stage"],
        "iterations": iterations,
        "env_steps": iterations * cfg["num_envs"] * cfg["ppo"]["steps_per_env"],
        "num_envs": cfg["num_envs"], "terrain": cfg["terrain"], "env_config": state["env_config"],
        "seed": cfg["seed"], "train_wall_time_s": wall,
        "train_minutes": None if wall is None else round(wall / 60, 1),
        "card": args.card, "machine": args.card or this_machine(), "shipped": time.strftime("%Y-%m-%d"),
        "note": args.note,
        "walk_check": json.loads(Path(args.walk).read_text()) if args.walk else None,
        "stand_check": json.loads(Path(args.stand).read_text()) if args.stand else None,
    }
    if chains:
        meta["chains"] = chains
        meta["total"] = {key: sum(chain[key] for chain in chains) for key in ("iterations", "env_steps")}
        meta["total"]["train_wall_time_s"] = round(sum(piece["wall_time_s"] for chain in chains
                                                      for piece in chain["pieces"]), 1)
    sidecar = path.with_suffix(".json")
    sidecar.write_text(json.dumps(meta, indent=2) + "\n")
    print(f"wrote {path} ({size / 2**20:.1f} MB) and {sidecar}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
