"""How well the latent model redraws frames: squared errors against the mean image, overall
and on the moving part, shared by `vtt bench representation` and `vtt viz reconstruction`.

Frames are float arrays in [0, 1] shaped (windows, steps, 3, H, W). The mean image (the
average frame of all windows and steps) is the best constant guess: a model whose error is
not below its error decodes the mean scene. The moving part is the pixels where a frame
differs from the mean frame by more than `MOVING_THRESHOLD` in some channel (the arm where it
is not on average, the block in reach); most of a frame is static table, so a model can beat
the mean image overall while still not drawing the hand or the block.
"""

from __future__ import annotations

import numpy as np

MOVING_THRESHOLD = 0.1


def mean_frame(target: np.ndarray) -> np.ndarray:
    """(1, 1, 3, H, W): the average frame of all windows and steps."""
    return target.mean(axis=(0, 1), keepdims=True)


def mse(images: np.ndarray, target: np.ndarray) -> float:
    """Per-pixel mean squared error."""
    return float(np.mean((images - target) ** 2))


def mean_image_mse(target: np.ndarray) -> float:
    """The error of the mean image as the guess for every frame."""
    return mse(mean_frame(target), target)


def moving_mask(target: np.ndarray, mean: np.ndarray | None = None) -> np.ndarray:
    """(windows, steps, 1, H, W) bool: the pixels of each frame that differ from the mean
    frame (`mean`, or `target`'s own) by more than MOVING_THRESHOLD in some channel."""
    if mean is None:
        mean = mean_frame(target)
    return (np.abs(target - mean) > MOVING_THRESHOLD).any(axis=2, keepdims=True)


def moving_mse(images: np.ndarray, target: np.ndarray, mask: np.ndarray) -> float:
    """Mean squared error over the masked pixels only (every channel of each)."""
    count = mask.sum() * target.shape[2]
    return float(np.sum(((images - target) ** 2) * mask) / max(count, 1))
