"""Fold the outputs of ``benchmarks/gpu_suite.sh`` into one summary JSON (``benchmarks/results/``).

    python benchmarks/summarize_gpu.py SUITE_OUT_DIR --out benchmarks/results/2026-12-20_H100.json

Reads ``SUITE_OUT_DIR/ppo_<path>_<envs>/ppo_iteration.json`` (one PPO iteration per encoder),
``SUITE_OUT_DIR/env_<path>_<envs>/env_gpu.json`` (env vs raw physics) and
``SUITE_OUT_DIR/encoders/encoders.json``, with ``<path>`` ``old`` (torchrl's Collector, generic reset,
action check, fp32) or ``new`` (lean collector, fused reset, bf16 encoders). Top-level keys, for the
new path at the first env count: ``card``, ``date``, ``commit``, ``num_envs``, ``ppo_iteration_s``,
``collect_s``, ``update_s``, ``env_steps_per_s``, ``physics_policy_steps_per_s``, ``env_over_physics``,
``glad_train_ms_24576``; beside them ``encoders`` (per encoder and path: the same iteration figures and
the ratio to GLAD) and ``paths`` (every env count, old and new). Missing parts are left out (None), so
a suite cut short still summarises what it measured.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
from pathlib import Path


def _load(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.is_file() else None


def _iteration(row: dict) -> dict:
    return {"ppo_iteration_s": row["iteration_time_s"], "collect_s": row["collect_time_s"],
            "update_s": row["update_time_s"], "env_steps_per_s": row["env_steps_per_s"],
            "host_syncs_per_step": row.get("host_syncs_per_step")}


def summarize(suite: Path) -> dict:
    paths: dict[str, dict[int, dict]] = {"old": {}, "new": {}}
    card = date = None
    for d in sorted(suite.glob("ppo_*_*")):
        m = re.fullmatch(r"ppo_(old|new)_(\d+)", d.name)
        data = _load(d / "ppo_iteration.json")
        if m is None or data is None:
            continue
        card, date = data["meta"]["device_name"], data["meta"]["date"][:10]
        entry = paths[m[1]].setdefault(int(m[2]), {})
        entry["encoders"] = {r["encoder"]: {**_iteration(r), "ratio_to_glad": r["ratio_to_first"]}
                             for r in data["results"]}
    for d in sorted(suite.glob("env_*_*")):
        m = re.fullmatch(r"env_(old|new)_(\d+)", d.name)
        data = _load(d / "env_gpu.json")
        if m is None or data is None:
            continue
        card = card or data["meta"]["device"]
        r = data["results"][0]
        paths[m[1]].setdefault(int(m[2]), {})["env"] = {
            "physics_policy_steps_per_s": r["raw_policy_steps_per_s"],
            "env_policy_steps_per_s": r["env_policy_steps_per_s"], "env_over_physics": r["env_over_raw"]}
    encoders = _load(suite / "encoders" / "encoders.json")
    glad_train = None
    if encoders is not None:
        rows = [r for r in encoders["results"] if r["encoder"] == "glad" and r["batch"] == 24576]
        if rows:
            glad_train = min(r["train_step_ms"] for r in rows)  # the fastest variant measured
    new = paths["new"]
    first = min(new) if new else None
    head = new.get(first, {})
    glad = head.get("encoders", {}).get("glad", {})
    env = head.get("env", {})
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                                check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = None
    return {"card": card, "date": date, "commit": commit, "num_envs": first,
            "ppo_iteration_s": glad.get("ppo_iteration_s"), "collect_s": glad.get("collect_s"),
            "update_s": glad.get("update_s"), "env_steps_per_s": glad.get("env_steps_per_s"),
            "physics_policy_steps_per_s": env.get("physics_policy_steps_per_s"),
            "env_over_physics": env.get("env_over_physics"), "glad_train_ms_24576": glad_train,
            "encoders": head.get("encoders", {}),
            "paths": {k: {str(n): v for n, v in sorted(by_n.items())} for k, by_n in paths.items()},
            "encoder_benchmark": encoders}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("suite", type=Path, help="the OUT_DIR of benchmarks/gpu_suite.sh")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    summary = summarize(args.suite)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(summary, indent=2) + "\n")
    keys = ("card", "num_envs", "ppo_iteration_s", "collect_s", "update_s", "env_steps_per_s",
            "physics_policy_steps_per_s", "env_over_physics", "glad_train_ms_24576")
    for k in keys:
        print(f"{k:>28}: {summary[k]}")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
