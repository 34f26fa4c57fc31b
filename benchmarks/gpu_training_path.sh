#!/usr/bin/env bash
# The training path's speed on the GPU, old against new, in about 2 minutes of one device call (warp's
# kernels compiled already, e.g. right after recipes/train_on_device.sh on the same machine):
#   bash benchmarks/gpu_training_path.sh OUT_DIR [NUM_ENVS]
# 1. one PPO iteration, old path: torchrl's Collector and generic step_and_maybe_reset, the per-step
#    action check, fp32 encoders; 2. new path: lean collector, fused sync-free reset, bf16 encoders;
#    3. env steps/s against raw mujoco_warp on the same scene. All stage 1, flat ground, walk preset.
# Everything lands in OUT_DIR/bench.tgz (one file) and the tables are printed.
set -u
out=${1:?usage: gpu_training_path.sh OUT_DIR [NUM_ENVS]}; n=${2:-4096}
dir=$(mktemp -d); export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$dir/gpu.txt"
common=(--device cuda --backend warp --num-envs "$n" --encoders glad --stage 1 --terrain flat --preset walk
        --repeats 2)
timeout 75 python benchmarks/ppo_iteration.py "${common[@]}" --collector torchrl --generic-reset --check-action \
  --out "$dir/old" 2>&1 | grep -v "^Module " | tee "$dir/old.log"
timeout 75 python benchmarks/ppo_iteration.py "${common[@]}" --amp --out "$dir/new" 2>&1 | grep -v "^Module " \
  | tee "$dir/new.log"
timeout 60 python benchmarks/env_gpu.py --num-envs "$n" --stage 1 --terrain flat --steps 30 --warmup 5 \
  --repeats 2 --profile-steps 3 --out "$dir/env_gpu" 2>&1 | grep -v "^Module " | tee "$dir/env_gpu.log"
mkdir -p "$out"; tar czf "$out/bench.tgz" -C "$dir" .
