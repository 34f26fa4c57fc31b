#!/usr/bin/env bash
# The GPU measurements of docs/BENCHMARKS.md in one unattended command (one device call):
#   bash benchmarks/gpu_suite.sh OUT_DIR
# Each stage has its own time limit so one failure leaves the others' results.
# Stages: encoders (issue 2), terrain sampler (issue 3), env vs raw mujoco_warp (issue 5).
set -u
out=${1:?usage: gpu_suite.sh OUT_DIR}; mkdir -p "$out"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$out/gpu.txt"
date -u +%FT%TZ | tee -a "$out/gpu.txt"
timeout 150 python benchmarks/terrain.py --device cuda --warp --out "$out/terrain" 2>&1 | tee "$out/terrain.log"
timeout 240 python benchmarks/encoders.py --device cuda --encoders glad ame ame_gc glad_no_global glad_no_local --out "$out/encoders" 2>&1 | tee "$out/encoders.log"
timeout 330 python benchmarks/env_gpu.py --num-envs 1024,4096,8192 --out "$out/env_gpu" 2>&1 | tee "$out/env_gpu.log"
