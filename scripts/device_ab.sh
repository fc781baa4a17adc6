#!/usr/bin/env bash
# Two scripts/device_train.sh runs side by side on one device, so one call compares two settings: AB_A and AB_B
# ("KEY=VALUE ...") are the two runs' ENV_SET; every other variable (S1 or S2, INIT_WEIGHTS, PLAY, TRAIN_SET, ...)
# is shared. Each run works in its own copy of the tree (shipping writes resources/) with its own LOG_DIR, and
# returns its files under $OUT/a and $OUT/b: 4 each for one stage, the 8 a device call brings back.
#   INIT_WEIGHTS=resources/policies/go2_mbc/stage1.pt S1=480 AB_A="terrain.max_init_level=9" \
#     AB_B="terrain.max_init_level=9 rewards.scales.feet_clearance=-1.0" GIT_COMMIT=<hash> bash scripts/device_ab.sh
set -u
: "${AB_A?set AB_A and AB_B: the env overrides of run a and run b}" "${AB_B?set AB_B}"
if [ "${S1:-0}" -gt 0 ] && [ "${S2:-0}" -gt 0 ]; then
  echo "device_ab.sh: one stage per call (S1 or S2): two runs of both stages return more than 8 files" >&2; exit 2
fi
OUT=$(realpath -m "${OUT:-out}"); LOG=$(realpath -m "${LOG_DIR:-runs}"); root=$PWD
for v in a b; do
  work=$LOG/tree_$v; rm -rf "$work"; mkdir -p "$work" "$OUT/$v" "$LOG/$v"
  # the tree without the package stash, git or run outputs (the runs import from their own copy)
  tar cf - --exclude=./.gpu --exclude=./.git --exclude=./runs --exclude=./out --exclude=./logs . | tar xf - -C "$work"
done
run() {  # run a|b ENV_SET
  cd "$LOG/tree_$1" && ENV_SET="$2" OUT="$OUT/$1" LOG_DIR="$LOG/$1" GIT_COMMIT="${GIT_COMMIT:-unknown}" \
    bash scripts/device_train.sh 2>&1 | sed -u "s/^/[$1] /"
}
run a "$AB_A" & pid_a=$!
run b "$AB_B" & pid_b=$!
wait "$pid_a" "$pid_b"
cd "$root" && ls -la "$OUT"/a "$OUT"/b
