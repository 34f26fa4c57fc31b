#!/usr/bin/env bash
# The GPU path of the training command checked on a CUDA machine, then the stand preset trained at 4096
# envs with its stand check, in one unattended job that keeps to a deadline (a stage cut short leaves what
# it wrote, and the others still run):
#
#   bash benchmarks/gpu_check.sh OUT_DIR SECONDS
#
# 1. OUT_DIR/gpu.txt: the card, its memory and its driver (warp-lang's newer wheels need a recent driver).
# 2. The walking chain's command (docs/RESULTS.md) for 10 iterations at 4096 envs: warp's kernel compile on a
#    fresh machine, the CUDA-graph-captured substeps, bf16 encoders, the lean collector, warp's contact
#    buffers at 4096 envs (the backend warns on overflow). OUT_DIR/check.log, OUT_DIR/check_logs.tgz.
# 3. The stand preset from scratch at 4096 envs for the time left (recipes/train_on_device.sh), with the
#    PPO settings of the CPU-trained stand (checkpoints/g1_stand_cpu.json: action std 0.5, no entropy
#    bonus, 2 epochs), a checkpoint kept every 10 iterations; recipes/eval_stand.py runs on each as it
#    appears, on the CPU cores while the GPU trains. OUT_DIR/stand/: last.pt, logs.tgz, train.log,
#    curves.png; OUT_DIR/stand/checks/iter_NNNNNN.json, one stand check per checkpoint.
#
# CPU smoke test of the script itself (tiny, flat, CPU backend):
#   GPU_CHECK_ARGS="--backend cpu --device cpu --num-envs 4" bash benchmarks/gpu_check.sh /tmp/gc 240
set -u
out=${1:?usage: gpu_check.sh OUT_DIR SECONDS}; secs=${2:?seconds}
mkdir -p "$out/stand/checks"; export PYTHONUNBUFFERED=1
start=$(date +%s)
left() { echo $(( secs - ($(date +%s) - start) )); }
quiet() { grep --line-buffered -v -E "^Module .* (load on device|took)"; }
read -r -a dev <<< "${GPU_CHECK_ARGS:---backend warp --device cuda}"
common=(--paper-scale "${dev[@]}" --terrain flat --collector lean --amp true --encoder glad --stage 1 --seed 1)

nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv 2>&1 | tee "$out/gpu.txt"

# 2. The walking chain's command, 10 iterations (the first stage of a fresh machine compiles warp's kernels).
t=$(( $(left) - 150 )); [ $t -gt 330 ] && t=330; [ $t -lt 30 ] && t=30
rm -rf /tmp/gpu_check_walk
timeout -s INT -k 30 $t python recipes/ppo_glad.py "${common[@]}" --preset walk --iterations 10 \
  --checkpoint-every 10 --out /tmp/gpu_check_walk --no-progress 2>&1 | quiet | tee "$out/check.log"
echo "check: exit ${PIPESTATUS[0]} after $(( $(date +%s) - start )) s" | tee -a "$out/check.log"
tar czf "$out/check_logs.tgz" -C /tmp/gpu_check_walk logs 2>/dev/null

# 3. The stand at 4096 envs, checked on the CPU as its checkpoints appear.
run=/tmp/gpu_check_stand; ckpts=$run/checkpoints
(
  while true; do
    for f in "$ckpts"/iter_*.pt; do
      [ -f "$f" ] || continue
      j="$out/stand/checks/$(basename "$f" .pt).json"
      [ -e "$j" ] || [ -e "$j.started" ] && continue
      touch "$j.started"
      sleep 2  # the trainer writes then renames; give the file system a moment
      OMP_NUM_THREADS=1 timeout 120 python recipes/eval_stand.py --checkpoint "$f" --out "$j" \
        >> "$out/stand/checks.log" 2>&1 &
      while [ "$(jobs -r | wc -l)" -ge 6 ]; do sleep 1; done
    done
    [ -e "$out/stand/.stop" ] && break
    sleep 3
  done
  wait
) &
checker=$!
OUT="$out/stand" bash recipes/train_on_device.sh $run $(( $(left) - 40 )) "${common[@]}" --preset stand \
  --iterations 100000 --checkpoint-every 10 --keep-every 10 --init-action-std 0.5 --entropy-coeff 0.0 \
  --epochs 2 2>&1 | quiet | tail -n 5
touch "$out/stand/.stop"
while kill -0 $checker 2>/dev/null && [ "$(left)" -gt 5 ]; do sleep 1; done  # the last checks, to the deadline
kill $checker 2>/dev/null
rm -f "$out/stand/.stop" "$out/stand/checks"/*.started
grep -h -o '"passed": [a-z]*' "$out/stand/checks"/*.json 2>/dev/null | sort | uniq -c
ls "$out/stand/checks" | tail -n 3
