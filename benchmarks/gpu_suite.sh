#!/usr/bin/env bash
# The GPU measurements of docs/BENCHMARKS.md in one unattended command (fits one 10-minute device call):
#   bash benchmarks/gpu_suite.sh OUT_DIR [LOG_DIR]     (LOG_DIR, default OUT_DIR: the printed tables)
# Each stage has its own time limit so one failure leaves the others' results.
# Stages, most needed first: env vs raw mujoco_warp (issue 5, compiles warp's kernels), one full PPO
# iteration per encoder (issue 6), encoders (issue 2), terrain sampler (issue 3), single-robot
# inference latency of the exported policy (issue 8).
set -u
out=${1:?usage: gpu_suite.sh OUT_DIR [LOG_DIR]}; logs=${2:-$out}; mkdir -p "$out" "$logs"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$logs/gpu.txt"
date -u +%FT%TZ | tee -a "$logs/gpu.txt"
timeout 250 python benchmarks/env_gpu.py --num-envs 1024,4096,8192 --steps 50 --repeats 2 --profile-steps 5 \
  --out "$out/env_gpu" 2>&1 | tee "$logs/env_gpu.log"
timeout 90 python benchmarks/ppo_iteration.py --device cuda --backend warp --num-envs 4096 \
  --encoders glad,ame,ame_gc --repeats 2 --out "$out/ppo_iteration" 2>&1 | tee "$logs/ppo_iteration.log"
timeout 90 python benchmarks/encoders.py --device cuda --encoders glad ame ame_gc glad_no_global glad_no_local \
  --warmup 5 --repeats 10 --out "$out/encoders" 2>&1 | tee "$logs/encoders.log"
timeout 45 python benchmarks/terrain.py --device cuda --out "$out/terrain" 2>&1 | tee "$logs/terrain.log"
timeout 75 python benchmarks/inference.py --device cuda --pin-core 2 --out "$out/inference" 2>&1 \
  | tee "$logs/inference.log"
