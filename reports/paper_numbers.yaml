# The paper's published numbers, typed from Tables I-IV of
#   Thomas, Ablett, Kelly: "Learning Cross-Spectral Point Features with Task-Oriented Training"
#   (paper/learning-cross-spectral-point-features.tex).
# They were measured on the REAL MultiPoint data (4391 test pairs of three flights, 512x640),
# not on this project's synthetic stand-in: compare orderings and gaps, not values.
# `method` is our name in evaluate.methods for the paper's row (Ours = transfer, MultiPoint-W =
# base: MultiPoint-W is the base losses fine-tuned further, as our `base` variant).
label: paper, real MultiPoint data
test_pairs: 4391
success_px: [2, 5, 10, 25]

table1:  # registration success, share of pairs with ACE < eps px
  - {pipeline: classical, method: sift, label: SIFT, success: [0.0608, 0.210, 0.276, 0.322]}
  - {pipeline: classical, method: orb, label: ORB, success: [0.000911, 0.0100, 0.0339, 0.0854]}
  - {pipeline: classical, method: superpoint, label: SuperPoint, success: [0.0137, 0.0847, 0.135, 0.175]}
  - {pipeline: classical, method: lghd, label: LGHD, success: [0.00547, 0.0269, 0.0455, 0.0599]}
  - {pipeline: classical, method: multipoint, label: MultiPoint, success: [0.122, 0.494, 0.647, 0.716]}
  - {pipeline: classical, method: base, label: MultiPoint-W, success: [0.134, 0.536, 0.675, 0.750]}
  - {pipeline: classical, method: transfer, label: Ours, success: [0.120, 0.569, 0.713, 0.781]}
  - {pipeline: weighted, method: superpoint, label: SuperPoint, success: [0.0146, 0.0843, 0.143, 0.195]}
  - {pipeline: weighted, method: multipoint, label: MultiPoint, success: [0.107, 0.516, 0.671, 0.728]}
  - {pipeline: weighted, method: base, label: MultiPoint-W, success: [0.158, 0.573, 0.718, 0.786]}
  - {pipeline: weighted, method: transfer, label: Ours, success: [0.197, 0.614, 0.760, 0.824]}

table2:  # feature metrics, classical pipeline
  - {method: sift, label: SIFT, n_keypoints: 643, repeatability: 0.269, matching_score: 0.0294, mma: 0.103, map: 0.0223}
  - {method: orb, label: ORB, n_keypoints: 359, repeatability: 0.273, matching_score: 0.0188, mma: 0.0572, map: 0.0120}
  - {method: superpoint, label: SuperPoint, n_keypoints: 248, repeatability: 0.183, matching_score: 0.0274, mma: 0.0876, map: 0.0664}
  - {method: lghd, label: LGHD, n_keypoints: 1243, repeatability: 0.234, matching_score: 0.00448, mma: 0.0371, map: 0.00564}
  - {method: multipoint, label: MultiPoint, n_keypoints: 438, repeatability: 0.291, matching_score: 0.111, mma: 0.295, map: 0.206}
  - {method: base, label: MultiPoint-W, n_keypoints: 1609, repeatability: 0.446, matching_score: 0.107, mma: 0.278, map: 0.150}
  - {method: transfer, label: Ours, n_keypoints: 1708, repeatability: 0.454, matching_score: 0.124, mma: 0.317, map: 0.189}

table3:  # MultiPoint at three detection thresholds, classical pipeline (keyed by threshold)
  - {threshold: 0.015, label: 1.5e-2 (original), n_keypoints: 438, repeatability: 0.291, matching_score: 0.111, mma: 0.295, map: 0.206}
  - {threshold: 0.005, label: 5.0e-3, n_keypoints: 910, repeatability: 0.369, matching_score: 0.0995, mma: 0.271, map: 0.150}
  - {threshold: 0.0015, label: 1.5e-3, n_keypoints: 1731, repeatability: 0.460, matching_score: 0.0854, mma: 0.254, map: 0.102}

table4:  # loss ablation, weighted pipeline, share of pairs with ACE < eps px
  - {method: base, label: Base (MultiPoint-W), success: [0.158, 0.573, 0.718, 0.786]}
  - {method: transfer, label: Base+Transfer (Ours), success: [0.197, 0.614, 0.760, 0.824]}
  - {method: corner, label: Base+Corner, success: [0.137, 0.517, 0.668, 0.745]}
  - {method: frobenius, label: Base+Frobenius, success: [0.144, 0.539, 0.686, 0.763]}
  - {method: transfer_corner, label: Base+Transfer+Corner, success: [0.171, 0.590, 0.735, 0.803]}
  - {method: transfer_frobenius, label: Base+Transfer+Frobenius, success: [0.179, 0.603, 0.747, 0.808]}
