#!/bin/bash
# Rebuilds runs/detector_weight/summary.txt from the committed logs (run from the project root).
R=runs/detector_weight H=runs/haze_validation W=runs/weight_averaging
python scripts/validation_summary.py \
  seed0_detector1=$W/current/alpha_0.75.log,$H/s0_haze/alpha_0.75.log \
  seed0_detector4=$R/det4_s0_hours/alpha_0.75.log,$R/det4_s0_haze/alpha_0.75.log \
  seed1_detector1=$W/s1_raw/alpha_0.75.log,$H/s1_haze/alpha_0.75.log \
  seed1_detector4=$R/det4_s1_hours/alpha_0.75.log,$R/det4_s1_haze/alpha_0.75.log \
  seed2_detector1=$W/s2_raw/alpha_0.75.log,$H/s2_haze/alpha_0.75.log \
  seed2_detector4=$R/det4_s2_hours/alpha_0.75.log,$R/det4_s2_haze/alpha_0.75.log \
  --px 5 10 25
