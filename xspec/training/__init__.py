"""Training: losses, the training loop and its parts, pretraining (MultiPoint, MultiPoint-W) and
task-oriented fine-tuning.

The loop (``loop.fit``) and one module per concern: ``device`` (device, AMP), ``distributed``
(torchrun, DDP), ``sampler`` (the data order of an epoch), ``checkpoint`` (save and resume),
``live`` (dvclive logs), ``early_stopping`` (the monitored number, patience), ``validation``
(the per-epoch validation pass).
"""
