#!/usr/bin/env bash
# The teach loop of docs/learning.md on one seed set B, in folder DIR, with the trackd on PATH
# (TRACKD=... for another): 5 demos by the demonstrator (random:B+1 ...), trimmed, a mobility
# controller trained with 20 closed-loop scoring courses (random:B+800 ...), evaluated on 50 unseen
# courses at difficulty 0.5 (random:B+600 ...) and 40 at difficulty 1.0 (random:B+700 ...); one
# round of corrections (random:B+301 ...) through `learn correct`, gated on the same scoring
# courses, and the same evaluations again; the scripted expert on the same courses beside them.
#   bash bench/teach_loop.sh 210000 runs/teach-210000      # about half an hour on 2 busy cores
# Each file DIR/eval-*.txt holds one evaluation; DIR/correct.log says whether the round was kept.
set -u
if [ $# -ne 2 ]; then echo "usage: bash bench/teach_loop.sh SEED DIR" >&2; exit 2; fi
B=$1; DIR=$2; TRACKD=${TRACKD:-trackd}
mkdir -p "$DIR" && cd "$DIR" || exit 2
t0=$(date +%s)
$TRACKD sim record --course random --seed $((B+1)) --runs 5 -o demos > record.log 2>&1
mkdir -p trimmed policies
for demo in demos/*.tdlog; do $TRACKD learn edit "$demo" --cut-marks oversteer:ok --snap -o "trimmed/$(basename "$demo")" >/dev/null 2>&1; done
$TRACKD learn train trimmed/*.tdlog --mode mobility --eval-courses 20 --eval-seed $((B+800)) --no-progress -o policies/mobility.npz > train.log 2>&1
$TRACKD learn train trimmed/*.tdlog --mode manipulation --hidden 32 --steps 300 --no-progress -o policies/manipulation.npz > train-man.log 2>&1
cat > my-sim.toml <<TOML
[link]
transport = "sim"
[mission]
controller = "delivery"
[mission.options]
wall_cm = 15.0
hold_ticks = 3
manipulation_s = 10.5
[policies.mobility]
plugin = "lstm"
[policies.mobility.options]
model = "policies/mobility.npz"
mode = "mobility"
[policies.manipulation]
plugin = "lstm"
[policies.manipulation.options]
model = "policies/manipulation.npz"
mode = "manipulation"
TOML
$TRACKD sim eval --config my-sim.toml -n 50 --seed $((B+600)) > eval-before-05.txt 2>&1
$TRACKD sim eval --config my-sim.toml -n 40 --seed $((B+700)) --difficulty 1 > eval-before-10.txt 2>&1
$TRACKD sim record --correct --config my-sim.toml --course random --seed $((B+301)) --runs 5 -o corrections > correct-record.log 2>&1
$TRACKD learn correct corrections/*.tdlog trimmed/*.tdlog --init policies/mobility.npz --eval-courses 20 --eval-seed $((B+800)) --no-progress --out policies/mobility-corrected.npz > correct.log 2>&1
echo "correct exit $?" >> correct.log
if [ -f policies/mobility-corrected.npz ]; then
  sed 's#policies/mobility.npz#policies/mobility-corrected.npz#' my-sim.toml > my-sim-corrected.toml
  $TRACKD sim eval --config my-sim-corrected.toml -n 50 --seed $((B+600)) > eval-after-05.txt 2>&1
  $TRACKD sim eval --config my-sim-corrected.toml -n 40 --seed $((B+700)) --difficulty 1 > eval-after-10.txt 2>&1
fi
$TRACKD sim eval --policy expert -n 50 --seed $((B+600)) > eval-expert-05.txt 2>&1
$TRACKD sim eval --policy expert -n 40 --seed $((B+700)) --difficulty 1 > eval-expert-10.txt 2>&1
echo "total $(( $(date +%s) - t0 )) s" > done.txt
