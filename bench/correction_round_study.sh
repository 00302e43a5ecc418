#!/usr/bin/env bash
# Why an ungated correction round can hurt: in the folder DIR of a finished
# `bash bench/teach_loop.sh B DIR` (its demos, its first round of corrections and the controller
# they corrected), train the round again, never gated, and evaluate each on the loop's
# own unseen courses (50 at difficulty 0.5 from random:B+600, 40 at 1.0 from random:B+700), seven
# ways in all:
#   old          the round as it was: 3000 steps, nothing held out, tempered class weights
#   held-out     the same with a quarter of each kind of run held out, stopping early on it
#   unweighted   the old round with plain cross-entropy (--class-weight-power 0)
#   fixes-only   the old round on the corrections alone, without the demos
#   old-seed1, old-seed2   the old round again from training seeds 1 and 2: the same data
#   held-out-unweighted    held out and early stopping, plain cross-entropy
#   bash bench/correction_round_study.sh 1130000 /tmp/tl/A-1130000   # about 30 minutes on 2 busy cores
# DIR/study-VARIANT.log is each training's report, DIR/eval-study-VARIANT-{05,10}.txt its rates.
set -u
if [ $# -ne 2 ]; then echo "usage: bash bench/correction_round_study.sh SEED DIR" >&2; exit 2; fi
B=$1; DIR=$2; TRACKD=${TRACKD:-trackd}
cd "$DIR" || exit 2
[ -d corrections-1 ] && [ -f policies/mobility.npz ] || { echo "$DIR: no finished teach loop here" >&2; exit 2; }
study() {  # study VARIANT ARGS...
  local variant=$1; shift
  $TRACKD learn correct "$@" --init policies/mobility.npz --eval-courses 0 --no-progress \
      --out "policies/study-$variant.npz" > "study-$variant.log" 2>&1
  sed "s#policies/mobility.npz#policies/study-$variant.npz#" my-sim.toml > "study-$variant.toml"
  $TRACKD sim eval --config "study-$variant.toml" -n 50 --seed $((B+600)) > "eval-study-$variant-05.txt" 2>&1
  $TRACKD sim eval --config "study-$variant.toml" -n 40 --seed $((B+700)) --difficulty 1 > "eval-study-$variant-10.txt" 2>&1
}
study old corrections-1/*.tdlog trimmed/*.tdlog --val-fraction 0
study held-out corrections-1/*.tdlog trimmed/*.tdlog
study unweighted corrections-1/*.tdlog trimmed/*.tdlog --val-fraction 0 --class-weight-power 0
study fixes-only corrections-1/*.tdlog --val-fraction 0
study old-seed1 corrections-1/*.tdlog trimmed/*.tdlog --val-fraction 0 --seed 1
study old-seed2 corrections-1/*.tdlog trimmed/*.tdlog --val-fraction 0 --seed 2
study held-out-unweighted corrections-1/*.tdlog trimmed/*.tdlog --class-weight-power 0
for f in eval-before eval-after-1 eval-study-old eval-study-held-out eval-study-unweighted eval-study-fixes-only \
    eval-study-old-seed1 eval-study-old-seed2 eval-study-held-out-unweighted; do
  for d in 05 10; do
    [ -f "$f-$d.txt" ] && printf '%-28s %s %s\n' "$f" "$d" "$(grep -o 'success rate: .*' "$f-$d.txt")"
  done
done
