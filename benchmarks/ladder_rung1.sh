#!/usr/bin/env bash
# The learning ladder's first rung (benchmarks/LADDER.md): state-only policies with the oracle
# observation (the task objects' poses in the state), the same flow-matching head, `geoalign train`
# and `geoalign eval` through the TorchRL collector, on 50 held-out seeds (TEST_SEED.., default 1000-1049).
#
#   bash benchmarks/ladder_rung1.sh ROOT [TASK ...]     (default: transfer_cube and the 8 geometry tasks)
#   NUM=300 STEPS=24000 bash benchmarks/ladder_rung1.sh ROOT plate_top   (more demonstrations, longer)
#   NUM=1000 STEPS=24000 HEAD_DEPTH=8 bash benchmarks/ladder_rung1.sh ROOT plate_top   (session 22's s5)
#   ORACLE_TCP=1 ...        (the oracle state also holds each arm's TCP position: demos collect --oracle-tcp)
#   TEST_SEED=3000 ...      (first test seed: a store of 1000 DART demonstrations tries seeds 0 to about 1066,
#                            so its policy is tested on 3000-3049; `geoalign eval` refuses a policy's demo seeds)
#   VAL_EVERY=2000 ...      (steps between the open-loop action errors on the 10 held-out demonstrations; s7: 2000)
#   ENSEMBLE_ONLY=1 ...     (only the ensembled evaluation, not the one without ensembling)
#   ACTION_NOISE=0.02 ...   (DART: correlated noise of that std, rad, on the executed arm targets while
#                            collecting; the frames keep the expert's actions; session 23's s7)
#
# Every stage resumes when rerun (collection skips tried seeds, training resumes from its checkpoint,
# evaluation from its episode log). One task after the other: one heavy job at a time on 2 cores.
# Demonstration seeds are 0.. (NUM successes); the recipe was chosen on transfer_cube's validation
# seeds 2000-2029 (benchmarks/execution_sweep.py); the test seeds TEST_SEED.. (default 1000-1049) are used
# by no demonstration (the policy records its demo seeds and `geoalign eval` refuses them), tuning step
# or checkpoint choice (the last weights are tested).
set -euo pipefail
ROOT=${1:?usage: ladder_rung1.sh ROOT [TASK ...]}
shift
TASKS=("$@")
[ ${#TASKS[@]} -gt 0 ] || TASKS=(transfer_cube plate_top plate_front plate_behind plate_left plate_right clear_tape
                                 transparent_bottle tape_roll_insertion)
GEOALIGN=${GEOALIGN:-.venv/bin/geoalign}
NUM=${NUM:-100}      # oracle demonstrations per task (the last 10 are held out for the action error)
STEPS=${STEPS:-6000} # training steps (the geometry tasks were still learning at 6,000: LADDER.md, s2)
TEST_SEED=${TEST_SEED:-1000} # first of the 50 test seeds
HEAD_DEPTH=${HEAD_DEPTH:-} # DiT blocks of the flow head (empty: the preset's 4; 8 scored best on plate_top, s5)
HEAD=()
[ -z "$HEAD_DEPTH" ] || HEAD=(--head-depth "$HEAD_DEPTH")
ACTION_NOISE=${ACTION_NOISE:-} # DART noise std while collecting (empty: none); a store keeps the noise it was made with
COLLECT=()  # extra flags of the collection
[ -z "$ACTION_NOISE" ] || COLLECT+=(--action-noise "$ACTION_NOISE")
[ -z "${ORACLE_TCP:-}" ] || COLLECT+=(--oracle-tcp)  # each arm's TCP position in the state too
for t in "${TASKS[@]}"; do
  $GEOALIGN demos collect --task "aloha/$t" --num "$NUM" --seed 0 --no-images --oracle "${COLLECT[@]}" --out "$ROOT/demos/$t"
  $GEOALIGN --threads 1 train --demos "$ROOT/demos/$t" --out "$ROOT/train/$t" --variant rgb_only \
      --steps "$STEPS" --absolute-actions --ema-decay 0.999 --val-episodes 10 --val-every "${VAL_EVERY:-1000}" --initial-noise zeros "${HEAD[@]}"
  # ACT temporal ensembling (chosen on transfer_cube's validation seeds 2000-2029): the recipe's number, first
  $GEOALIGN --threads 1 eval --ckpt "$ROOT/train/$t/policy" --task "aloha/$t" --episodes 50 --seed "$TEST_SEED" \
      --ensemble-decay 0.01 --out "$ROOT/eval_ensemble"
  [ -n "${ENSEMBLE_ONLY:-}" ] || $GEOALIGN --threads 1 eval --ckpt "$ROOT/train/$t/policy" --task "aloha/$t" \
      --episodes 50 --seed "$TEST_SEED" --out "$ROOT/eval"  # without ensembling (ENSEMBLE_ONLY=1 skips it)
done
