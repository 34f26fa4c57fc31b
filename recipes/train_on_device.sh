#!/usr/bin/env bash
# One piece of a training run that spans several time-limited GPU jobs (preemptible or time-boxed, e.g.
# 10 minutes each): train until SECONDS, keep the run on the machine for the next piece, and copy the
# latest checkpoint, the logs and the training curves to $OUT.
#
#   bash recipes/train_on_device.sh RUN_DIR SECONDS [ppo_glad.py flags of a fresh run ...]
#
# - RUN_DIR/checkpoints/last.pt exists (the machine stayed warm since the last call): resume it.
# - else $RESUME_FROM names a checkpoint (last.pt carried from an earlier machine): resume it into RUN_DIR.
# - else start a fresh run with the flags given (--out RUN_DIR and --no-progress are added).
# The run is stopped with SIGINT at SECONDS, which makes the trainer write its checkpoint. A fresh run
# that dies before its first checkpoint (e.g. torch.compile failing on the device's torch) is started once
# more with the time left, without --compile and --amp.
# $OUT gets: last.pt, logs.tgz (the CSV scalars and train.log), train.log, curves.png. The log stays out of
# RUN_DIR, which holds only what the recipe writes (it refuses a folder that is not one of its runs).
set -u
run=${1:?usage: train_on_device.sh RUN_DIR SECONDS [flags ...]}; secs=${2:?seconds}; shift 2
out=${OUT:-/tmp/out}
log="$out/train.log"
mkdir -p "$out" "$run"
if [ "$secs" -lt 60 ]; then echo "train_on_device.sh: only $secs s left, not starting"; exit 0; fi
start=$(date +%s)
left() { echo $(( secs - ($(date +%s) - start) )); }

train() {  # train SECONDS ARGS...: the recipe under a SIGINT deadline; warp's per-module load lines dropped
  local t=$1; shift
  set -o pipefail
  timeout -s INT -k 60 "$t" python recipes/ppo_glad.py "$@" 2>&1 \
    | grep --line-buffered -v -E "^Module .* (load on device|took)" | tee -a "$log"
  local rc=$?
  set +o pipefail
  echo "ppo_glad.py exited with $rc after $(( $(date +%s) - start )) s" | tee -a "$log"
}

ckpt="$run/checkpoints/last.pt"
# A copy of the newest checkpoint under $OUT every minute, in case the call is cut short.
( while sleep 60; do [ -f "$ckpt" ] && cp "$ckpt" "$out/last.pt.part" && mv "$out/last.pt.part" "$out/last.pt"; done ) &
copier=$!
if [ -f "$ckpt" ]; then
  train "$secs" --resume "$ckpt" --iterations 1000000 --no-progress
elif [ -n "${RESUME_FROM:-}" ] && [ -f "$RESUME_FROM" ]; then
  train "$secs" --resume "$RESUME_FROM" --out "$run" --iterations 1000000 --no-progress
else
  train "$secs" "$@" --out "$run" --no-progress
  if [ ! -f "$ckpt" ] && [ "$(left)" -gt 90 ]; then
    safe=(); skip=0
    for a in "$@"; do
      if [ $skip = 1 ]; then skip=0; continue; fi
      case "$a" in --compile|--amp) skip=1 ;; *) safe+=("$a") ;; esac
    done
    echo "no checkpoint after the first attempt: starting again without --compile / --amp" | tee -a "$log"
    train "$(left)" "${safe[@]}" --out "$run" --no-progress
  fi
fi

kill $copier 2>/dev/null
[ -f "$ckpt" ] && cp "$ckpt" "$out/last.pt"
tar czf "$out/logs.tgz" -C "$run" logs -C "$out" train.log 2>/dev/null
python recipes/plot_training.py "$run" --out "$out/curves.png" --force >/dev/null 2>&1 || true
tail -n 3 "$log"
