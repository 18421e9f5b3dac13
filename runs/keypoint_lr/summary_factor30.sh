#!/bin/bash
# Rebuilds runs/keypoint_lr/summary_factor30.txt from the committed logs (run from the project
# root): keypoint_lr_factor 30 against the study's 10, same seeds and thread counts.
R=runs/keypoint_lr
args=()
for s in 0 1 2; do
  args+=(seed${s}_factor10=$R/kl10_s${s}_hours/alpha_0.75.log,$R/kl10_s${s}_haze/alpha_0.75.log)
  args+=(seed${s}_factor30=$R/kl30_s${s}_hours/alpha_0.75.log,$R/kl30_s${s}_haze/alpha_0.75.log)
done
python scripts/validation_summary.py "${args[@]}" --px 5 10 25
