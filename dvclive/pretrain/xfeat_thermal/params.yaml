seed: 0
epochs: 30
batch_size: 8
lr: 0.0003
device: auto
amp: none
channels_last: true
workers: 0
processes: 1
patience: 0
val_batches: 0
freeze_batchnorm: true
average_from:
keypoint_lr_factor: 10.0
