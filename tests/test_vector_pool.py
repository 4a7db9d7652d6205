"""tacex_dsrl.vector.EnvPool on real exploration envs: same numbers as in-process envs, subsets, failures, close."""

from __future__ import annotations

import functools
import os
import subprocess
import sys
import textwrap
import time

import gymnasium as gym
import numpy as np
import pytest

from tacex_dsrl.errors import UserError
from tacex_dsrl.vector import EnvPool, EnvView

EPISODE = 8


def explore_env(i: int, base: int = 0):
    """Env i of a pool: explore/single without images, seeded base + i."""
    import tasks

    return tasks.make_env("explore/single", images=False, seed=base + i, max_episode_steps=EPISODE)


class FailsOnGrip(gym.Wrapper):
    """Raises on a step whose grip command is above 0.5 (a bug inside an env, for the pool to report)."""

    def step(self, action):
        if float(np.asarray(action)[3]) > 0.5:
            raise ValueError("grip command out of range for this test")
        return self.env.step(action)


def failing_env(i: int):
    return FailsOnGrip(explore_env(i))


def broken_factory(i: int):
    if i == 1:
        raise OSError("no such scene file for env 1")
    return explore_env(i)


def refusing_factory(i: int):
    from tacex_dsrl.errors import UserError

    raise UserError("--max-contact-force must be a force > 0 N, got -1")


# -- the exploration envs of tests/test_explore_vector.py, here because its workers import this light module fast
SCENE_EPISODE = 10


class Killed(RuntimeError):
    pass


class DiesAfter(gym.Wrapper):
    """Raises once its env has taken ``steps`` steps: a run stopped in the middle of a round."""

    def __init__(self, env, steps: int) -> None:
        super().__init__(env)
        self.left = steps

    def step(self, action):
        self.left -= 1
        if self.left < 0:
            raise Killed("stopped for the test")
        return self.env.step(action)


def scene_env(seed: int, i: int, die_after: int | None = None):
    """Env i of an exploration run of ``seed``, as app.explore builds it (seeded worker_seed(seed, i))."""
    import tasks
    from tacex_dsrl.vector import worker_seed

    env = tasks.make_env("explore/single", images=False, max_episode_steps=SCENE_EPISODE, seed=worker_seed(seed, i))
    return env if die_after is None else DiesAfter(env, die_after)


def exit_now(env, code: int) -> None:
    os._exit(code)


def target_of(env):
    return env.unwrapped.target


