#!/bin/bash
# Rebuilds runs/haze_validation/summary.txt from the committed logs (run from the project root).
R=runs/haze_validation W=runs/weight_averaging I=runs/weight_interpolation
echo "# 192 pairs at other hours: FLIGHTS (hours) + HAZE_FLIGHTS (haze); alpha 0.75 on hours from $W"
python scripts/validation_summary.py \
  packaged=$I/alpha_0.log,$R/s0_haze/alpha_0.log \
  seed0_alpha0.75=$W/current/alpha_0.75.log,$R/s0_haze/alpha_0.75.log \
  seed0_alpha0.5=$R/s0_hours/alpha_0.5.log,$R/s0_haze/alpha_0.5.log \
  seed1_alpha0.75=$W/s1_raw/alpha_0.75.log,$R/s1_haze/alpha_0.75.log \
  seed1_alpha0.5=$R/s1_hours/alpha_0.5.log,$R/s1_haze/alpha_0.5.log \
  seed2_alpha0.75=$W/s2_raw/alpha_0.75.log,$R/s2_haze/alpha_0.75.log \
  seed2_alpha0.5=$R/s2_hours/alpha_0.5.log,$R/s2_haze/alpha_0.5.log \
  --px 5 10 25
echo
echo "# diagnostic: 48 pairs at the second test set's late-afternoon conditions, other scenes"
python scripts/validation_summary.py \
  packaged=$R/s0_second/alpha_0.log \
  seed0_alpha0.75=$R/s0_second/alpha_0.75.log \
  seed1_alpha0.75=$R/s1_second/alpha_0.75.log \
  seed2_alpha0.75=$R/s2_second/alpha_0.75.log \
  --px 2 5 10 25
