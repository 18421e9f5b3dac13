#!/bin/bash
# One arm's summary against the trainings at keypoint_lr_factor 10 and 20 epochs (kl10_s*; the study's until 9b8ed28)
# under the same seeds and thread counts, from the committed logs. Run from the project root:
#   bash runs/keypoint_lr/summary_against_study.sh kl30 factor10 factor30 > runs/keypoint_lr/summary_factor30.txt
#   bash runs/keypoint_lr/summary_against_study.sh e30 epochs20 epochs30 > runs/keypoint_lr/summary_epochs30.txt
# ($1: the arm's folder prefix; $2, $3: the study's and the arm's names in the tables.) Where the arm has
# $1_s<seed>_second/ folders, the diagnostic at the second test set's conditions follows.
R=runs/keypoint_lr
args=()
for s in 0 1 2; do
  args+=(seed${s}_$2=$R/kl10_s${s}_hours/alpha_0.75.log,$R/kl10_s${s}_haze/alpha_0.75.log)
  args+=(seed${s}_$3=$R/$1_s${s}_hours/alpha_0.75.log,$R/$1_s${s}_haze/alpha_0.75.log)
done
python scripts/validation_summary.py "${args[@]}" --px 5 10 25
if [ -d $R/$1_s0_second ]; then
  echo
  echo "# diagnostic (chooses nothing; run after the choice): 48 pairs at the second test set's late-afternoon conditions, other scenes"
  args=(packaged=runs/haze_validation/s0_second/alpha_0.log)
  for s in 0 1 2; do
    args+=(seed${s}_$2=$R/kl10_s${s}_second/alpha_0.75.log seed${s}_$3=$R/$1_s${s}_second/alpha_0.75.log)
  done
  python scripts/validation_summary.py "${args[@]}" --px 2 5 10 25
fi
