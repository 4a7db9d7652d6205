"""Each of the eight tactile LIBERO-90 tasks builds, resets and steps (cameras off).

Task 58 is exercised in depth, with cameras, in test_tasks_libero.py; here
every task is built once, without a renderer (about 30 s for the module).
"""

import numpy as np
import pytest

pytest.importorskip("libero")

import tasks  # noqa: E402
from tasks.registry import TACTILE_LIBERO_90  # noqa: E402

pytestmark = pytest.mark.libero


@pytest.fixture(scope="module")
def libero_90():
    from libero.libero import benchmark

    return benchmark.get_benchmark_dict()["libero_90"]()


@pytest.mark.parametrize("task_id", list(TACTILE_LIBERO_90))
def test_task_resets_and_steps_with_tactile_gripper(task_id, libero_90):
    env = tasks.make_env(f"libero_90/{task_id}", tactile=True, images="never", seed=task_id)
    try:
        assert env.unwrapped.task_description == libero_90.get_task(task_id).language
        obs, info = env.reset()
        assert set(obs) == {"state", "tactile"} and env.observation_space.contains(obs)
        assert not info["is_success"] and not obs["tactile"].any()
        gripper = env.unwrapped.robosuite_env.robots[0].gripper
        assert type(gripper).__name__ == "TactilePandaGripper"
        rng = np.random.default_rng(task_id)
        start = obs["state"].copy()
        for _ in range(5):
            obs, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, 7))
            assert np.isfinite(obs["state"]).all() and np.isfinite(obs["tactile"]).all()
            assert isinstance(reward, float) and not truncated
        assert np.linalg.norm(obs["state"][:3] - start[:3]) > 1e-3, "the arm moved"
    finally:
        env.close()


def test_hard_reset_rebuilds_the_model_with_its_sensors_and_matches_soft_reset():
    from tasks.tactile_sensor import touch_grid_config

    env = tasks.make_env("libero_90/20", tactile=True, images="never", hard_reset=True)
    soft = tasks.make_env("libero_90/20", tactile=True, images="never", hard_reset=False)
    try:
        first, _ = env.reset(seed=4)
        model_before = env.unwrapped.sim.model._model
        again, _ = env.reset(seed=4)
        assert env.unwrapped.sim.model._model is not model_before, "a hard reset compiles a new model"
        assert touch_grid_config(env.unwrapped.sim.model._model, "gripper0_right_touch_grid")["size"] == "32 32"
        for key in first:
            np.testing.assert_array_equal(first[key], again[key], err_msg=key)
        soft.reset(seed=5)  # a previous episode must leave nothing behind (gripper command included)
        soft.step(np.array([0, 0, 0, 0, 0, 0, 1.0]))
        soft_first, _ = soft.reset(seed=4)
        action = np.array([0.3, 0.2, -0.3, 0, 0, 0.2, 1.0])
        for _ in range(5):
            hard_obs, soft_obs = env.step(action)[0], soft.step(action)[0]
        np.testing.assert_array_equal(soft_first["state"], first["state"])
        np.testing.assert_array_equal(soft_obs["state"], hard_obs["state"])
    finally:
        env.close()
        soft.close()
