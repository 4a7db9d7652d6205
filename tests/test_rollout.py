"""The rollout core: chunk execution, the collect step, evaluation and the observation converter."""

import numpy as np
import pytest
import torch

from policies.noise import NoiseSpace
from tacex_dsrl.config import TrainConfig
from tacex_dsrl.replay import ReplayBuffer
from tacex_dsrl.rollout import ChunkedEnv, Collector, evaluate, steering_noise, success_rate
from tacex_dsrl.types import ObservationSpec, resize_uint8


class CountingEnv:
    """A flat env whose state is the step count; episodes end after ``length`` steps with success if it is even."""

    def __init__(self, length: int = 5, state_dim: int = 3):
        self.unwrapped, self.length, self.state_dim = self, length, state_dim
        self.t, self.seeds, self.actions = 0, [], []

    def _obs(self):
        return {"state": np.full(self.state_dim, self.t, np.float32), "image": np.full((8, 8, 3), self.t, np.uint8)}

    def reset(self, seed=None):
        self.t = 0
        self.seeds.append(seed)
        return self._obs(), {"seed": seed}

    def step(self, action):
        self.t += 1
        self.actions.append(np.asarray(action))
        done = self.t >= self.length
        return self._obs(), float(self.t), done, False, {"is_success": done and self.length % 2 == 0}


class RecordingLearner:
    """Acts with a constant, counts updates and records what each update was told."""

    device = "cpu"

    def __init__(self, action_dim: int):
        self.action_dim, self.acted, self.updates = action_dim, [], []

    def act(self, obs, deterministic=False):
        self.acted.append(obs.state[0, 0].item())
        return torch.full((1, self.action_dim), 0.5)

    def update(self, batch, bonus=True):
        self.updates.append((batch.actions.shape[0], bonus))
        return {"losses/critic": 0.0}


class ChunkDecoder:
    """Decodes a chunk whose action k is k + the noise's first value, so tests can see which actions ran."""

    def __init__(self):
        self.seen = []

    def decode(self, obs, noise):
        self.seen.append((obs["state"][0], noise))
        return (torch.arange(50, dtype=torch.float32)[:, None].repeat(1, 7) + noise[0, 0, 0]).reshape(1, 50, 7)


def test_the_collector_acts_randomly_through_the_warmup_then_updates_utd_times_per_transition():
    env, learner = CountingEnv(length=100), RecordingLearner(2)
    spec = ObservationSpec(state_dim=3)
    buffer = ReplayBuffer(spec, 2, 50)
    schedule = TrainConfig(batch_size=4, discount=0.9, utd=3, warmup_steps=4, query_frequency=1)
    seen = []
    collector = Collector(
        env,
        buffer,
        schedule,
        warmup=lambda obs, first: np.full(2, -1.0),
        learner=learner,
        prepare_batch=lambda b, step: seen.append(step) or b,
        bonus_active=lambda step: step > 5,
    )
    collector.reset(seed=7)
    transitions = [collector.step() for _ in range(8)]
    # steps 0-3 are warm-up actions; the learner acts from the 5th observation (state 4) on
    assert [t.action[0] for t in transitions] == [-1.0] * 4 + [0.5] * 4 and learner.acted == [4.0, 5.0, 6.0, 7.0]
    # updates follow the transition that completes the warm-up (env step 4) and every later one
    assert (
        collector.counters.updates == len(learner.updates) == 3 * 5
        and seen == [4] * 3 + [5] * 3 + [6] * 3 + [7] * 3 + [8] * 3
    )
    assert [b for _, b in learner.updates] == [False] * 6 + [True] * 9 and {n for n, _ in learner.updates} == {4}
    # the buffer holds (s, a, r, gamma, s') in order, observations as the spec converts them
    np.testing.assert_array_equal(buffer.fields["obs/state"][:8, 0], np.arange(8))
    np.testing.assert_array_equal(buffer.fields["next_obs/state"][:8, 0], np.arange(1, 9))
    np.testing.assert_array_equal(buffer.fields["rewards"][:8], np.arange(1, 9))
    np.testing.assert_allclose(buffer.fields["discounts"][:8], 0.9)
    assert transitions[0].first and not any(t.first for t in transitions[1:]) and env.seeds == [7]


