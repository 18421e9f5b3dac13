name: det1_V60_eval
params: params.yaml
split: splitA.json
steps: 0
eval_every: 100
batch: 8
lr: 0.0001
freeze_bn: false
train: all
desc: dual_softmax
desc_weight: 1.0
temperature: 0.1
det: 1.0
weighted_detector: false
transfer: 0.0
rotation:
no_photometric: false
top_k: 4096
reliability: true
threshold: 0.0
nms_radius: 2
ransac_threshold:
rotation_search: true
val_pairs: 60
seed: 0
init: runs/recipe/det1_V60/model.pt
skip_first_eval: false
