name: dsm_rot45_lr3e-4
params: params.yaml
split: data/split.json
steps: 300
eval_every: 100
batch: 8
lr: 0.0003
freeze_bn: true
train: descriptor
desc: dual_softmax
desc_weight: 1.0
temperature: 0.1
det: 0.0
weighted_detector: false
transfer: 0.0
rotation: 0.785
no_photometric: false
top_k: 1024
reliability: false
threshold: 0.0
nms_radius: 4
ransac_threshold:
rotation_search: true
val_pairs: 32
seed: 0
init:
