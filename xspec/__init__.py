"""xspec: learning cross-spectral (thermal-visible) point features with task-oriented training."""

__version__ = "0.1.0"
