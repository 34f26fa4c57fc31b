#!/usr/bin/env bash
# The training-throughput figures of docs/BENCHMARKS.md in one unattended run on a CUDA machine (under
# 10 minutes with warp's kernel compile; every stage has its own time limit, so a stage cut short leaves
# the others, and the summary takes what is there):
#   bash benchmarks/gpu_suite.sh OUT_DIR [SUMMARY_JSON]
# Stage-1 curriculum layout, GLAD / AME / AME-GC, the old training path (torchrl's Collector and generic
# step_and_maybe_reset, the per-step action check, fp32) against the new one (lean collector, fused
# sync-free reset, bf16 encoders); env vs raw mujoco_warp; the encoder training step at 24,576. Then
# benchmarks/summarize_gpu.py writes SUMMARY_JSON (default OUT_DIR/summary.json; commit it as
# benchmarks/results/<YYYY-MM-DD>_<card>.json).
# CPU smoke test of the script itself: SUITE_DEVICE=cpu SUITE_ENVS="2" SUITE_TERRAIN=flat bash ... OUT
# SUITE_PRESET=walk runs the PPO iterations on that env preset (default: the env's default preset).
set -u
out=${1:?usage: gpu_suite.sh OUT_DIR [SUMMARY_JSON]}; summary=${2:-$out/summary.json}
dev=${SUITE_DEVICE:-cuda}; read -r -a counts <<< "${SUITE_ENVS:-4096 8192}"
terrain=(); [ -n "${SUITE_TERRAIN:-}" ] && terrain=(--terrain "$SUITE_TERRAIN")
preset=(); [ -n "${SUITE_PRESET:-}" ] && preset=(--preset "$SUITE_PRESET")
steps=${SUITE_STEPS:-24}; batch=${SUITE_BATCH:-24576}
mkdir -p "$out"; export PYTHONUNBUFFERED=1
quiet() { grep --line-buffered -v -E "^Module |^Warp |^   "; }
[ "$dev" = cuda ] && nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$out/gpu.txt"
first=1
for n in "${counts[@]}"; do
  t=60; [ $first = 1 ] && t=240  # the first stage compiles warp's kernels
  env_args=(--device "$dev" --num-envs "$n" --stage 1 "${terrain[@]}" --steps 30 --warmup 5 --repeats 2
            --profile-steps 3)
  timeout $t python benchmarks/env_gpu.py "${env_args[@]}" --out "$out/env_new_$n" 2>&1 | quiet
  timeout 60 python benchmarks/env_gpu.py "${env_args[@]}" --generic-reset --out "$out/env_old_$n" 2>&1 | quiet
  encoders=glad,ame,ame_gc; [ $first = 1 ] || encoders=glad
  ppo_args=(--device "$dev" --backend warp --num-envs "$n" --encoders "$encoders" --stage 1 "${terrain[@]}"
            "${preset[@]}" --steps-per-env "$steps" --repeats 2)
  timeout 120 python benchmarks/ppo_iteration.py "${ppo_args[@]}" --amp --out "$out/ppo_new_$n" 2>&1 | quiet
  timeout 120 python benchmarks/ppo_iteration.py "${ppo_args[@]}" --collector torchrl --generic-reset \
    --check-action --out "$out/ppo_old_$n" 2>&1 | quiet
  first=0
done
timeout 90 python benchmarks/encoders.py --device "$dev" --encoders glad ame ame_gc --batches "$batch" \
  --variants fp32,bf16_cl --warmup 3 --repeats 5 --rollout-batch 0 --out "$out/encoders" 2>&1 | quiet
python benchmarks/summarize_gpu.py "$out" --out "$summary"
