"""vtt.reconstruction: the mean-image and moving-part errors of the representation benches."""

from __future__ import annotations

import numpy as np

from vtt import reconstruction


def test_moving_mse_counts_only_the_masked_pixels():
    target = np.zeros((2, 1, 3, 4, 4), np.float32)
    target[0, 0, :, 0, 0] = 1.0  # one pixel moves: mean 0.5 there, 0 elsewhere
    mask = reconstruction.moving_mask(target)
    assert mask.shape == (2, 1, 1, 4, 4)
    assert mask.sum() == 2 and mask[0, 0, 0, 0, 0] and mask[1, 0, 0, 0, 0]
    images = target.copy()
    images[:, :, :, 3, 3] = 1.0  # wrong on a static pixel: not counted
    assert reconstruction.moving_mse(images, target, mask) == 0.0
    images[1, 0, :, 0, 0] = 0.5
    assert reconstruction.moving_mse(images, target, mask) == np.float32(0.25) / 2


def test_a_change_below_the_threshold_is_not_moving():
    target = np.zeros((2, 1, 3, 2, 2), np.float32)
    target[0, 0, 1, 1, 1] = 2 * reconstruction.MOVING_THRESHOLD * 0.9  # 0.09 from the mean
    target[0, 0, 2, 0, 1] = 2 * reconstruction.MOVING_THRESHOLD * 1.1  # 0.11 from the mean
    mask = reconstruction.moving_mask(target)
    assert not mask[:, :, 0, 1, 1].any() and mask[:, :, 0, 0, 1].all()


def test_the_mean_image_is_the_guess_of_mean_image_mse():
    rng = np.random.default_rng(0)
    target = rng.random((3, 2, 3, 5, 5)).astype(np.float32)
    mean = reconstruction.mean_frame(target)
    assert mean.shape == (1, 1, 3, 5, 5)
    assert reconstruction.mean_image_mse(target) == reconstruction.mse(
        np.broadcast_to(mean, target.shape), target)
    assert np.isclose(reconstruction.mean_image_mse(target), target.var(axis=(0, 1)).mean())
    # any other constant frame does worse
    assert reconstruction.mse(mean + 0.05, target) > reconstruction.mean_image_mse(target)
