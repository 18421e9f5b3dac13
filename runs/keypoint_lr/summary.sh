#!/bin/bash
# Rebuilds runs/keypoint_lr/summary.txt from the committed logs (run from the project root).
R=runs/keypoint_lr H=runs/haze_validation W=runs/weight_averaging
python scripts/validation_summary.py \
  seed0_factor1=$W/current/alpha_0.75.log,$H/s0_haze/alpha_0.75.log \
  seed0_factor10=$R/kl10_s0_hours/alpha_0.75.log,$R/kl10_s0_haze/alpha_0.75.log \
  seed1_factor1=$W/s1_raw/alpha_0.75.log,$H/s1_haze/alpha_0.75.log \
  seed1_factor10=$R/kl10_s1_hours/alpha_0.75.log,$R/kl10_s1_haze/alpha_0.75.log \
  seed2_factor1=$W/s2_raw/alpha_0.75.log,$H/s2_haze/alpha_0.75.log \
  seed2_factor10=$R/kl10_s2_hours/alpha_0.75.log,$R/kl10_s2_haze/alpha_0.75.log \
  --px 5 10 25
echo
echo "# diagnostic (chooses nothing; run after the choice): 48 pairs at the second test set's late-afternoon conditions, other scenes"
python scripts/validation_summary.py \
  packaged=$H/s0_second/alpha_0.log \
  seed0_factor1=$H/s0_second/alpha_0.75.log \
  seed0_factor10=$R/kl10_s0_second/alpha_0.75.log \
  seed1_factor1=$H/s1_second/alpha_0.75.log \
  seed1_factor10=$R/kl10_s1_second/alpha_0.75.log \
  seed2_factor1=$H/s2_second/alpha_0.75.log \
  seed2_factor10=$R/kl10_s2_second/alpha_0.75.log \
  --px 2 5 10 25
