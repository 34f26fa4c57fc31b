#!/usr/bin/env bash
# The warp backend's physics settings and physics releases, A/B on one CUDA machine in one unattended job
# (about 8 minutes, warp's kernel compile for each further release included; every stage has its own time
# limit, so a stage cut short leaves the others):
#
#   bash benchmarks/gpu_physics_ab.sh OUT_DIR [SITE ...]
#
# 1. Settings: benchmarks/env_gpu.py at 4096 envs on the stage-1 curriculum layout (the walking chain's
#    scene), the variants in turn over 2 rounds: the defaults; the coarse layout at 0.05 and 0.1 m; the
#    terrain colliders without shoulders, elbows and wrists; 0.005 s x 4 substeps (BENCHMARKS.md, "Physics
#    cost of the training scene", has each one's fidelity cost). Table: OUT_DIR/settings/env_gpu.json.
# 2. Reset paths and releases, each run its own process, in turn over 2 rounds: the env's fused sync-free
#    reset (the default) and torchrl's generic step_and_maybe_reset (--generic-reset), under the installed
#    physics; then the defaults under each SITE, a folder with another mujoco / mujoco-core / mujoco-warp /
#    warp-lang install (pip install --no-deps --target SITE ...) that shadows the installed physics through
#    PYTHONPATH (a release's first run compiles its kernels; its warm-up absorbs that). Table:
#    OUT_DIR/runs.json, each run's medians over the rounds and the versions it loaded.
# AB_SETTINGS=0 skips stage 1 and AB_RESETS=0 the generic reset (the fused one stays, as the releases'
# baseline), so the job can be split over two calls.
# CPU smoke test of the script itself: AB_DEVICE=cpu AB_ENVS=2 AB_STEPS=2 bash ... OUT_DIR [SITE ...]
set -u
out=${1:?usage: gpu_physics_ab.sh OUT_DIR [SITE ...]}; shift
dev=${AB_DEVICE:-cuda}; envs=${AB_ENVS:-4096}; steps=${AB_STEPS:-30}
mkdir -p "$out"; export PYTHONUNBUFFERED=1
quiet() { grep --line-buffered -v -E "^Module |^Warp |^   |^USDT"; }
common=(--device "$dev" --num-envs "$envs" --stage 1 --steps "$steps" --warmup 5 --repeats 3 --profile-steps 3)
arms_off="terrain_colliders=('feet','shins','thighs','hips','pelvis','torso','head','hands')"

if [ "${AB_SETTINGS:-1}" = 1 ]; then
  timeout 300 python benchmarks/env_gpu.py "${common[@]}" --rounds 2 --variant default: \
    --variant coarse_0.05:layout_coarse_resolution=0.05 --variant coarse_0.1:layout_coarse_resolution=0.1 \
    --variant no_arms:"$arms_off" --variant dt5x4:timestep=0.005,decimation=4 --out "$out/settings" 2>&1 | quiet
fi

runs=("fused||"); [ "${AB_RESETS:-1}" = 1 ] && runs+=("generic||--generic-reset")  # fused: the baseline
for site in "$@"; do runs+=("$(basename "$site")|$site|"); done
for r in 1 2; do
  for run in "${runs[@]}"; do
    IFS='|' read -r name site flags <<< "$run"
    path=${PYTHONPATH:-}; [ -z "$site" ] || path="$site${path:+:$path}"
    t=90; [ $r = 1 ] && [ -n "$site" ] && t=300  # a release's first run compiles its kernels
    echo "round $r: $name"
    # shellcheck disable=SC2086  # flags: zero or one word
    PYTHONPATH="$path" timeout $t python benchmarks/env_gpu.py "${common[@]}" $flags --out "$out/r$r-$name" 2>&1 \
      | quiet | grep --line-buffered "^\["
  done
done
names=(); for run in "${runs[@]}"; do names+=("${run%%|*}"); done
python - "$out" "${names[@]}" <<'PY'
import json, statistics, sys
from pathlib import Path
out, names = Path(sys.argv[1]), sys.argv[2:]
table = {}
for name in names:
    runs = [json.loads(p.read_text()) for p in sorted(out.glob(f"r?-{name}/env_gpu.json"))]
    if not runs:
        print(f"{name}: no run finished")
        continue
    meta = runs[0]["meta"]
    table[name] = {key: meta[key] for key in ("mujoco", "mujoco_warp", "warp", "device")}
    for key in ("env_step_ms", "raw_step_ms", "env_policy_steps_per_s", "raw_policy_steps_per_s"):
        table[name][key] = statistics.median(run["results"][0][key] for run in runs)
    table[name]["rounds"] = len(runs)
print(f"{'run':>12} {'mujoco':>7} {'mj-warp':>8} {'warp':>7} {'env ms/step':>12} {'raw ms/step':>12} "
      f"{'env steps/s':>12}")
for name, row in table.items():
    print(f"{name:>12} {row['mujoco']:>7} {row['mujoco_warp']:>8} {row['warp']:>7} {row['env_step_ms']:>12.2f} "
          f"{row['raw_step_ms']:>12.2f} {row['env_policy_steps_per_s']:>12,.0f}")
(out / "runs.json").write_text(json.dumps(table, indent=1))
PY
