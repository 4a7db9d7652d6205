"""The contact-force cap: a scripted over-squeeze stays within a measured tolerance of the cap only with it on."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from tacex_dsrl.errors import UserError
from tasks.safety import REFERENCE_FORCE, ForceCap, contact_forces, wrap_force_cap

SHAPE = (32, 64, 3)
# Measured overshoot of the summed normal force above the cap on the over-squeeze below (impact transient
# and the one step the cap acts late): 1.78 N at a 5 N cap, 1.37 at 10, 1.44 at 15, 0.77 at 20, 1.11 at 30
# (uncapped: 43.6 N at every cap). The test allows 2 N.
TOLERANCE = 2.0


def over_squeeze(cap: float | None, enforce: bool = True, steps: int = 60) -> tuple[list[dict], ForceCap | None]:
    """Pads around the single scene's cube, then grip +1 for ``steps`` steps (a full squeeze is 40 N summed)."""
    pytest.importorskip("mujoco")
    import tasks
    from tasks.explore.scripted import ScriptedGrasp

    env = tasks.make_env("explore/single", images=False, start_xy_range=0.0, max_episode_steps=200)
    env = ForceCap(env, cap, enforce=enforce) if cap is not None else env
    obs, _ = env.reset(seed=1)
    grasp = ScriptedGrasp(env, 0)
    grasp.reset()
    infos = []
    for t in range(27 + steps):  # hover 15 + descend 12, then squeeze in place
        action = grasp(obs) if t < 27 else np.array([0.0, 0.0, 0.0, 1.0], np.float32)
        obs, _, _, _, info = env.step(action)
        infos.append({**info, "tactile": obs["tactile"]})
    env.close()
    return infos, env if cap is not None else None


@pytest.mark.parametrize("cap", [5.0, 10.0, 20.0])
def test_capped_over_squeeze_stays_within_tolerance_and_uncapped_exceeds_it(cap):
    capped, wrapper = over_squeeze(cap)
    forces = np.array([contact_forces(i["tactile"])[0] for i in capped])
    assert forces.max() > 0.8 * cap, "the squeeze reaches the cap"
    assert forces.max() <= cap + TOLERANCE
    assert forces[-20:].mean() > 0.3 * cap, "it still holds the cube, only softer"
    np.testing.assert_allclose([i["safety/force"] for i in capped], forces, rtol=1e-5)
    uncapped, monitor = over_squeeze(cap, enforce=False)
    raw = np.array([contact_forces(i["tactile"])[0] for i in uncapped])
    assert raw.max() > cap + 10.0 and raw[-20:].min() > cap + 5.0, "without the cap the squeeze exceeds it"
    assert monitor.stats()["interventions"] == 0 and monitor.stats()["violations"] == int((raw > cap).sum())
    stats = wrapper.stats()
    assert stats["peak_force"] == [pytest.approx(forces.max(), rel=1e-5)]
    assert stats["violations"] == int((forces > cap).sum()) == capped[-1]["safety/violations"]
    assert stats["interventions"] == sum(i["safety/intervened"] for i in capped) == capped[-1]["safety/interventions"]


def test_no_cap_is_the_bare_env_and_the_unwrapped_squeeze_matches_the_monitor():
    pytest.importorskip("mujoco")
    import tasks

    env = tasks.make_env("explore/single", images=False)
    assert wrap_force_cap(env, None) is env and isinstance(wrap_force_cap(env, 5.0), ForceCap)
    bare, _ = over_squeeze(None, steps=10)
    monitored, _ = over_squeeze(20.0, enforce=False, steps=10)
    np.testing.assert_array_equal(bare[-1]["tactile"], monitored[-1]["tactile"])  # measuring changes nothing


class LiberoLike(gym.Env):
    """A stand-in with LIBERO's 7-d OSC action whose sensor reads a given force; records executed actions."""

    def __init__(self) -> None:
        self.observation_space = spaces.Dict(
            {
                "tactile": spaces.Box(-np.inf, np.inf, SHAPE, np.float32),
                "state": spaces.Box(-np.inf, np.inf, (8,), np.float32),
            }
        )
        self.action_space = spaces.Box(-1, 1, (7,), np.float32)
        self.force, self.executed, self.received = 0.0, [], []

    def _obs(self):
        t = np.zeros(SHAPE, np.float32)
        t[0, 0, 0] = self.force
        return {"tactile": t, "state": np.zeros(8, np.float32)}

    def reset(self, *, seed=None, options=None):
        return self._obs(), {}

    def step(self, action):
        self.executed.append(np.array(action))
        self.received.append(action)
        return self._obs(), 0.0, False, False, {}