def test_a_chunk_transition_counts_its_env_steps_and_is_stored_with_its_discounted_return():
    env, decoder = CountingEnv(length=30), ChunkDecoder()
    space = NoiseSpace("tiled", 50, 32)
    chunked = ChunkedEnv(env, decoder, query_frequency=20, to_noise=steering_noise(space))
    buffer = ReplayBuffer(ObservationSpec(state_dim=3), 32, 10)
    schedule = TrainConfig(batch_size=2, discount=0.5, utd=1, warmup_steps=1000, query_frequency=20)
    collector = Collector(chunked, buffer, schedule, warmup=lambda obs, first: np.full(32, 0.25, np.float32))
    collector.reset()
    first, second = collector.step(), collector.step()
    assert first.env_steps == 20 and second.env_steps == 10 and second.terminated  # the episode ends at step 30
    assert collector.counters.env_step == 30 and collector.counters.transitions == 2
    # the decoder saw the query's observation: the reset's, then the first chunk's last one
    assert [s for s, _ in decoder.seen] == [0.0, 20.0]
    # executed actions are the chunk's first 20, offset by the steering noise (tiled w)
    np.testing.assert_allclose([a[0] for a in env.actions[:20]], np.arange(20) + 0.25)
    expected = sum(0.5**i * r for i, r in enumerate(range(1, 21)))
    assert buffer.fields["rewards"][0] == pytest.approx(expected) and buffer.fields["discounts"][0] == 0.5**20
    assert buffer.fields["discounts"][1] == 0.5**10 and buffer.fields["dones"][1] == 1.0
    assert collector.episode_return == sum(range(1, 31))


class FrameEnv(CountingEnv):
    """CountingEnv that renders images only on request, as tasks.libero_env does; a frame shows its step."""

    def __init__(self, length):
        super().__init__(length)
        self.requests, self.frame, self.pending = [], 0, False

    def request_images(self):
        self.requests.append(self.t)
        self.pending = True

    def reset(self, seed=None):
        self.pending = True  # a reset renders
        return super().reset(seed)

    def _obs(self):
        if self.pending:
            self.frame, self.pending = self.t, False
        return {"state": np.full(3, self.t, np.float32), "image": np.full((8, 8, 3), self.frame, np.uint8)}

    def render_images(self):
        self.frame = self.t
        return {"image": np.full((8, 8, 3), self.frame, np.uint8)}


def test_a_recorder_gets_every_frame_and_without_one_images_render_only_for_the_next_query():
    env = FrameEnv(length=45)
    chunked = ChunkedEnv(env, ChunkDecoder(), query_frequency=20)
    noise = torch.zeros(1, 50, 32)
    chunked.reset()
    obs, *_ = chunked.step(noise)
    assert env.requests == [19] and obs["image"][0, 0, 0] == 20
    frames = []
    chunked.recorder = lambda e, o: frames.append(int(o["image"][0, 0, 0]))
    chunked.reset()
    for _ in range(3):
        obs, _, term, _, info = chunked.step(noise)
    assert term and frames == list(range(46)) and len(info["rewards"]) == 5  # reset frame + one per step


def test_evaluate_resets_episode_i_with_seed_plus_i_and_reports_each_episode():
    env = CountingEnv(length=4)
    stats = evaluate(env, lambda obs: np.zeros(2), episodes=3, seed=10)
    assert env.seeds == [10, 11, 12] and [s.reset_info["seed"] for s in stats] == [10, 11, 12]
    assert all(s.steps == 4 and s.episode_return == 10.0 and s.success for s in stats) and success_rate(stats) == 1.0
    odd = evaluate(CountingEnv(length=3), lambda obs: np.zeros(2), episodes=2, seed=0)
    assert success_rate(odd) == 0.0 and odd[0].steps == 3


