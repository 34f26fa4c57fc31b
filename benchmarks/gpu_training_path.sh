#!/usr/bin/env bash
# The training path's speed on the GPU, old against new, in one device call (about 4 minutes with warp's
# kernel compile on a fresh machine, 2 with them cached):
#   bash benchmarks/gpu_training_path.sh OUT_DIR [NUM_ENVS]
# All stage 1, flat ground, walk preset, GLAD:
# 1. env steps/s against raw mujoco_warp on the same scene, new path (the env's fused sync-free reset,
#    no action check; this first stage compiles warp's kernels), then old path (torchrl's generic
#    step_and_maybe_reset and the per-step action check);
# 2. one PPO iteration, old path (torchrl's Collector, generic reset, action check, fp32 encoders), then
#    new path (lean collector, fused reset, bf16 encoders).
# Everything lands in OUT_DIR/bench.tgz (one file) and the tables are printed.
set -u
out=${1:?usage: gpu_training_path.sh OUT_DIR [NUM_ENVS]}; n=${2:-4096}
dir=$(mktemp -d); export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$dir/gpu.txt"
quiet() { grep --line-buffered -v -E "^Module |^Warp |^   "; }
save() { mkdir -p "$out"; tar czf "$out/bench.tgz" -C "$dir" .; }  # after every stage: a cut call keeps them
env_args=(--num-envs "$n" --stage 1 --terrain flat --steps 30 --warmup 5 --repeats 2 --profile-steps 3)
timeout 240 python benchmarks/env_gpu.py "${env_args[@]}" --out "$dir/env_new" 2>&1 | quiet | tee "$dir/env_new.log"
save
timeout 60 python benchmarks/env_gpu.py "${env_args[@]}" --generic-reset --out "$dir/env_old" 2>&1 | quiet \
  | tee "$dir/env_old.log"
save
common=(--device cuda --backend warp --num-envs "$n" --encoders glad --stage 1 --terrain flat --preset walk
        --repeats 2)
timeout 75 python benchmarks/ppo_iteration.py "${common[@]}" --collector torchrl --generic-reset --check-action \
  --out "$dir/ppo_old" 2>&1 | quiet | tee "$dir/ppo_old.log"
save
timeout 75 python benchmarks/ppo_iteration.py "${common[@]}" --amp --out "$dir/ppo_new" 2>&1 | quiet \
  | tee "$dir/ppo_new.log"
save
