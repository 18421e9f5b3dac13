# A complete params file for a tiny end-to-end run (tests/test_e2e.py copies it over params.yaml
# in a temporary copy of the project and runs `dvc repro`). Every stage's section belongs here.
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
  variants:
    multipoint: {weighted_detector: false}
    multipoint_w: {weighted_detector: true}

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
    transfer_corner: {init: multipoint_w, loss: {transfer: 1.0, corner: 1.0, descriptor: 1.0, detector: 1.0}}
    transfer_frobenius: {init: multipoint_w, loss: {transfer: 1.0, frobenius: 1.0, descriptor: 1.0, detector: 1.0}}
