"""IQL, the offline learner: its losses by hand, the state standardization, round trips, and that it learns."""

import dataclasses

import numpy as np
import pytest
import torch

from tacex_dsrl import losses
from tacex_dsrl.checkpoint import load_tensors, save_tensors
from tacex_dsrl.config import EncoderConfig, IQLConfig, LearnerConfig, SACConfig
from tacex_dsrl.errors import UserError
from tacex_dsrl.learner import IQLLearner, SACLearner, load_learner
from tacex_dsrl.networks import Actor, Encoder
from tacex_dsrl.replay import ReplayBuffer
from tacex_dsrl.types import Observation, ObservationSpec

SPEC = ObservationSpec(tactile_shape=(2, 2, 3), state_dim=2)
pytestmark = pytest.mark.usefixtures("one_torch_thread")
NORMALIZED = LearnerConfig(
    encoder=EncoderConfig(frozen=True, frozen_dim=8, normalize_state=True), sac=SACConfig(hidden=(32, 32))
)


def test_expectile_loss_by_hand_weighs_underestimates_by_tau():
    diff = torch.tensor([2.0, -1.0])
    loss, info = losses.expectile_loss(diff, 0.8)
    assert loss.item() == pytest.approx((0.8 * 4.0 + 0.2 * 1.0) / 2)
    assert info["value/advantage"] == pytest.approx(0.5)
    assert losses.expectile_loss(diff, 0.5)[0].item() == pytest.approx(0.5 * (4.0 + 1.0) / 2)


def test_advantage_weighted_loss_by_hand_and_its_weight_bound():
    log_prob, adv = torch.tensor([-1.0, -2.0]), torch.tensor([0.0, 1.0])
    loss, info = losses.advantage_weighted_loss(log_prob, adv, temperature=2.0, max_weight=100.0)
    w = np.exp([0.0, 2.0])
    assert loss.item() == pytest.approx(-(w[0] * -1.0 + w[1] * -2.0) / 2)
    capped, _ = losses.advantage_weighted_loss(log_prob, torch.tensor([0.0, 50.0]), 2.0, 5.0)
    assert capped.item() == pytest.approx(-(1.0 * -1.0 + 5.0 * -2.0) / 2)
    bc, _ = losses.advantage_weighted_loss(log_prob, adv, temperature=0.0, max_weight=100.0)
    assert bc.item() == pytest.approx(1.5), "temperature 0 is behaviour cloning"


def test_the_actor_log_prob_of_given_actions_equals_the_sampling_log_prob():
    torch.manual_seed(0)
    actor = Actor(3, 2, SACConfig(hidden=(8,), action_magnitude=2.0))
    s = torch.randn(64, 3)
    a, logp = actor(s)
    keep = a.abs().max(-1).values < 1.99  # atanh is ill-conditioned at the bounds
    assert keep.sum() > 40
    assert actor.log_prob(s, a)[keep].detach().numpy() == pytest.approx(logp[keep].detach().numpy(), abs=1e-3)


def _obs(state, n=None):
    state = torch.as_tensor(state, dtype=torch.float32)
    return Observation(tactile=torch.zeros(len(state), 2, 2, 3), state=state)


def test_a_normalizing_encoder_standardizes_the_state_and_only_the_state():
    enc = Encoder(SPEC, NORMALIZED.encoder)
    raw = Encoder(SPEC, dataclasses.replace(NORMALIZED.encoder, normalize_state=False))
    raw.load_state_dict({k: v for k, v in enc.state_dict().items() if not k.startswith("state_")})
    enc.set_state_statistics(torch.tensor([0.1, -0.2]), torch.tensor([0.01, 0.0]))
    obs = _obs([[0.11, -0.2]])
    feats, raw_feats = enc(obs), raw(obs)
    # the std floor keeps a constant dimension finite
    assert feats["latent"].numpy() == pytest.approx(np.array([[1.0, 0.0]]), abs=1e-4)
    assert torch.equal(feats["tactile"], raw_feats["tactile"])
    with pytest.raises(ValueError, match="normalize_state"):
        raw.set_state_statistics(torch.zeros(2), torch.ones(2))
    with pytest.raises(ValueError, match="shape"):
        enc.set_state_statistics(torch.zeros(3), torch.ones(3))


