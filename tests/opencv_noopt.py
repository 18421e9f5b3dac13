"""Imported by the forkserver that synthesize's workers start from, in the "noopt" emulation of
tests/test_synthetic.py: they then render with OpenCV's optimisations off, as the parent does."""

import cv2

cv2.setUseOptimized(False)
