# A complete params file for a tiny end-to-end run (tests/test_e2e.py copies it over params.yaml
# in a temporary copy of the project and runs `dvc repro`). Every stage's section belongs here.
# Every stage costs ~10 s of Python and DVC start-up on a 2-core CI machine, whatever its work,
# so each kind of stage and method appears once or twice, not every variant of the default:
# the combined task losses and the third detection threshold are left to params.yaml.
data:
  source: synthetic
  train_images: data/synthetic/training.hdf5
  train_labels: data/synthetic/training_labels.hdf5
  test_images: data/synthetic/test.hdf5
  test_labels: data/synthetic/test_labels.hdf5

synthesize:
  seed: 3
  height: 256
  width: 320
  flights:
    - {name: t01_morning, hour: 9.0, split: train, pairs: 4}
    - {name: t02_night, hour: 22.0, split: train, pairs: 3}
    - {name: e01_noon, hour: 13.0, split: test, pairs: 3}

split:
  seed: 1
  val_fraction: 0.2
  example_pairs: 2

augment:
  crop: [128, 160]
  swap_spectra: true
  homography: {perspective: 0.2, scaling: 0.2, rotation: 1.5708, translation_overflow: 0.05, patch_ratio: 0.85}
  photometric: {enabled: true, brightness: 0.15, contrast: [0.3, 1.8], noise_std: 0.06, speckle: 0.0035, shading_ellipses: 20, motion_blur: 3}

model:
  width: 0.125
  descriptor_dim: 16

loss:
  descriptor: {lambda_p: 250.0, margin_p: 1.0, margin_n: 0.2, threshold: 4.0}
  detector_weights: {keypoint: 0.984615384615, dustbin: 0.015384615385}

pretrain:
  train: {seed: 0, epochs: 2, batch_size: 2, lr: 0.001, device: cpu, amp: none, channels_last: true, workers: 0, processes: 1, patience: 0, val_batches: 0}
  detector_prior: 0.03
  variants:
    multipoint: {weighted_detector: false}
    multipoint_w: {weighted_detector: true}
    # The XFeat backbone as the default has it, 1 epoch: the second_test stage depends on
    # models/finetune/xfeat_transfer.pt (the default evaluates it on the second test set).
    xfeat_thermal: {architecture: xfeat, weighted_detector: true, detector: 0.0, descriptor_loss: dual_softmax, train: {epochs: 1, freeze_batchnorm: true}}

finetune:
  train: {seed: 0, epochs: 1, batch_size: 2, lr: 0.0001, device: cpu, amp: none, channels_last: true, workers: 0, processes: 1, patience: 0, val_batches: 0}
  pipeline: {temperature: 0.01, inlier_threshold: 25.0, inlier_sharpness: 5.0, window: 8}
  validation: {ransac: {threshold: 3.0, confidence: 0.99, max_iters: 200, seed: 0}, success_px: 10.0}
  variants:
    multipoint: {init: multipoint, weighted_detector: false, loss: {descriptor: 1.0, detector: 1.0}}
    base: {init: multipoint_w, loss: {descriptor: 1.0, detector: 1.0}}
    transfer: {init: multipoint_w, loss: {transfer: 1.0, descriptor: 1.0, detector: 1.0}}
    corner: {init: multipoint_w, loss: {corner: 1.0, descriptor: 1.0, detector: 1.0}}
    frobenius: {init: multipoint_w, loss: {frobenius: 1.0, descriptor: 1.0, detector: 1.0}}
    xfeat_transfer: {init: xfeat_thermal, descriptor_loss: dual_softmax, loss: {transfer: 1.0, descriptor: 1.0, detector: 0.0}, train: {freeze_batchnorm: true}}

evaluate:
  seed: 0
  source_spectrum: thermal
  max_pairs: null           # null: the whole test set
  fast_inference: true
  bf16: never
  homography: {perspective: 0.2, scaling: 0.2, rotation: 1.5708, translation_overflow: 0.05, patch_ratio: 0.85}
  classical:                # mutual nearest neighbours, MAGSAC++ (as params.yaml)
    threshold: 3.0
    confidence: 0.999
    max_iters: 2000
    seed: 0
    estimator: magsac
  weighted:
    temperature: 0.01
    window: 8
    ransac: {threshold: 6.0, confidence: 0.999, max_iters: 2000, seed: 0, estimator: prosac}  # 3 px at 240x320, scaled x2 to 512x640
  thresholds:
    success_px: [2.0, 5.0, 10.0, 25.0]
    correct_px: 3.0
    repeatability_px: 3.0
  methods:
    sift: {kind: sift, source: xspec/methods/sift.py, pipelines: [classical]}
    orb: {kind: orb, source: xspec/methods/orb.py, pipelines: [classical]}
    lghd: {kind: lghd, source: xspec/methods/lghd.py, pipelines: [classical]}
    superpoint: {kind: superpoint, source: xspec/methods/superpoint.py, pipelines: [classical], options: {weights: null}}
    xfeat: {kind: xfeat, source: xspec/methods/xfeat.py, pipelines: [classical]}
    multipoint: {kind: learned, source: models/finetune/multipoint.pt, pipelines: [classical, weighted]}
    base: {kind: learned, source: models/finetune/base.pt, pipelines: [classical, weighted]}
    transfer: {kind: learned, source: models/finetune/transfer.pt, pipelines: [classical, weighted]}
    corner: {kind: learned, source: models/finetune/corner.pt, pipelines: [weighted]}
    frobenius: {kind: learned, source: models/finetune/frobenius.pt, pipelines: [weighted]}
    multipoint_t5e_3: {kind: learned, source: models/finetune/multipoint.pt, pipelines: [classical], options: {threshold: 0.005}}

second_test:
  seed: 4
  flights:
    - {name: s01_dawn, hour: 6.5, split: test, pairs: 1, haze: 0.3}
    - {name: s02_dusk, hour: 18.5, split: test, pairs: 1, haze: 0.05}
  methods: [sift, superpoint]

report:
  match_methods: [sift, transfer]   # reports/figures/matches.png: one row per method (classical)
