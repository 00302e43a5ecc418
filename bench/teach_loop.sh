#!/usr/bin/env bash
# The teach loop of docs/learning.md on one seed set B, in folder DIR, with the trackd on PATH
# (TRACKD=... for another): 5 demos by the demonstrator (courses random:B+1 ..., difficulties spread
# over 0.3..1), trimmed, a mobility
# controller trained with 20 closed-loop scoring courses (random:B+800 ...), evaluated on 50 unseen
# courses at difficulty 0.5 (random:B+600 ...) and 40 at difficulty 1.0 (random:B+700 ...); one
# round of corrections (random:B+301 ...) through `learn correct`, gated on the same scoring
# courses, and the same evaluations again; the scripted expert on the same courses beside them.
#   bash bench/teach_loop.sh 1130000 runs/teach-1130000    # 10-35 minutes on 2 busy cores
# Each file DIR/eval-*.txt holds one evaluation (eval-after-K-*: after round K, when it was kept);
# DIR/correct-K.log says whether round K was kept.
#
# The levers of docs/results.md's ablation, each an environment variable (the guide's value first):
#   COURSE=random|teach     the demos' courses: drawn (random), or every skill on each (teach)
#   DIFFICULTY=0.3..1|D|LO..HI   the demos' difficulty range spread over them (the guide's), or one for all
#   MISTAKES=0|P            the demonstrator's mistakes per decision while demonstrating (DART-like)
#   ROUNDS=1|K              correction rounds, each on everything so far (DAgger), 5 runs each
#   CORRECT_COURSE=random|teach   the correction runs' courses
#   CORRECT_DIFFICULTY=0.5|LO..HI the correction runs' difficulty, or a range spread over them
#   CWP=0.5|P               class weight power of every training
#   EVAL_DIFFICULTY=0.5|D   the difficulty of the 20 scoring courses of every training and round
#   OBS_NOISE=0|S           observation-noise augmentation of every training (learn train --obs-noise S)
#   RADIO=direct|spp        the link between robot and host in every run of the loop (demos,
#                           scoring, corrections, evaluations): a wire, or the Bluetooth SPP model
#   IMU=mpu6050|bno055      the robot's IMU in every run of the loop: the paper's MPU-6050, whose
#                           yaw drifts, or a BNO055, whose compass heading holds
#   MIRROR=0|1              mirror augmentation of every training (learn train/correct --mirror)
#   EXPERT=1|0              also evaluate the scripted expert on the same courses
set -u
if [ $# -ne 2 ]; then echo "usage: bash bench/teach_loop.sh SEED DIR" >&2; exit 2; fi
B=$1; DIR=$2; TRACKD=${TRACKD:-trackd}
COURSE=${COURSE:-random}; DIFFICULTY=${DIFFICULTY:-0.3..1}; MISTAKES=${MISTAKES:-0}; ROUNDS=${ROUNDS:-1}
CORRECT_COURSE=${CORRECT_COURSE:-random}; CWP=${CWP:-0.5}; EXPERT=${EXPERT:-1}
EVAL_DIFFICULTY=${EVAL_DIFFICULTY:-0.5}; OBS_NOISE=${OBS_NOISE:-0}; CORRECT_DIFFICULTY=${CORRECT_DIFFICULTY:-0.5}
RADIO=${RADIO:-direct}; IMU=${IMU:-mpu6050}; MIRROR=${MIRROR:-0}
MIRRORING=(); [ "$MIRROR" = 1 ] && MIRRORING=(--mirror)
mkdir -p "$DIR" && cd "$DIR" || exit 2
t0=$(date +%s)
echo "COURSE=$COURSE DIFFICULTY=$DIFFICULTY MISTAKES=$MISTAKES ROUNDS=$ROUNDS CORRECT_COURSE=$CORRECT_COURSE CORRECT_DIFFICULTY=$CORRECT_DIFFICULTY CWP=$CWP RADIO=$RADIO EVAL_DIFFICULTY=$EVAL_DIFFICULTY OBS_NOISE=$OBS_NOISE IMU=$IMU MIRROR=$MIRROR" > levers.txt
radio() {  # the robot of every run: [link], its radio and its IMU
  printf '[link]\ntransport = "sim"\n[link.options.radio]\nkind = "%s"\n[link.options.imu]\nkind = "%s"\n' "$RADIO" "$IMU"
}
DEMO_CONFIG=(); SCORING_CONFIG=()
if [ "$RADIO" != direct ] || [ "$IMU" != mpu6050 ]; then  # the demos and the scoring courses on that robot too
  PY=$(dirname "$(command -v "$TRACKD")")/python; [ -x "$PY" ] || PY=python3
  SHIPPED=$("$PY" -c 'import pathlib, trackd; print(pathlib.Path(trackd.__file__).parent / "data/policies")')
  { radio; printf '[mission]\ncontroller = "delivery"\n[mission.options]\nwall_cm = 15.0\nhold_ticks = 3\nmanipulation_s = 10.5\n'; } > demo.toml
  { cat demo.toml
    printf '[policies.manipulation]\nplugin = "lstm"\n[policies.manipulation.options]\nmodel = "%s/manipulation.npz"\nmode = "manipulation"\n' "$SHIPPED"; } > scoring.toml
  DEMO_CONFIG=(--config demo.toml); SCORING_CONFIG=(--eval-config scoring.toml)
fi
$TRACKD sim record "${DEMO_CONFIG[@]}" --course "$COURSE" --difficulty "$DIFFICULTY" --mistakes "$MISTAKES" --seed $((B+1)) --runs 5 -o demos > record.log 2>&1
mkdir -p trimmed policies
for demo in demos/*.tdlog; do $TRACKD learn edit "$demo" --cut-marks oversteer:ok --snap -o "trimmed/$(basename "$demo")" >/dev/null 2>&1; done
$TRACKD learn train trimmed/*.tdlog --mode mobility --class-weight-power "$CWP" --obs-noise "$OBS_NOISE" "${MIRRORING[@]}" --eval-courses 20 --eval-seed $((B+800)) --eval-difficulty "$EVAL_DIFFICULTY" "${SCORING_CONFIG[@]}" --no-progress -o policies/mobility.npz > train.log 2>&1
$TRACKD learn train trimmed/*.tdlog --mode manipulation --hidden 32 --steps 300 --no-progress -o policies/manipulation.npz > train-man.log 2>&1
config() {  # config FILE MOBILITY_POLICY
  cat > "$1" <<TOML
$(radio)
[mission]
controller = "delivery"
[mission.options]
wall_cm = 15.0
hold_ticks = 3
manipulation_s = 10.5
[policies.mobility]
plugin = "lstm"
[policies.mobility.options]
model = "$2"
mode = "mobility"
[policies.manipulation]
plugin = "lstm"
[policies.manipulation.options]
model = "policies/manipulation.npz"
mode = "manipulation"
TOML
}
evaluate() {  # evaluate CONFIG TAG
  $TRACKD sim eval --config "$1" -n 50 --seed $((B+600)) > "eval-$2-05.txt" 2>&1
  $TRACKD sim eval --config "$1" -n 40 --seed $((B+700)) --difficulty 1 > "eval-$2-10.txt" 2>&1
}
config my-sim.toml policies/mobility.npz
evaluate my-sim.toml before
current=policies/mobility.npz
for k in $(seq 1 "$ROUNDS"); do
  config "round-$k.toml" "$current"
  $TRACKD sim record --correct --config "round-$k.toml" --course "$CORRECT_COURSE" --difficulty "$CORRECT_DIFFICULTY" --seed $((B+300+10*k+1)) --runs 5 -o "corrections-$k" > "correct-record-$k.log" 2>&1
  out=policies/mobility-corrected-$k.npz
  $TRACKD learn correct corrections-*/*.tdlog trimmed/*.tdlog --init "$current" --class-weight-power "$CWP" --obs-noise "$OBS_NOISE" "${MIRRORING[@]}" --eval-courses 20 --eval-seed $((B+800)) --eval-difficulty "$EVAL_DIFFICULTY" "${SCORING_CONFIG[@]}" --no-progress --out "$out" > "correct-$k.log" 2>&1
  echo "correct exit $?" >> "correct-$k.log"
  if [ -f "$out" ]; then
    current=$out
    config "corrected-$k.toml" "$current"
    evaluate "corrected-$k.toml" "after-$k"
  fi
done
if [ "$EXPERT" = 1 ]; then
  $TRACKD sim eval "${DEMO_CONFIG[@]}" --policy expert -n 50 --seed $((B+600)) > eval-expert-05.txt 2>&1
  $TRACKD sim eval "${DEMO_CONFIG[@]}" --policy expert -n 40 --seed $((B+700)) --difficulty 1 > eval-expert-10.txt 2>&1
fi
echo "total $(( $(date +%s) - t0 )) s" > done.txt
