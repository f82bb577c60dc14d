#!/usr/bin/env bash
# The learning ladder's third rung (benchmarks/LADDER.md, "Rung 3"): pixel policies on the geometry tasks,
# as perception, then control. Per task: a pixel policy with a keypoint object-pose readout (the reader) is
# trained on demonstrations with images, composed with that task's rung-1 DART controller
# (benchmarks/ladder_policies/TASK, a state-only oracle policy), refined by readout DAgger on the composed
# policy's own rollouts (the simulator labels every frame with the true poses), and the composition is
# evaluated with `geoalign eval` on 50 held-out test seeds (3050-3099). The recipe is rung 2's transfer_cube recipe
# (geoalign_rl/pretrained.py, transfer_cube_perception_control) with its head replaced by the controller.
#
#   bash benchmarks/ladder_rung3.sh ROOT [TASK ...]     (default: the 8 geometry tasks, one after the other)
#   NUM=100 ...             pixel demonstrations per task (seeds 0..; the controller's own demos are seeds 0-~1100)
#   STEPS=6000 ...          steps of the reader's first training
#   REFIT_STEPS="4000 2500" steps of the two DAgger refits
#   STARTS=2000 ...         start frames (one env step each, seeds 10000..)
#   MAX_STEPS=96 ...        env steps of each DAgger rollout (the reach and the grasp, where the readout matters)
#   ROLLOUTS=150 ...        rollouts per DAgger round
#   CAMERA_ZOOM="cam_high=2" ...  cameras rendered zoomed in (demos collect --camera-zoom; the reader, its rollouts
#                           and its evaluation keep that zoom; default: none)
#   READER_ARGS="--pose-mask-symmetric-yaw --pose-keypoint-weight 10" ...  more `geoalign train` options for the
#                           reader and its two refits (default: none)
#   CONTROLLERS=DIR ...     where the controllers are (default benchmarks/ladder_policies)
#   TEST_SEED=3050 ...      first of the 50 test seeds (no demonstration, rollout or choice used 3050-3099:
#                           the shipped controllers were kept for their score on 3000-3049; the rollouts use
#                           seeds 4000-4299 and the start frames 10000-11999)
#   SKIP_TEST=1 ...         stop before the test evaluation (e.g. to validate on seeds 2000-2049 first)
#
# Every stage resumes when rerun (collection and rollouts skip recorded seeds, trainings resume from their
# checkpoints, evaluation from its episode log; a composed policy already written is kept). One heavy job
# at a time on 2 cores.
set -euo pipefail
ROOT=${1:?usage: ladder_rung3.sh ROOT [TASK ...]}
shift
TASKS=("$@")
[ ${#TASKS[@]} -gt 0 ] || TASKS=(plate_top plate_front plate_behind plate_left plate_right clear_tape
                                 transparent_bottle tape_roll_insertion)
GEOALIGN=${GEOALIGN:-.venv/bin/geoalign}
NUM=${NUM:-100}
STEPS=${STEPS:-6000}
read -r REFIT_1 REFIT_2 <<< "${REFIT_STEPS:-4000 2500}"
STARTS=${STARTS:-2000}
MAX_STEPS=${MAX_STEPS:-96}
ROLLOUTS=${ROLLOUTS:-150}
CONTROLLERS=${CONTROLLERS:-benchmarks/ladder_policies}
ZOOM=()
[ -z "${CAMERA_ZOOM:-}" ] || read -r -a ZOOM <<< "--camera-zoom $CAMERA_ZOOM"
TEST_SEED=${TEST_SEED:-3050}
ENS=(--ensemble-decay 0.01 --initial-noise zeros)  # ACT temporal ensembling, the flow from zeros (rung 1's)
# the reader: a keypoint readout beside a head that reads no image, taught on the true poses (the head is
# not used by the composition; it costs a quarter of an image head's step)
READER=(--variant rgb_only --absolute-actions --ema-decay 0.999 --val-episodes 10 --val-every 1000
        --initial-noise zeros --object-pose-readout --pose-readout keypoints --no-head-images --pose-teacher 1)
[ -z "${READER_ARGS:-}" ] || { read -r -a EXTRA <<< "$READER_ARGS"; READER+=("${EXTRA[@]}"); }
compose() {  # compose READER_POLICY OUT: the reader with the task's controller (the same composition is kept;
  $GEOALIGN policy compose --reader "$1" --controller "$CONTROLLER" --out "$2"  # another one is refused)
}
for t in "${TASKS[@]}"; do  # every task's controller first, not after hours of the others
  [ -f "$CONTROLLERS/$t/config.json" ] || { echo "no controller for $t in $CONTROLLERS (rung 1: benchmarks/ladder_rung1.sh)"; exit 2; }
done
[ -n "$REFIT_2" ] || { echo "REFIT_STEPS=${REFIT_STEPS}: expected two step counts (the two DAgger refits)"; exit 2; }
# the seeds of each stage must miss the test seeds and each other (geoalign eval would refuse them at the end)
[ $((NUM * 2)) -lt "$TEST_SEED" ] && [ $((4000 + 2 * ROLLOUTS)) -le 10000 ] && [ $((TEST_SEED + 50)) -le 4000 ] || {
  echo "NUM=$NUM, ROLLOUTS=$ROLLOUTS, TEST_SEED=$TEST_SEED: expected demos (seeds 0..~2 NUM) below the test seeds"\
       "TEST_SEED..+49, those below the rollouts' 4000..4000+2 ROLLOUTS, and those below the start frames' 10000.."; exit 2; }
for t in "${TASKS[@]}"; do
  CONTROLLER=$CONTROLLERS/$t
  D=$ROOT/demos/$t
  W=$ROOT/$t
  $GEOALIGN demos collect --task "aloha/$t" --num "$NUM" --seed 0 --cameras cam_high cam_right_wrist --image-size 112 \
      --oracle ${ZOOM[@]+"${ZOOM[@]}"} --out "$D"
  $GEOALIGN --threads 1 train --demos "$D" --out "$W/run" --steps "$STEPS" "${READER[@]}" --pose-readout-lr-scale 3
  compose "$W/run/policy" "$W/composed_0"
  # the start frames (the readout's first look decides the reach) and the composed policy's own rollouts
  $GEOALIGN --threads 1 demos rollouts "$W/composed_0" --task "aloha/$t" --seed 10000 --episodes "$STARTS" --max-steps 1 \
      "${ENS[@]}" --out "$W/starts"
  $GEOALIGN --threads 1 demos rollouts "$W/composed_0" --task "aloha/$t" --seed 4000 --episodes "$ROLLOUTS" \
      --max-steps "$MAX_STEPS" "${ENS[@]}" --out "$W/rollouts_1"
  $GEOALIGN --threads 1 train --demos "$D" --out "$W/dagger_1" --steps "$REFIT_1" --lr 1e-4 "${READER[@]}" \
      --pose-readout-lr-scale 5 --pose-demos "$W/rollouts_1" "$W/starts" --pose-share 0.25 0.25 --init-from "$W/run/policy"
  compose "$W/dagger_1/policy" "$W/composed_1"
  $GEOALIGN --threads 1 demos rollouts "$W/composed_1" --task "aloha/$t" --seed $((4000 + ROLLOUTS)) --episodes "$ROLLOUTS" \
      --max-steps "$MAX_STEPS" "${ENS[@]}" --out "$W/rollouts_2"
  $GEOALIGN --threads 1 train --demos "$D" --out "$W/dagger_2" --steps "$REFIT_2" --lr 1e-4 "${READER[@]}" \
      --pose-readout-lr-scale 5 --pose-demos "$W/rollouts_1" "$W/rollouts_2" "$W/starts" --pose-share 0.125 0.125 0.25 \
      --init-from "$W/dagger_1/policy"
  compose "$W/dagger_2/policy" "$W/composed_2"
  [ -n "${SKIP_TEST:-}" ] || $GEOALIGN --threads 1 eval --ckpt "$W/composed_2" --task "aloha/$t" --episodes 50 \
      --seed "$TEST_SEED" "${ENS[@]}" --out "$ROOT/eval"
done
