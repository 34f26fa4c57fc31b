"""Fold one piece of a training chain (one time-limited GPU job of ``recipes/train_on_device.sh``) into the
repository.

    python recipes/chain_piece.py --name walk_flat --piece OUT_DIR --card "NVIDIA H100 80GB HBM3" \\
        --command "RESUME_FROM=checkpoints/wip/walk_flat.pt bash recipes/train_on_device.sh ..."

``OUT_DIR`` holds what the piece brought back: ``last.pt`` (the full resumable checkpoint) and ``logs.tgz``
(the run's CSV scalars). Writes, under ``checkpoints/wip/``:

- ``<name>.pt``: the checkpoint, optimiser included (refused over 8 MB);
- ``<name>.json``: the chain's provenance, one entry per piece (commit, command, iterations from/to, env
  steps, wall time from the logged ``iteration_time_s``, the whole job's seconds from ``train.log``'s last
  "exited ... after S s" line (``job_s``: the trainer's start and warp's kernel compile included; null
  without a ``train.log``), card, date (``last.pt``'s modification time: when the piece saved it), and
  the last logged tracking error, episode length and fall rate), and the checkpoint the chain started from
  (``init_from``: the ``--init-from`` of its first piece, a path in the tree of that piece's commit; null
  from scratch);
- ``<name>_curves.csv``: the chain's training curves, one row per iteration (a piece's rows replace any
  it repeats);

and the plot of those curves, ``docs/img/<name>_chain.png``. The next piece resumes the chain with
``RESUME_FROM=checkpoints/wip/<name>.pt``.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
import shutil
import sys
import tarfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ship_checkpoint import MAX_BYTES, git_commit  # noqa: E402

from glad_rl.cli import OneLineErrorParser, error  # noqa: E402

PROG = "chain_piece.py"
ROOT = Path(__file__).resolve().parents[1]
#: The curves kept per iteration (CSV scalars of recipes/ppo_glad.py).
CURVES = ("lin_vel_error", "yaw_rate_error", "episode_length", "fall_rate", "terrain_level", "command_vx_max",
          "lr", "kl", "iteration_time_s", "env_steps_per_s", "reward_per_step")


def read_logged(logs_tgz: Path) -> dict[str, dict[int, float]]:
    """Scalar name -> {iteration: value} out of a ``logs.tgz`` (``logs/scalars/<name>.csv``: ``step,value``
    rows; a header row, if any, is skipped)."""
    out: dict[str, dict[int, float]] = {}
    with tarfile.open(logs_tgz) as tar:
        for member in tar.getmembers():
            path = Path(member.name)
            if not member.isfile() or path.parent.name != "scalars" or path.suffix != ".csv":
                continue
            rows = csv.reader(io.TextIOWrapper(tar.extractfile(member), encoding="utf-8"))
            values = {}
            for row in rows:
                try:
                    values[int(float(row[0]))] = float(row[1])
                except (ValueError, IndexError):
                    continue
            out[path.stem] = values
    return out


def job_seconds(train_log: Path) -> float | None:
    """Seconds of the piece's training job: the last ``ppo_glad.py exited with RC after S s`` line that
    ``recipes/train_on_device.sh`` writes to ``train.log``; None without the file or the line."""
    if not train_log.is_file():
        return None
    found = re.findall(r"^ppo_glad\.py exited with -?\d+ after (\d+) s$", train_log.read_text(), re.M)
    return float(found[-1]) if found else None


def merge_curves(path: Path, logged: dict[str, dict[int, float]]) -> list[dict[str, float]]:
    """The chain's curves at ``path`` with this piece's iterations written over them; rows by iteration."""
    rows: dict[int, dict[str, float]] = {}
    if path.is_file():
        with path.open() as f:
            for row in csv.DictReader(f):
                rows[int(row["iteration"])] = {k: float(v) for k, v in row.items() if k != "iteration" and v}
    for name in CURVES:
        for it, value in logged.get(name, {}).items():
            rows.setdefault(it, {})[name] = value
    merged = [{"iteration": it, **rows[it]} for it in sorted(rows)]
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["iteration", *CURVES])
        writer.writeheader()
        writer.writerows(merged)
    return merged


def last_finite(rows: list[dict[str, float]], name: str) -> float | None:
    for row in reversed(rows):
        value = row.get(name)
        if value is not None and math.isfinite(value):
            return value
    return None


def plot_curves(rows: list[dict[str, float]], out: Path, title: str) -> Path:
    """The chain's curves (velocity and yaw-rate tracking errors, episode length, fall rate, terrain level,
    learning rate, iteration time) against the iteration, one panel each."""
    from plot_training import plot_panels

    panels = ("lin_vel_error", "yaw_rate_error", "episode_length", "fall_rate", "terrain_level", "lr",
              "iteration_time_s")
    series = {}
    for name in panels:
        pts = [(int(r["iteration"]), r[name]) for r in rows if name in r and math.isfinite(r[name])]
        series[name] = ([i for i, _ in pts], [v for _, v in pts])
    return plot_panels({"chain": series}, panels, out, title=title, log_y=("lr",))


def main(argv: list[str] | None = None) -> int:
    p = OneLineErrorParser(prog=PROG, description=__doc__.split("\n\n")[0])
    p.add_argument("--name", required=True, help="chain name, e.g. walk_flat")
    p.add_argument("--piece", required=True, type=Path, help="folder of the piece's last.pt and logs.tgz")
    p.add_argument("--command", required=True, help="the command of this piece")
    p.add_argument("--card", required=True, help="the accelerator it ran on")
    p.add_argument("--wip", type=Path, default=ROOT / "checkpoints" / "wip", help="chain directory")
    p.add_argument("--plot", type=Path, default=None, help="curves PNG (default docs/img/<name>_chain.png)")
    args = p.parse_args(argv)

    from glad_rl.training.checkpoint import load_checkpoint

    ckpt, logs = args.piece / "last.pt", args.piece / "logs.tgz"
    for path in (ckpt, logs):
        if not path.is_file():
            return error(PROG, f"{path} not found (the call brings back last.pt and logs.tgz)")
    size = ckpt.stat().st_size
    if size > MAX_BYTES:
        return error(PROG, f"{ckpt} is {size / 2**20:.1f} MB, over the {MAX_BYTES / 2**20:.0f} MB limit")
    try:
        state = load_checkpoint(ckpt)
    except ValueError as err:
        return error(PROG, str(err))
    args.wip.mkdir(parents=True, exist_ok=True)
    meta_path = args.wip / f"{args.name}.json"
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {"name": args.name, "pieces": []}
    cfg = state["config"]
    if not meta["pieces"]:
        meta["init_from"] = cfg.get("init_from")
    start = meta["pieces"][-1]["iteration_to"] if meta["pieces"] else 0
    end = int(state["iteration"])
    if end <= start:
        return error(PROG, f"{ckpt} is at iteration {end}, not past the chain's {start}")
    logged = read_logged(logs)
    rows = merge_curves(args.wip / f"{args.name}_curves.csv", logged)
    times = logged.get("iteration_time_s", {})
    meta["pieces"].append({
        "commit": git_commit(), "command": args.command, "card": args.card,
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(ckpt.stat().st_mtime)),
        "iteration_from": start, "iteration_to": end,
        "env_steps": (end - start) * cfg["num_envs"] * cfg["ppo"]["steps_per_env"],
        "wall_time_s": round(sum(v for it, v in times.items() if start < it <= end), 1),
        "job_s": job_seconds(args.piece / "train.log"),
        "last": {k: last_finite(rows, k) for k in ("lin_vel_error", "episode_length", "fall_rate")},
    })
    meta.update(encoder=state["encoder"], stage=state["stage"], num_envs=cfg["num_envs"],
                env_config=state["env_config"], iterations=end,
                env_steps=sum(piece["env_steps"] for piece in meta["pieces"]))
    shutil.copyfile(ckpt, args.wip / f"{args.name}.pt")
    meta_path.write_text(json.dumps(meta, indent=2) + "\n")
    plot = args.plot or ROOT / "docs" / "img" / f"{args.name}_chain.png"
    plot_curves(rows, plot, f"{args.name}: {end} iterations, {meta['env_steps'] / 1e6:.1f} M env steps")
    print(f"chain {args.name}: iterations {start} -> {end}; wrote {args.wip / args.name}.pt/.json, {plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
