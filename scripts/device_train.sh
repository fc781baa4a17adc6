#!/usr/bin/env bash
# One device call (shared/gpu/README.md explains the package stash): stage 1 for S1 seconds, then stage 2 for S2
# seconds from the newest stage-1 checkpoint, at NUM_ENVS envs; then, if asked, the paper's two evaluation
# protocols on the newest stage-2 checkpoint (EVAL=1; EVAL_PROTOCOLS: one of them) and the training bench (BENCH=1; BENCH_STAGES="1 2" for both).
# PLAY=1: play.py on PLAY_TERRAINS (default flat ground and the protocol's 0.13 m stairs) with the newest checkpoint of
# each stage trained (results/play_stage<k>_<terrain>.json: falls, displacement, foot lift, four feet down; PLAY_ARGS:
# play's own, e.g. PLAY_TERRAINS="stairs discrete" PLAY_ARGS="--drop-heightmap-at 5s" for the drop's walking share).
# Every stage trained prints its per-type curriculum levels at the end (results/summary_stage<k>.json:
# scripts/plot_runs.py --summary).
# CHECK=1 runs the CUDA-graph tests first (graphed updates are the default on CUDA; if the tests fail on this card,
# training and the bench run eager). The bench runs the default and the eager baseline; BENCH=first benches before
# training. TRAIN_SET="KEY=VALUE ..." adds --train-set
# overrides to both stages, ENV_SET="KEY=VALUE ..." env --set overrides (BENCH_ARGS: the bench's own).
# SHIP=0 leaves stage<k>.pt and manifest.json out of $OUT (scripts/device_ab.sh, 3-4 runs: 8 files back in all; or a
# run to go on from in a later session: its resumable checkpoint comes back).
# STAGE1_CKPT: stage 2 starts from this file (default: the newest stage-1 run under LOG_DIR); INIT_WEIGHTS2: stage 2
# goes on from this stage-2 file's networks instead (e.g. the shipped stage2.pt; fresh optimizers).
# Resumes from runs under LOG_DIR (RESUME=1: stage 1, RESUME2=1: stage 2; on a warm machine they are still there). The device returns at most
# 8 files, so $OUT holds: stage<k>.pt (shipped weights, scripts/ship_policy.py) and manifest.json, the newest full
# checkpoint of each stage trained (<exp>.pt, resumable; in parts when over 16 MB), and results.tgz (console logs,
# TensorBoard events, check, eval and bench JSON/Markdown); both refreshed every SNAPSHOT_S = 60 s while a stage
# trains, so a call cut short keeps them.
#   INIT_WEIGHTS=resources/policies/go2_mbc/stage1.pt S1=300 S2=240 GIT_COMMIT=<local HEAD, written out> \
#     bash scripts/device_train.sh                                    # continue the shipped stage 1, then stage 2
#   S2=0 EVAL=1 BENCH=1 bash scripts/device_train.sh                  # evaluate and bench the newest runs only
#   DEVICE=cpu NUM_ENVS=16 S1=60 S2=60 EVAL=1 EVAL_ARGS="--num-envs 8 --steps 30 --trials 1 --envs-per-trial 4" \
#     LOG_DIR=/tmp/runs OUT=/tmp/out bash scripts/device_train.sh     # CPU dry run (~3 min; then git checkout resources/)
# METHOD (default mbc): what train.py --method trains, e.g. METHOD=baseline S1=500 (a rival) or METHOD=mbc_no_reg
# S2=500 STAGE1_CKPT=... (an ablation: stage 2 from MBC's stage 1); its run directories are its configs' experiments.
# Shipping writes resources/policies/<method's dir>/ (scripts/ship_policy.py), here as on the device.
set -u
S1=${S1:-0}; S2=${S2:-0}; N=${NUM_ENVS:-4096}; LOG=${LOG_DIR:-runs}; SAVE=${SAVE_INTERVAL:-20}; DEV=${DEVICE:-cuda}
OUT=${OUT:-out}; RES=$(mktemp -d)/results; mkdir -p "$RES" "$LOG" "$OUT"  # results/ reaches $OUT as results.tgz
TRAIN_SET=${TRAIN_SET:-}; METHOD=${METHOD:-mbc}
# METHOD's run directories, stage 1 and 2 (its configs' experiments; "-" for a stage it does not train), then the
# stages that ship (RMA's phase 1 does not: its policy reads privileged observations)
read -r EXP1 EXP2 DEPLOYS < <(python -c "import sys; from mbc_rl.methods import get_method; m = get_method(sys.argv[1])
print(*[m.train_cfg('go2_mbc', k).runner.experiment_name if k in m.stages else '-' for k in (1, 2)], *m.deployable_stages)" "$METHOD" 2>/dev/null)
[ -n "${EXP2:-}" ] || { echo "device_train.sh: METHOD=$METHOD is not a method of train.py (mbc_rl/methods.py)" >&2; exit 2; }
[ "$EXP1" = - ] && EXP1=""; [ "$EXP2" = - ] && EXP2=""
for k in 1 2; do
  secs=S$k; exp=EXP$k
  if [ "${!secs}" -gt 0 ] && [ -z "${!exp}" ]; then
    echo "device_train.sh: METHOD=$METHOD has no stage $k (fix: S$k=0; an ablation trains stage 2 from MBC's stage 1)" >&2; exit 2
  fi
done
if [ -n "${STAGE1_CKPT:-}" ] && [ -n "${INIT_WEIGHTS2:-}" ]; then
  echo "device_train.sh: STAGE1_CKPT starts stage 2 afresh, INIT_WEIGHTS2 goes on from a stage-2 file: set one" >&2; exit 2
fi
echo "device_train.sh: METHOD=$METHOD S1=$S1 S2=$S2 NUM_ENVS=$N ENV_SET='${ENV_SET:-}' TRAIN_SET='$TRAIN_SET' SHIP=${SHIP:-1}"  # the log says what ran
if [ "${CHECK:-0}" = 1 ]; then  # the CUDA-only tests first (CUDA graphs vs eager): results/check.log
  python -m pytest -q -p no:cacheprovider tests/test_graphed_update.py > "$RES/check.log" 2>&1; checked=$?
  tail -n 3 "$RES/check.log"
  # CUDA-graph updates (the default) only where this card just showed they match the eager ones
  [ "$checked" = 0 ] || TRAIN_SET="$TRAIN_SET runner.cuda_graph_update=false"
fi
bench_one() {  # bench_one NAME [--train-set ...]: results/NAME.{json,md,err}
  local name=$1; shift
  python -m mbc_rl.bench --device "$DEV" --tasks --train-stages ${BENCH_STAGES:-2} --out "$RES/$name.json" \
    ${BENCH_ARGS:-} "$@" > "$RES/$name.md" 2> "$RES/$name.err"; tail -n 12 "$RES/$name.md"
}
bench() {  # the training bench (BENCH=1: after training, BENCH=first: before it, so a cut call keeps it) as trained,
  # and the eager-update baseline on the same card
  local kv as_trained=()
  for kv in $TRAIN_SET; do as_trained+=(--train-set "$kv"); done
  bench_one bench_train "${as_trained[@]}"
  [ "$DEV" != cpu ] && bench_one bench_train_eager "${as_trained[@]}" --train-set runner.cuda_graph_update=false
}
[ "${BENCH:-0}" = first ] && bench
resume=(); [ "${RESUME:-0}" = 1 ] && resume=(--resume)
[ -n "${INIT_WEIGHTS:-}" ] && [ "${RESUME:-0}" != 1 ] && resume=(--init-weights "$INIT_WEIGHTS")  # e.g. the shipped stage1.pt
train=(--task go2_mbc --method "$METHOD" --num-envs "$N" --device "$DEV" --max-iterations 100000 --log-dir "$LOG"
       --train-set runner.save_interval="$SAVE")
for kv in $TRAIN_SET; do train+=(--train-set "$kv"); done  # e.g. TRAIN_SET="percep_policy.max_std=0.3"
for kv in ${ENV_SET:-}; do train+=(--set "$kv"); done  # e.g. ENV_SET="terrain.max_init_level=7"
newest_run() { ls -d "$LOG/$1"/*/ 2>/dev/null | sort | tail -1; }  # run directories are named by start time
newest_ckpt() { local run; run=$(newest_run "$1"); [ -n "$run" ] && ls -t "$run"/model_*.pt 2>/dev/null | head -1; }
trained() {  # "K CHECKPOINT" per stage this call trained (S<K> > 0), its newest checkpoint
  local k exp secs ckpt
  for k in 1 2; do
    secs=S$k; exp=EXP$k; [ "${!secs}" -gt 0 ] || continue
    ckpt=$(newest_ckpt "${!exp}"); [ -n "$ckpt" ] && echo "$k $ckpt"
  done
}
full_ckpt() {  # full_ckpt EXP: EXP's newest full checkpoint (optimizers: resumable) into $OUT as <EXP>.pt; over the
  # 16 MB return limit (stage 2 is ~18 MB) in 15 MB parts: `cat <EXP>.pt.part_* > model_<k>.pt` puts it back together
  local ckpt tmp; ckpt=$(newest_ckpt "$1"); [ -n "$ckpt" ] || return 0
  tmp=$(mktemp -d)
  if [ "$(stat -c %s "$ckpt")" -lt 16000000 ]; then cp "$ckpt" "$tmp/$1.pt"; else split -b 15000000 "$ckpt" "$tmp/$1.pt.part_"; fi
  rm -f "$OUT/$1.pt" "$OUT/$1.pt.part_"*; mv "$tmp"/* "$OUT/"; rmdir "$tmp"
}
pack_results() {  # $OUT/results.tgz: results/ (logs, check, bench, eval) with each stage's newest TensorBoard run
  local exp run
  for exp in $EXP1 $EXP2; do
    run=$(newest_run "$exp"); [ -n "$run" ] || continue
    tar czf "$RES/$exp.runs.tgz" -C "$LOG" --exclude='model_*.pt' "$exp/$(basename "$run")"
  done
  tar czf "$OUT/results.tgz.tmp" -C "$(dirname "$RES")" results && mv "$OUT/results.tgz.tmp" "$OUT/results.tgz"
}
train_stage() {  # train_stage K EXP SECONDS ARGS...: a call cut short (time limit, machine taken back) still
  # returns the newest checkpoint and results.tgz: both are refreshed in $OUT every SNAPSHOT_S seconds of training
  local k=$1 exp=$2 secs=$3 snap; shift 3
  ( while sleep "${SNAPSHOT_S:-60}"; do full_ckpt "$exp"; pack_results; done ) & snap=$!
  timeout "$secs" python train.py --stage "$k" "$@" > "$RES/train_stage$k.log" 2>&1
  kill "$snap" 2>/dev/null; wait "$snap" 2>/dev/null
  full_ckpt "$exp"
}
[ "$S1" -gt 0 ] && train_stage 1 "$EXP1" "$S1" "${train[@]}" "${resume[@]}"
resume2=(); [ "${RESUME2:-0}" = 1 ] && resume2=(--resume)
[ -n "${STAGE1_CKPT:-}" ] && [ "${RESUME2:-0}" != 1 ] && resume2=(--stage1-checkpoint "$STAGE1_CKPT")  # e.g. the shipped stage1.pt
[ -n "${INIT_WEIGHTS2:-}" ] && [ "${RESUME2:-0}" != 1 ] && resume2=(--init-weights "$INIT_WEIGHTS2")  # e.g. the shipped stage2.pt
[ "$S2" -gt 0 ] && train_stage 2 "$EXP2" "$S2" "${train[@]}" "${resume2[@]}"

card=$( (nvidia-smi --query-gpu=name --format=csv,noheader 2>/dev/null || echo cpu) | head -1)
commit=${GIT_COMMIT:-$(git rev-parse --short HEAD 2>/dev/null || echo unknown)}  # the device copy's .git can lag
if [ "${SHIP:-1}" = 1 ]; then  # SHIP=0 (device_ab.sh with 3-4 runs): the checkpoint alone, shipped here later
  trained | while read -r stage ckpt; do  # package only what this call trained
    [[ " $DEPLOYS " == *" $stage "* ]] || { echo "device_train.sh: METHOD=$METHOD stage $stage does not deploy: not shipped (its checkpoint stays under $LOG)"; continue; }
    # MBC's files train on: float16 actors, int8 critics; a comparison row: no critics, int8 (tree < 12 MB)
    deploy=(--int8-critics); [ "$METHOD" = mbc ] || deploy=(--deploy-only --int8)
    python scripts/ship_policy.py "$ckpt" --method "$METHOD" --stage "$stage" "${deploy[@]}" --card "$card" --num-envs "$N" --git-commit "$commit" </dev/null \
      && cp "$(python scripts/ship_policy.py --method "$METHOD" --stage "$stage" --print-dest)" "$OUT/"
  done
  manifest=$(dirname "$(python scripts/ship_policy.py --method "$METHOD" --stage "$([ -n "$EXP2" ] && echo 2 || echo 1)" --print-dest)")/manifest.json
  [ -f "$manifest" ] && cp "$manifest" "$OUT/" && echo "device_train.sh: shipped beside $manifest"
fi

if [ "${EVAL:-0}" = 1 ]; then
  ckpt=$(newest_ckpt "${EXP2:-$EXP1}")  # the method's deployable stage
  if [ -n "$ckpt" ]; then
    for protocol in ${EVAL_PROTOCOLS:-perception-failure tough}; do  # e.g. EVAL_PROTOCOLS=tough
      python -m mbc_rl.eval --protocol "$protocol" --checkpoint "$ckpt" --device "$DEV" --out "$RES" ${EVAL_ARGS:-} \
        > "$RES/eval_$protocol.log" 2>&1
    done
  else
    echo "EVAL=1: no checkpoint under $LOG/${EXP2:-$EXP1}" | tee "$RES/eval.log"
  fi
fi
if [ "${PLAY:-0}" = 1 ]; then  # how the new weights walk, and how high they lift their feet (DESIGN.md, "Foot lift")
  trained | while read -r stage ckpt; do
    for terrain in ${PLAY_TERRAINS:-flat stairs}; do
      python play.py --checkpoint "$ckpt" --terrain "$terrain" --device "$DEV" --num-envs 64 --duration 10s --no-video \
        --out "$RES/play" ${PLAY_ARGS:-} </dev/null > "$RES/play_stage${stage}_$terrain.log" 2>&1 \
        && mv "$RES/play/play.json" "$RES/play_stage${stage}_$terrain.json"
      echo "play stage $stage $terrain:"  # the tail says which play each line is from
      grep -E '"(falls_total|falls_after_drop|walking_forward_before_drop|walking_forward_after_drop|x_displacement_after_drop_m|mean_x_displacement_m|foot_lift_m|four_feet_down_share|torque_saturated_share)"' \
        "$RES/play_stage${stage}_$terrain.json" 2>/dev/null
    done
    rm -rf "$RES/play"
  done
fi
[ "${BENCH:-0}" = 1 ] && bench
trained | while read -r stage ckpt; do  # how each run ended: results/summary_stage<k>.json (scripts/plot_runs.py)
  python scripts/plot_runs.py --summary "$(dirname "$ckpt")" > "$RES/summary_stage$stage.json" 2> /dev/null \
    && grep -E 'level_|tracking_lin_vel|Gate/rate|lr_at_floor' "$RES/summary_stage$stage.json"
done
for log in train_stage1 train_stage2; do  # the last progress line of each stage trained
  [ -f "$RES/$log.log" ] && grep '^\[it' "$RES/$log.log" | tail -n 1
done
pack_results && rm -rf "$(dirname "$RES")"
ls -la "$OUT"
