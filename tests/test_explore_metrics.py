"""Exploration metrics: interaction frequency, grasp counts, 2^H; DrQ's random shift."""

import numpy as np
import pytest
import torch

from tacex_dsrl import metrics
from tacex_dsrl.drq import random_shift


def test_effective_objects_is_one_for_one_object_and_four_for_four_equal_shares():
    assert metrics.effective_objects([7, 0, 0, 0]) == pytest.approx(1.0)
    assert metrics.effective_objects([5, 5, 5, 5]) == pytest.approx(4.0)
    assert metrics.effective_objects([3, 3, 0, 0]) == pytest.approx(2.0)
    assert 1.0 < metrics.effective_objects([9, 1, 0, 0]) < 2.0
    assert metrics.effective_objects([0, 0, 0, 0]) == 0.0
    with pytest.raises(ValueError, match="non-negative"):
        metrics.effective_objects([1, -1])


def test_grasp_counts_count_onsets_and_restart_at_episode_starts():
    grasped = np.array([[0, 0], [1, 0], [1, 0], [0, 1], [1, 1], [1, 1]], bool)
    np.testing.assert_array_equal(metrics.grasp_counts(grasped), [2, 1])
    starts = np.array([1, 0, 0, 0, 0, 1], bool)  # a new episode begins on the last step, still grasping
    np.testing.assert_array_equal(metrics.grasp_counts(grasped, starts), [3, 2])


def test_interaction_frequency_and_curve():
    touched = np.zeros((10, 2), bool)
    touched[[1, 2, 7], 0] = True
    touched[2, 1] = True
    assert metrics.interaction_frequency(touched) == pytest.approx(0.3)
    x, freq = metrics.interaction_curve(touched, 5)
    np.testing.assert_array_equal(x, [5, 10])
    np.testing.assert_allclose(freq, [0.4, 0.2])


def test_mean_stderr():
    mean, se = metrics.mean_stderr([1.0, 2.0, 3.0])
    assert mean == pytest.approx(2.0) and se == pytest.approx(1.0 / np.sqrt(3))
    assert metrics.mean_stderr([4.0]) == (4.0, 0.0)


def test_random_shift_equals_replicate_pad_then_crop_at_its_offsets():
    """The index-clamping crop is DrQ's pad-and-crop: each sample equals its edge-padded image cut at (dy, dx)."""
    img = torch.randint(0, 256, (16, 12, 10, 3), dtype=torch.uint8)
    out = random_shift(img, pad=3, generator=torch.Generator().manual_seed(1))
    g = torch.Generator().manual_seed(1)
    dx, dy = torch.randint(0, 7, (16,), generator=g), torch.randint(0, 7, (16,), generator=g)
    padded = np.pad(img.numpy(), ((0, 0), (3, 3), (3, 3), (0, 0)), mode="edge")
    for b in range(16):
        want = padded[b, dy[b] : dy[b] + 12, dx[b] : dx[b] + 10]
        assert np.array_equal(out[b].numpy(), want), f"sample {b} is not its padded image cut at ({dy[b]}, {dx[b]})"
    assert len({(int(x), int(y)) for x, y in zip(dx, dy, strict=True)}) > 1, "the offsets did not vary"


def test_random_shift_keeps_shape_and_moves_content_by_at_most_pad():
    img = torch.zeros(8, 16, 16, 3, dtype=torch.uint8)
    img[:, 8, 8] = 255
    out = random_shift(img, pad=2, generator=torch.Generator().manual_seed(0))
    assert out.shape == img.shape and out.dtype == torch.uint8
    for b in range(8):
        r, c = np.argwhere(out[b, :, :, 0].numpy() == 255)[0]
        assert abs(r - 8) <= 2 and abs(c - 8) <= 2
    assert not all(torch.equal(out[b], img[b]) for b in range(8)), "no sample was shifted"
    assert torch.equal(random_shift(img, pad=0), img)
