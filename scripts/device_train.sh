#!/usr/bin/env bash
# One device call of training (shared/gpu/README.md explains the package stash): stage 1 for S1
# seconds, then stage 2 for S2 seconds from the newest stage-1 checkpoint, at NUM_ENVS envs.
# Resumes from runs carried in under runs/ (RESUME=1). Writes under $OUT (flat: the device returns
# files 2 folders deep, 16 MB each, 8 files): each stage's newest checkpoint when it fits, its shipped
# weights (scripts/ship_policy.py) and manifest.json, TensorBoard events and the console logs.
#   S1=280 S2=150 bash scripts/device_train.sh
#   INIT_WEIGHTS=resources/policies/go2_mbc/stage1.pt S1=540 bash scripts/device_train.sh   # continue the shipped one
set -u
S1=${S1:-0}; S2=${S2:-0}; N=${NUM_ENVS:-4096}; LOG=${LOG_DIR:-runs}; SAVE=${SAVE_INTERVAL:-20}
OUT=${OUT:-out}; mkdir -p "$OUT" "$LOG"
resume=(); [ "${RESUME:-0}" = 1 ] && resume=(--resume)
[ -n "${INIT_WEIGHTS:-}" ] && [ "${RESUME:-0}" != 1 ] && resume=(--init-weights "$INIT_WEIGHTS")  # e.g. the shipped stage1.pt
if [ "$S1" -gt 0 ]; then
  timeout "$S1" python train.py --task go2_mbc --stage 1 --num-envs "$N" --device cuda --max-iterations 100000 \
    --log-dir "$LOG" --train-set runner.save_interval="$SAVE" "${resume[@]}" > "$OUT/train_stage1.log" 2>&1
fi
if [ "$S2" -gt 0 ]; then
  timeout "$S2" python train.py --task go2_mbc --stage 2 --num-envs "$N" --device cuda --max-iterations 100000 \
    --log-dir "$LOG" --train-set runner.save_interval="$SAVE" > "$OUT/train_stage2.log" 2>&1
fi
card=$(nvidia-smi --query-gpu=name --format=csv,noheader | head -1)
commit=${GIT_COMMIT:-$(git rev-parse --short HEAD 2>/dev/null || echo unknown)}  # the device copy's .git can lag: pass GIT_COMMIT
stage=0
for exp in go2_mbc go2_mbc_stage2; do
  stage=$((stage + 1))
  secs=S$stage; [ "${!secs}" -gt 0 ] || continue  # package only what this call trained (8 files come back)
  run=$(ls -d "$LOG/$exp"/*/ 2>/dev/null | sort | tail -1)
  [ -n "$run" ] || continue
  ckpt=$(ls -t "$run"/model_*.pt 2>/dev/null | head -1)
  [ -n "$ckpt" ] || continue
  # the full checkpoint (optimizers: resumable) when it fits the 16 MB return limit; shipped weights always
  # (stage 1's is left out when stage 2 ran from it here: 9 files would not come back; stage1.pt still does)
  [ "$(stat -c %s "$ckpt")" -lt 16000000 ] && { [ "$stage" = 2 ] || [ "$S2" -eq 0 ]; } && cp "$ckpt" "$OUT/$exp.pt"
  python scripts/ship_policy.py "$ckpt" --stage "$stage" --card "$card" --num-envs "$N" --git-commit "$commit" \
    && cp "resources/policies/go2_mbc/stage$stage.pt" "$OUT/stage$stage.pt"
  tar czf "$OUT/$exp.runs.tgz" -C "$LOG" --exclude='model_*.pt' "$exp/$(basename "$run")"
done
[ -f resources/policies/go2_mbc/manifest.json ] && cp resources/policies/go2_mbc/manifest.json "$OUT/"
tail -n 3 "$OUT"/train_stage*.log 2>/dev/null
ls -la "$OUT"