def test_the_converter_resizes_like_the_head_and_round_trips_through_json():
    spec = ObservationSpec((4, 4, 3), None, 2)
    rng = np.random.default_rng(0)
    obs = {"image": rng.integers(0, 255, (8, 8, 3), dtype=np.uint8), "state": np.arange(2.0), "tactile": np.ones(3)}
    stored = spec.convert(obs)
    assert set(stored) == {"image", "state"} and stored["state"].dtype == np.float32
    expected = resize_uint8(torch.as_tensor(obs["image"])[None], (4, 4))[0].numpy()
    np.testing.assert_array_equal(stored["image"], expected)
    batched = spec.observation(obs)
    assert batched.tactile is None and torch.equal(batched.image[0], torch.as_tensor(expected))
    # a batch along a leading axis stays a batch, and a converted observation converts to itself
    assert spec.observation({k: np.stack([v, v]) for k, v in stored.items()}).image.shape == (2, 4, 4, 3)
    np.testing.assert_array_equal(spec.convert(stored)["image"], stored["image"])
    assert ObservationSpec.from_dict(spec.to_dict()) == spec
    assert ObservationSpec(state_dim=3).convert(np.arange(3.0))["state"].tolist() == [0.0, 1.0, 2.0]


class PoolEnv(CountingEnv):
    """CountingEnv with the spaces an ``EnvPool`` worker reports; its episode length is its reset seed."""

    observation_space = action_space = None

    def reset(self, seed=None):
        self.length = seed
        return super().reset(seed)


def pool_env(i: int):
    """Worker i's env for the pool tests (module level, so the pool can pickle it)."""
    from tacex_dsrl.rollout import ChunkRunner

    return ChunkRunner(PoolEnv())


class OverlapLearner(RecordingLearner):
    """Records, per update, whether the pool's chunks were running meanwhile."""

    def __init__(self, action_dim: int, venv):
        super().__init__(action_dim)
        self.venv, self.during_step = venv, []

    def act(self, obs, deterministic=False):
        return torch.full((obs.state.shape[0], self.action_dim), 0.5)

    def update(self, batch, bonus=True):
        self.during_step.append(self.venv._pending is not None)
        return super().update(batch, bonus)


@pytest.mark.slow
def test_the_vector_collector_decodes_once_per_query_and_updates_while_the_chunks_run():
    from tacex_dsrl.rollout import ChunkedEnvPool, VectorCollector
    from tacex_dsrl.vector import EnvPool

    class BatchDecoder(ChunkDecoder):
        def decode(self, obs, noise):
            self.seen.append((np.asarray(obs["state"])[:, 0].tolist(), noise.shape[0]))
            return torch.arange(50, dtype=torch.float32)[None, :, None].repeat(noise.shape[0], 1, 7)

    space, decoder = NoiseSpace("tiled", 50, 32), BatchDecoder()
    with EnvPool(pool_env, 2) as pool:
        venv = ChunkedEnvPool(pool, decoder, query_frequency=10, to_noise=steering_noise(space))
        learner = OverlapLearner(32, venv)
        buffer = ReplayBuffer(ObservationSpec(state_dim=3), 32, 20)
        schedule = TrainConfig(batch_size=2, discount=0.5, utd=2, warmup_steps=10, query_frequency=10)
        collector = VectorCollector(venv, buffer, schedule, lambda o, f: np.zeros(32, np.float32), learner)
        collector.reset([25, 10])  # env 0 runs 25 steps (chunks of 10, 10, 5), env 1 one chunk of 10
        steps = []
        while collector.active:
            steps.append([(i, t.env_steps, n) for i, t, n in collector.step()])
        collector.end_round()
    assert steps == [[(0, 10, 10), (1, 10, 20)], [(0, 10, 30)], [(0, 5, 35)]]  # env 1 waits once done
    # one decode per query, of the active envs' observations together
    assert decoder.seen == [([0.0, 0.0], 2), ([10.0], 1), ([20.0], 1)]
    # the transition completing the 10-step warm-up and every later one earned utd=2 updates; the first four
    # ran while the next chunks were in the workers, the last two at the round's end
    assert len(learner.updates) == 2 * 4 and learner.during_step == [True] * 6 + [False] * 2
    np.testing.assert_array_equal(buffer.fields["obs/state"][:4, 0], [0, 0, 10, 20])  # stored in env order
    assert collector.episode_return == [sum(range(1, 26)), sum(range(1, 11))]