def test_iql_round_trip_keeps_the_statistics_the_expectile_and_the_next_update(tmp_path):
    torch.manual_seed(0)
    buf = _bandit_buffer(200)
    learner = IQLLearner(SPEC, 2, NORMALIZED, iql=IQLConfig(expectile=0.9, temperature=1.0))
    learner.encoder.set_state_statistics(torch.tensor([0.5, 0.5]), torch.tensor([2.0, 3.0]))
    for _ in range(3):
        learner.update(buf.sample(16))
    learner.save(tmp_path / "iql.safetensors")
    loaded = load_learner(tmp_path / "iql.safetensors")
    assert isinstance(loaded, IQLLearner) and loaded.iql == learner.iql
    assert torch.equal(loaded.encoder.state_std, torch.tensor([2.0, 3.0]))
    batch = buf.sample(16)
    assert torch.equal(learner.act(batch.obs, deterministic=True), loaded.act(batch.obs, deterministic=True))
    assert learner.update(batch) == loaded.update(batch)


def test_a_checkpoint_written_before_normalize_state_existed_still_loads(tmp_path):
    learner = SACLearner(SPEC, 2, dataclasses.replace(NORMALIZED, encoder=EncoderConfig(frozen=True, frozen_dim=8)))
    learner.save(tmp_path / "sac.safetensors")
    tensors, meta = load_tensors(tmp_path / "sac.safetensors")
    del meta["learner"]["config"]["encoder"]["normalize_state"]  # as files of earlier versions read
    save_tensors(tmp_path / "old.safetensors", tensors, meta)
    loaded = load_learner(tmp_path / "old.safetensors")
    obs = _obs([[0.3, -0.4]])
    assert torch.equal(learner.act(obs, deterministic=True), loaded.act(obs, deterministic=True))


def test_iql_config_refuses_values_outside_their_ranges():
    for bad in ({"expectile": 1.0}, {"expectile": 0.0}, {"temperature": -1.0}, {"max_weight": 0.0}):
        with pytest.raises(UserError, match="IQL"):
            IQLConfig(**bad)


def _bandit_buffer(n, scale=1.0, seed=0):
    """One-step episodes, uniform actions; reward 1 - 4 (a0 - 0.6 sign(s0))^2, best at a0 = +-0.6 by sign(s0)."""
    rng = np.random.default_rng(seed)
    buf = ReplayBuffer(SPEC, 2, capacity=n, seed=seed)
    for _ in range(n):
        s = rng.uniform(-1, 1, 2)
        a = rng.uniform(-1, 1, 2)
        r = 1.0 - 4.0 * (a[0] - 0.6 * np.sign(s[0])) ** 2
        obs = {"tactile": np.zeros((2, 2, 3)), "state": scale * s}
        buf.add(obs, a, r, 0.99, True, obs)
    return buf


def _policy_reward(learner, scale, n=512):
    s = np.random.default_rng(7).uniform(-1, 1, (n, 2))
    a = learner.act(_obs(scale * s), deterministic=True).numpy()
    return float(np.mean(1.0 - 4.0 * (a[:, 0] - 0.6 * np.sign(s[:, 0])) ** 2))


def _train(temperature, scale, updates=1500):
    torch.manual_seed(0)
    buf = _bandit_buffer(2000, scale)
    learner = IQLLearner(SPEC, 2, NORMALIZED, iql=IQLConfig(temperature=temperature))
    states = buf.fields["obs/state"][: len(buf)]
    learner.encoder.set_state_statistics(torch.from_numpy(states.mean(0)), torch.from_numpy(states.std(0)))
    for _ in range(updates):
        learner.update(buf.sample(128))
    return _policy_reward(learner, scale)


def test_iql_picks_the_best_data_action_where_behaviour_cloning_averages_them():
    # The data's actions are uniform: cloning them gives a0 ~ 0 (reward 1 - 4 * 0.36 = -0.44 on average);
    # IQL's advantage weights move a0 towards +-0.6 by the state, at centimetre state scale too.
    bc = _train(temperature=0.0, scale=1.0)
    iql = _train(temperature=3.0, scale=1.0)
    iql_cm = _train(temperature=3.0, scale=0.01)
    assert bc < -0.2
    assert iql > 0.5 and iql_cm > 0.5
