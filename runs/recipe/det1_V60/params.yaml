name: det1_V60
params: params.yaml
split: splitA.json
steps: 320
eval_every: 100000
batch: 8
lr: 0.0003
freeze_bn: true
train: all
desc: dual_softmax
desc_weight: 1.0
temperature: 0.1
det: 1.0
weighted_detector: true
transfer: 0.0
rotation: 0.785
no_photometric: false
top_k: 4096
reliability: true
threshold: 0.0
nms_radius: 2
ransac_threshold:
rotation_search: true
val_pairs: 60
seed: 0
init:
skip_first_eval: true