def test_measure_only_passes_the_policy_action_itself_and_counts_violations_at_the_reference_level():
    inner = LiberoLike()
    env = wrap_force_cap(inner, None, measure=True)
    assert isinstance(env, ForceCap) and not env.enforce and env.max_force == REFERENCE_FORCE == 10.0
    assert wrap_force_cap(inner, 20.0, measure=True).enforce  # a cap wins over measuring
    env.reset()
    push = np.array([0.5, 0.0, -1.0, 0.1, 0.0, 0.0, 1.0], np.float32)  # a capped env would hold and open here
    forces = [12.0, 30.0, 4.0, 11.0]
    for force in forces:
        inner.force = force
        _, _, _, _, info = env.step(push)
        assert not info["safety/intervened"]
    assert all(a is push for a in inner.received)  # not a copy, not a cast: the object the policy gave
    stats = env.stats()
    assert stats["enforced"] is False and stats["max_force"] == 10.0 and stats["steps"] == 4
    assert stats["violations"] == sum(f > REFERENCE_FORCE for f in forces) == 3 and stats["interventions"] == 0
    assert stats["peak_force"] == [30.0] and stats["intervention_rate"] == 0.0


def test_libero_override_holds_the_pose_and_opens_for_one_step_after_a_reading_over_the_cap():
    inner = LiberoLike()
    env = ForceCap(inner, 5.0)
    env.reset()
    push = np.array([0.5, 0.0, -1.0, 0.1, 0.0, 0.0, 1.0], np.float32)
    inner.force = 6.0  # the next reading exceeds the cap
    _, _, _, _, info = env.step(push)
    assert not info["safety/intervened"] and info["safety/violations"] == 1
    inner.force = 1.0
    _, _, _, _, info = env.step(push)
    assert info["safety/intervened"] and info["safety/interventions"] == 1
    np.testing.assert_array_equal(inner.executed[1], [0, 0, 0, 0, 0, 0, -1])
    env.step(push)
    np.testing.assert_array_equal(inner.executed[2], push)
    env.reset()
    stats = env.stats()
    assert stats["episodes"] == 1 and stats["peak_force"] == [6.0] and stats["interventions"] == 1


def test_any_taxel_over_its_cap_engages_the_cap_and_bad_caps_say_one_sentence():
    inner = LiberoLike()
    env = ForceCap(inner, 50.0, max_taxel_force=2.0)
    env.reset()
    t = np.zeros(SHAPE, np.float32)
    t[3, 40] = [1.0, 2.0, 0.0]  # normal 1 N, shear 2 N: |f| = 2.24 N over the taxel cap, far under the summed cap
    assert env.engaged({"tactile": t}) and contact_forces(t) == (1.0, pytest.approx(np.sqrt(5.0)))
    t[3, 40] = [1.0, 1.0, 0.0]
    assert not env.engaged({"tactile": t})
    for bad in (0.0, -3.0, float("nan")):
        with pytest.raises(UserError) as err:
            ForceCap(LiberoLike(), bad)
        assert "--max-contact-force" in str(err.value) and "\n" not in str(err.value)


def libero_over_squeeze(env, cap: float, enforce: bool) -> tuple[np.ndarray, ForceCap]:
    """Task 58: the open hand down around the alphabet soup can, then grip +1 for 40 steps (a full squeeze is 40 N)."""
    capped = ForceCap(env, cap, enforce=enforce)
    obs, _ = capped.reset(seed=0)
    r, sim = env.robosuite_env, env.sim
    can = sim.data.body_xpos[sim.model.body_name2id(r.objects_dict["alphabet_soup_1"].root_body)].copy()
    forces = []
    for goal, grip, n in ((can + [0, 0, 0.12], -1.0, 40), (can, -1.0, 40), (can, 1.0, 40)):
        for _ in range(n):
            action = np.zeros(7)
            action[:3], action[6] = np.clip((goal - obs["state"][:3]) * 20, -1, 1), grip  # OSC: 5 cm per unit
            obs, _, _, _, info = capped.step(action)
            forces.append(contact_forces(obs["tactile"])[0])
    return np.array(forces), capped


@pytest.mark.slow
@pytest.mark.libero
def test_libero_over_squeeze_never_exceeds_the_cap_and_uncapped_does():
    pytest.importorskip("libero")
    import tasks

    env = tasks.make_env("libero_90/58", tactile=True, images="never")
    raw, _ = libero_over_squeeze(env, 20.0, enforce=False)
    assert raw.max() > 35.0 and raw[-10:].min() > 35.0, "uncapped, the Panda squeezes the can with its full 2 x 20 N"
    for cap in (20.0, 30.0):
        forces, capped = libero_over_squeeze(env, cap, enforce=True)
        # measured: peaks 13.4 N at a 20 N cap and 23.3 N at 30 N; the squeeze settles within one
        # 10 N gripper command step below the cap, and never above it (tolerance 0)
        assert cap - 10.0 <= forces[-10:].min() and forces.max() <= cap
        assert capped.stats()["peak_force_max"] == pytest.approx(forces.max(), rel=1e-5)
    with pytest.raises(UserError, match="could never close"):
        ForceCap(env, 10.0)
    env.close()