def same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def actions(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    return [rng.uniform(-1, 1, 4).astype(np.float32) for _ in range(n)]


@pytest.fixture(scope="module")
def pool():
    p = EnvPool(functools.partial(explore_env, base=100), 2)
    yield p
    p.close()


def test_pool_matches_in_process_envs(pool):
    envs = [explore_env(i, base=100) for i in range(2)]
    try:
        assert pool.observation_space == envs[0].observation_space and pool.action_space == envs[0].action_space
        seeds = [7, 8]
        got = pool.reset(seeds)
        want = [env.reset(seed=s) for env, s in zip(envs, seeds)]
        assert all(same(g[0], w[0]) for g, w in zip(got, want))
        assert not same(got[0][0], got[1][0])  # two seeds, two starts
        rng = np.random.default_rng(0)
        for _ in range(EPISODE):
            acts = actions(rng, 2)
            got_steps = pool.step(acts)
            want_steps = [env.step(a) for env, a in zip(envs, acts)]
            for (go, gr, gt, gtr, gi), (wo, wr, wt, wtr, wi) in zip(got_steps, want_steps):
                assert same(go, wo) and gr == wr and (gt, gtr) == (wt, wtr)
                assert np.array_equal(gi["object_pos"], wi["object_pos"])
        assert all(s[3] for s in got_steps)  # the episode is truncated, and nothing resets it
        # a reset without seeds continues each env's own generator, as in-process
        got = pool.reset([None, None])
        want = [env.reset() for env in envs]
        assert all(same(g[0], w[0]) for g, w in zip(got, want))
    finally:
        for env in envs:
            env.close()


def test_subset_step_leaves_the_other_env_alone(pool):
    pool.reset([3, 4])
    before = pool.apply(target_of)
    pool.step(actions(np.random.default_rng(1), 1), indices=[1])
    after = pool.apply(target_of)
    assert np.array_equal(before[0], after[0])
    assert not np.array_equal(before[1], after[1])
    ((obs, _),) = pool.reset([5], indices=[0])
    fresh = explore_env(0)
    try:
        assert same(obs, fresh.reset(seed=5)[0])
    finally:
        fresh.close()
    assert np.array_equal(pool.apply(target_of)[1], after[1])


def test_call_reads_and_restores_the_reset_generator(pool):
    pool.reset([11, 12])
    states = pool.call("get_rng_state")
    first = pool.reset([None, None])
    pool.call("set_rng_state", [(s,) for s in states])
    again = pool.reset([None, None])
    assert all(same(a[0], b[0]) for a, b in zip(first, again))


def test_async_step_returns_in_the_order_of_indices(pool):
    starts = [obs for obs, _ in pool.reset([1, 2])]
    right, left = np.array([1, 0, 0, -1], np.float32), np.array([-1, 0, 0, -1], np.float32)
    pool.step_async([right, left], indices=[1, 0])  # env 1 moves to +x, env 0 to -x
    with pytest.raises(RuntimeError, match="step_wait"):
        pool.reset([0, 0])
    (obs1, *_), (obs0, *_) = pool.step_wait()
    assert obs1["state"][0] > starts[1]["state"][0] and obs0["state"][0] < starts[0]["state"][0]
    with pytest.raises(RuntimeError, match="no step is under way"):
        pool.step_wait()


def test_bad_arguments_are_refused(pool):
    with pytest.raises(ValueError, match="indices"):
        pool.step(actions(np.random.default_rng(0), 1), indices=[2])
    with pytest.raises(ValueError, match="2 envs"):
        pool.reset([0])
    with pytest.raises(UserError, match=">= 1"):
        EnvPool(explore_env, 0)
    with pytest.raises(UserError, match="start method"):
        EnvPool(explore_env, 1, context="fork")
    with pytest.raises(UserError, match="spin must be >= 0"):
        EnvPool(explore_env, 1, spin=-0.001)
    with pytest.raises(TypeError, match="module-level function or a functools.partial"):
        EnvPool(lambda i: explore_env(i), 1)


def test_an_env_view_is_one_env_of_the_pool(pool):
    view, fresh = EnvView(pool, 1), explore_env(1, base=100)
    try:
        assert same(view.reset(seed=21)[0], fresh.reset(seed=21)[0])
        act = np.array([0.5, -0.5, 0.2, 0.0], np.float32)
        got, want = view.step(act), fresh.step(act)
        assert same(got[0], want[0]) and got[1:4] == want[1:4]
    finally:
        fresh.close()


def worker_cpu_seconds(env) -> float:
    return time.process_time()


def test_a_worker_polls_only_while_its_parent_answers_quickly():
    # Lockstep stepping: a worker polls for its next command (spin) instead of blocking. A parent that is slow
    # between commands (learner updates) must not have its CPU taken: after one long wait the worker blocks at once.
    spin, pause, commands = 0.1, 0.25, 6
    with EnvPool(explore_env, 1, spin=spin) as p:
        p.reset([0])
        p.apply(worker_cpu_seconds)  # the first waits: the worker polls once (its last wait was short)
        start = p.apply(worker_cpu_seconds)[0]
        for _ in range(commands):
            time.sleep(pause)
            p.step([np.zeros(4, np.float32)])
        slow = p.apply(worker_cpu_seconds)[0] - start
        start = p.apply(worker_cpu_seconds)[0]
        for _ in range(commands):
            p.step([np.zeros(4, np.float32)])
        fast = p.apply(worker_cpu_seconds)[0] - start
    # Polling through every slow wait would cost ~commands * spin = 0.6 s of worker CPU; one poll costs <= spin.
    assert slow < spin + 0.1, slow
    assert fast < 0.5, fast  # fast commands: the worker's own steps, no long polls


def test_spin_does_not_change_what_the_pool_returns():
    results = []
    for spin in (0.0, 0.005):
        with EnvPool(explore_env, 2, spin=spin) as p:
            rng, got = np.random.default_rng(3), [p.reset([5, 6])]
            got += [p.step(actions(rng, 2)) for _ in range(EPISODE)]
            results.append(got)
    for a, b in zip(*results):
        for x, y in zip(a, b):
            assert same(x[0], y[0])


def test_worker_exception_is_a_runtime_error_and_the_pool_goes_on():
    with EnvPool(failing_env, 2) as p:
        p.reset([0, 1])
        good = np.zeros(4, np.float32)
        bad = np.array([0, 0, 0, 1], np.float32)
        with pytest.raises(RuntimeError, match=r"env worker 1 failed: grip command out of range") as err:
            p.step([good, bad])
        assert any("FailsOnGrip" in note or "ValueError" in note for note in err.value.__notes__)
        assert len(p.step([good, good])) == 2  # both answers were read: the pipes are still in step


def test_failures_while_building_are_reported():
    with pytest.raises(RuntimeError, match="env worker 1 failed: no such scene file for env 1"):
        EnvPool(broken_factory, 2)
    with pytest.raises(UserError, match="max-contact-force"):
        EnvPool(refusing_factory, 1, context="spawn")


def test_dead_worker_is_an_error_not_a_hang():
    p = EnvPool(explore_env, 2)
    try:
        p.reset([0, 1])
        start = time.monotonic()
        with pytest.raises(RuntimeError, match=r"env worker 0 died \(exited with code 3\)"):
            p.apply(exit_now, [(3,)], indices=[0])
        with pytest.raises(RuntimeError, match="env worker 0 died"):
            p.step(actions(np.random.default_rng(0), 2))
        assert time.monotonic() - start < 10
        assert len(p.step(actions(np.random.default_rng(0), 1), indices=[1])) == 1
    finally:
        p.close()
        p.close()  # idempotent
    assert p.closed and not any(proc.is_alive() for proc in p._procs)
    with pytest.raises(RuntimeError, match="closed"):
        p.reset([0, 1])


SCRIPT = """
import functools, sys, time
sys.path.insert(0, {tests!r})
from test_vector_pool import explore_env
from tacex_dsrl.vector import EnvPool, EnvView

if __name__ == "__main__":
    pool = EnvPool(explore_env, 2)
    print(" ".join(str(p.pid) for p in pool._procs), flush=True)
    time.sleep(60)
"""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ")[1][0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.slow
def test_workers_do_not_outlive_a_killed_parent(tmp_path):
    script = tmp_path / "parent.py"
    script.write_text(textwrap.dedent(SCRIPT.format(tests=os.path.dirname(__file__))))
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True, cwd=os.getcwd())
    try:
        pids = [int(p) for p in parent.stdout.readline().split()]
        assert len(pids) == 2 and all(_alive(p) for p in pids)
        parent.kill()
        parent.wait(10)
        deadline = time.monotonic() + 20
        while any(_alive(p) for p in pids) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not any(_alive(p) for p in pids)
    finally:
        parent.kill()
