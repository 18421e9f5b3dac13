#!/bin/bash
# Rebuilds runs/keypoint_lr/summary_epochs30.txt from the committed logs (run from the project
# root): pretrain@xfeat_thermal for 30 epochs against the study's 20, same seeds and threads.
R=runs/keypoint_lr
args=()
for s in 0 1 2; do
  args+=(seed${s}_epochs20=$R/kl10_s${s}_hours/alpha_0.75.log,$R/kl10_s${s}_haze/alpha_0.75.log)
  args+=(seed${s}_epochs30=$R/e30_s${s}_hours/alpha_0.75.log,$R/e30_s${s}_haze/alpha_0.75.log)
done
python scripts/validation_summary.py "${args[@]}" --px 5 10 25
