#!/usr/bin/env bash
# Two to four scripts/device_train.sh runs side by side on one device, so one call compares settings: AB_A, AB_B and,
# if set, AB_C and AB_D ("KEY=VALUE ...") are the runs' ENV_SET; TRAIN_A .. TRAIN_D (optional) add each run's own
# TRAIN_SET to the shared one; VARS_A .. VARS_D (optional, "NAME=VALUE ...") set device_train.sh variables for that
# run alone, e.g. one run of each stage. Every other variable (S1 or S2, INIT_WEIGHTS, RESUME, PLAY, ...) is shared. Each run
# works in its own copy of the tree (shipping writes resources/) with its own LOG_DIR, and returns its files under
# $OUT/<run>: 4 each for two runs, the 8 a device call brings back (stage 2: weights, manifest, results.tgz; the
# resumable checkpoint, 2 parts, stays on the device); with three or four, only the resumable checkpoint
# and results.tgz (SHIP=0: scripts/ship_policy.py makes stage<k>.pt from the checkpoint here).
# A run's LOG_DIR is $LOG_DIR/<letter> (a, b, ...): a later call that resumes it (RESUME=1, RESUME2=1 in its VARS_<V>)
# must give it the same letter, or it finds no run to resume.
#   INIT_WEIGHTS=resources/policies/go2_mbc/stage1.pt S1=480 AB_A="terrain.max_init_level=5" \
#     AB_B="terrain.max_init_level=5" TRAIN_B="ppo.action_penalty_coef=0.0" GIT_COMMIT=<hash> bash scripts/device_ab.sh
#   AB_A="" AB_B="perception_failure.mode=random" VARS_A="S1=480 INIT_WEIGHTS=resources/policies/go2_mbc/stage1.pt" \
#     VARS_B="S2=480 STAGE1_CKPT=resources/policies/go2_mbc/stage1.pt" bash scripts/device_ab.sh   # one run per stage
#   AB_A="perception_failure.mode=random" AB_B="perception_failure.mode=random" AB_C="perception_failure.mode=none" \
#     VARS_A="S2=500 STAGE1_CKPT=$I" VARS_B="METHOD=mbc_no_reg S2=500 STAGE1_CKPT=$I" VARS_C="METHOD=baseline S1=500" \
#     bash scripts/device_ab.sh                                       # MBC, an ablation and a rival side by side
set -u
: "${AB_A?set AB_A and AB_B (AB_C, AB_D optional): the env overrides of each run}" "${AB_B?set AB_B}"
runs=(a b); [ -n "${AB_C:-}" ] && runs+=(c); [ -n "${AB_D:-}" ] && runs+=(d)
own_vars() { local vars=VARS_${1^^}; echo "${!vars:-}"; }  # own_vars V: run V's own device_train.sh variables
for v in "${runs[@]}"; do
  for kv in $(own_vars "$v"); do
    [[ $kv =~ ^[A-Z][A-Z0-9_]*=.*$ ]] || { echo "device_ab.sh: VARS_${v^^} entry '$kv' is not NAME=VALUE (fix: e.g. VARS_${v^^}=\"S2=480\")" >&2; exit 2; }
  done
  stages=$(S1=${S1:-0} S2=${S2:-0} env $(own_vars "$v") bash -c 'echo $(( ${S1:-0} > 0 )) $(( ${S2:-0} > 0 ))')
  if [ "$stages" = "1 1" ]; then
    echo "device_ab.sh: one stage per run (S1 or S2; run $v has both): two runs of both stages return more than 8 files" >&2; exit 2
  fi
done
if [ -n "${AB_D:-}" ] && [ -z "${AB_C:-}" ]; then
  echo "device_ab.sh: AB_D without AB_C (fix: name the third run AB_C)" >&2; exit 2
fi
ship=${SHIP:-1}; [ "${#runs[@]}" -gt 2 ] && ship=0  # 8 files back: 4 per run for two runs, 2 per run for three or four
# (SHIP=0 with two runs: each run's resumable checkpoint comes back instead of its weights, to go on in a later session)
OUT=$(realpath -m "${OUT:-out}"); LOG=$(realpath -m "${LOG_DIR:-runs}"); root=$PWD
for v in "${runs[@]}"; do
  work=$LOG/tree_$v; rm -rf "$work"; mkdir -p "$work" "$OUT/$v" "$LOG/$v"
  # the tree without the package stash, git or run outputs (the runs import from their own copy)
  tar cf - --exclude=./.gpu --exclude=./.git --exclude=./.venv --exclude=./runs --exclude=./out --exclude=./logs . | tar xf - -C "$work"
done
run() {  # run V: run V with its own ENV_SET (AB_<V>) and TRAIN_SET (the shared one + TRAIN_<V>)
  local up=${1^^} env_var train_var shared=${TRAIN_SET:-} own
  env_var=AB_$up; train_var=TRAIN_$up; own=${!train_var:-}
  # its own tree first on the path: scripts/ship_policy.py imports mbc_rl from there, so it ships into the copy's
  # resources/ (two runs of one method would otherwise ship into the same file of the root tree)
  cd "$LOG/tree_$1" && env $(own_vars "$1") PYTHONPATH="$LOG/tree_$1${PYTHONPATH:+:$PYTHONPATH}" ENV_SET="${!env_var}" TRAIN_SET="$shared${shared:+${own:+ }}$own" SHIP=$ship \
    OUT="$OUT/$1" LOG_DIR="$LOG/$1" GIT_COMMIT="${GIT_COMMIT:-unknown}" bash scripts/device_train.sh 2>&1 | sed -u "s/^/[$1] /"
}
pids=()
for v in "${runs[@]}"; do run "$v" & pids+=($!); done
wait "${pids[@]}"
# a shipped stage-2 run returns 5 files (its resumable checkpoint is 2 parts): over 8 with two runs, drop the parts of
# runs that shipped their weights (the checkpoint stays under LOG_DIR for RESUME2=1 on the warm machine)
if [ "$(find "$OUT" -type f | wc -l)" -gt 8 ]; then
  for v in "${runs[@]}"; do
    [ -f "$OUT/$v/stage2.pt" ] && rm -f "$OUT/$v/"*.pt.part_* && echo "[$v] resumable parts left on the device"
  done
fi
cd "$root" && for v in "${runs[@]}"; do ls -la "$OUT/$v"; done
