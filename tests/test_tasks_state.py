"""The 8-d state is the one LeRobot's LIBERO processor builds (exact math, no scene)."""

import numpy as np
import pytest

from tasks.libero_env import quat_to_axis_angle


def test_axis_angle_matches_lerobot_libero_processor():
    torch = pytest.importorskip("torch")
    from lerobot.processor.env_processor import LiberoProcessorStep

    rng = np.random.default_rng(0)
    quats = rng.normal(size=(64, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    quats[0] = [0, 0, 0, 1]  # identity: the zero-rotation branch
    theirs = LiberoProcessorStep()._quat2axisangle(torch.tensor(quats)).numpy()
    ours = np.stack([quat_to_axis_angle(q) for q in quats])
    np.testing.assert_allclose(ours, theirs, atol=1e-5)


def test_axis_angle_of_a_half_turn_about_x():
    np.testing.assert_allclose(quat_to_axis_angle(np.array([1.0, 0, 0, 0])), [np.pi, 0, 0], atol=1e-12)
