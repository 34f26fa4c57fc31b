#!/usr/bin/env bash
# CPU MuJoCo stepping cost of the training scene under several MuJoCo releases, A/B in one job:
#
#   bash benchmarks/mujoco_versions.sh OUT_DIR ROUNDS VERSION [VERSION ...]     e.g. ... /tmp/mjv 5 4.0.0 4.2.0
#
# Each VERSION's mujoco and mujoco-core wheels go into OUT_DIR/site-VERSION (pip --target --no-deps) and
# shadow the installed mujoco through PYTHONPATH; benchmarks/physics_cost.py (the G1 on the stage-1
# training layout, one thread, levels 0 and 9, standing and falling robots) then runs once per version per
# round, the versions interleaved so that drift of a shared machine hits all of them alike. Prints each
# version's median over the rounds of the layout's us per substep (stand, fall) and of the plane's, by the
# wall clock and by the rollout thread's CPU time (far less disturbed by other processes), and writes
# OUT_DIR/mujoco_versions.json.
set -eu
out=${1:?usage: mujoco_versions.sh OUT_DIR ROUNDS VERSION [VERSION ...]}; rounds=${2:?rounds}; shift 2
mkdir -p "$out"
for v in "$@"; do
  [ -d "$out/site-$v" ] || python -m pip install -q --no-deps --target "$out/site-$v" "mujoco==$v" "mujoco-core==$v"
done
for r in $(seq 1 "$rounds"); do
  for v in "$@"; do
    echo "round $r of $rounds: mujoco $v"
    OMP_NUM_THREADS=1 PYTHONPATH="$out/site-$v" python benchmarks/physics_cost.py --out "$out/r$r-$v" \
      --levers baseline --motions stand fall --levels 0 9 --reps 2 --passes 1 > "$out/r$r-$v.log" 2>&1
  done
done
python - "$out" "$rounds" "$@" <<'PY'
import json, statistics, sys
from pathlib import Path
out, rounds, versions = Path(sys.argv[1]), int(sys.argv[2]), sys.argv[3:]
table = {}
for v in versions:
    runs = [json.loads((out / f"r{r}-{v}" / "physics_cost.json").read_text()) for r in range(1, rounds + 1)]
    assert all(run["mujoco"] == v for run in runs), f"mujoco {v} did not load: {[run['mujoco'] for run in runs]}"
    row = {}
    for motion in ("stand", "fall"):
        rows = [next(s for s in run["summary"] if s["motion"] == motion) for run in runs]
        for clock in ("", "cpu_"):
            row[f"{motion}_{clock}us_per_substep"] = statistics.median(s[f"{clock}us_per_substep"] for s in rows)
            row[f"{motion}_plane_{clock}us_per_substep"] = statistics.median(
                s[f"plane_{clock}us_per_substep"] for s in rows)
    row["load_avg_1min"] = [run["load_avg"][0] for run in runs]
    table[v] = row
base = table[versions[0]]
for clock, name in (("", "wall time"), ("cpu_", "the rollout thread's CPU time")):
    keys = [f"stand_{clock}us_per_substep", f"fall_{clock}us_per_substep", f"stand_plane_{clock}us_per_substep",
            f"fall_plane_{clock}us_per_substep"]
    print(f"{name}: median of {rounds} rounds, us per substep (one thread); ratio to mujoco {versions[0]}")
    print(f"{'mujoco':8} {'stand':>13} {'fall':>13} {'plane stand':>13} {'plane fall':>13}")
    for v, row in table.items():
        print(f"{v:8} " + " ".join(f"{row[k]:6.1f} ({row[k] / base[k]:.2f})" for k in keys))
(out / "mujoco_versions.json").write_text(json.dumps({"rounds": rounds, "versions": table}, indent=1))
PY
