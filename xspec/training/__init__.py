"""Training: losses, the training loop (devices, DDP, checkpoints, logging, early stopping),
pretraining (MultiPoint, MultiPoint-W) and task-oriented fine-tuning."""
