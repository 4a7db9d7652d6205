"""Learner round trips, determinism, and one full update at image + tactile sizes."""

import dataclasses

import numpy as np
import pytest
import torch

from tacex_dsrl.config import DynamicsConfig, EncoderConfig, LearnerConfig, SACConfig
from tacex_dsrl.learner import MaxInfoSACLearner, SACLearner, load_learner
from tacex_dsrl.replay import ReplayBuffer
from tacex_dsrl.types import ObservationSpec
from tacex_dsrl.weights import parse_weights

SPEC = ObservationSpec(image_shape=(16, 16, 3), tactile_shape=(4, 8, 3), state_dim=5)
SMALL = LearnerConfig(
    encoder=EncoderConfig(cnn_channels=(4, 4), visual_latent_dim=6, tactile_hidden=(16,), tactile_latent_dim=6),
    sac=SACConfig(hidden=(16, 16)),
    dynamics=DynamicsConfig(num_members=3, hidden=(16,)),
)


def make_buffer(seed=0, n=40):
    rng = np.random.default_rng(seed)
    buf = ReplayBuffer(SPEC, 3, capacity=n, seed=seed)
    for _ in range(n):
        obs = {
            "image": rng.integers(0, 256, (16, 16, 3)),
            "tactile": rng.random((4, 8, 3)) * 5,
            "state": rng.normal(size=5),
        }
        nxt = {
            "image": rng.integers(0, 256, (16, 16, 3)),
            "tactile": rng.random((4, 8, 3)) * 5,
            "state": rng.normal(size=5),
        }
        buf.add(obs, rng.uniform(-1, 1, 3), float(rng.random() < 0.2), 0.98, False, nxt)
    return buf


def make(kind, seed=0):
    torch.manual_seed(seed)
    if kind == "sac":
        return SACLearner(SPEC, 3, SMALL)
    return MaxInfoSACLearner(SPEC, 3, parse_weights("1,1,0"), SMALL)


@pytest.mark.parametrize("kind", ["sac", "maxinfo"])
def test_same_seed_gives_the_same_numbers(kind):
    infos = []
    for _ in range(2):
        learner, buf = make(kind), make_buffer()
        torch.manual_seed(1)
        infos.append([learner.update(buf.sample(8)) for _ in range(3)])
    assert infos[0] == infos[1]


@pytest.mark.parametrize("kind", ["sac", "maxinfo"])
def test_save_load_round_trip_gives_identical_outputs_and_updates(tmp_path, kind):
    learner, buf = make(kind), make_buffer()
    for _ in range(3):
        learner.update(buf.sample(8))
    learner.save(tmp_path / "learner.safetensors")
    loaded = load_learner(tmp_path / "learner.safetensors")
    batch = buf.sample(8)
    assert torch.equal(learner.act(batch.obs, deterministic=True), loaded.act(batch.obs, deterministic=True))
    # optimizer states, alpha/lambda and target networks came back too: the next update is identical
    torch.manual_seed(5)
    a = learner.update(batch)
    torch.manual_seed(5)
    b = loaded.update(batch)
    assert a == b
    assert loaded.num_updates == learner.num_updates


def test_loading_a_checkpoint_from_another_config_is_refused(tmp_path):
    make("sac").save(tmp_path / "sac.safetensors")
    other = SACLearner(SPEC, 3, dataclasses.replace(SMALL, sac=SACConfig(hidden=(32, 32))))
    with pytest.raises(ValueError, match="different config"):
        other.load(tmp_path / "sac.safetensors")
    with pytest.raises(ValueError, match="different kind"):
        make("maxinfo").load(tmp_path / "sac.safetensors")


def test_updates_learn_the_critic_and_keep_actions_in_bounds():
    learner, buf = make("maxinfo"), make_buffer()
    batch = buf.sample(32)
    # the bonus in the target moves while the ensemble learns, so compare averages, not single steps
    infos = [learner.update(batch) for _ in range(200)]
    critic = [i["losses/critic"] for i in infos]
    assert np.mean(critic[-10:]) < 0.8 * np.mean(critic[:10])
    a = learner.act(batch.obs)
    assert a.shape == (32, 3) and a.abs().max() <= SMALL.sac.action_magnitude
    last = infos[-1]
    for key in ("bonus/visual", "bonus/tactile", "bonus/latent", "bonus/lambda", "bonus/gain", "temperature/alpha"):
        assert np.isfinite(last[key]), key
    assert infos[-1]["losses/dynamics"] < 0.5 * infos[0]["losses/dynamics"]


def test_paper_defaults():
    cfg = LearnerConfig()
    assert (
        cfg.train.batch_size,
        cfg.train.discount,
        cfg.train.utd,
        cfg.train.warmup_steps,
        cfg.train.query_frequency,
    ) == (256, 0.999, 20, 500, 20)
    assert (cfg.sac.actor_lr, cfg.sac.critic_lr, cfg.sac.temperature_lr, cfg.sac.tau) == (1e-4, 3e-4, 3e-4, 0.005)
    assert cfg.sac.hidden == (128, 128, 128) and cfg.sac.action_magnitude == 1.0 and cfg.sac.target_entropy is None
    assert cfg.encoder.cnn_channels == (32, 32, 32, 32) and cfg.encoder.visual_latent_dim == 50
    assert cfg.encoder.tactile_hidden == (256, 256)
    d = cfg.dynamics
    assert (d.lambda_lr, d.init_lambda, d.lr, d.weight_decay, d.num_members, d.hidden) == (
        3e-4,
        1.0,
        1e-3,
        1e-4,
        5,
        (256, 256),
    )
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.train.batch_size = 1  # type: ignore[misc]
    learner = SACLearner(ObservationSpec(state_dim=3), 4)
    assert learner.target_entropy == -4.0


def test_dynamics_model_fits_state_transitions_inside_the_learner():
    # state-only, so the targets do not drift with a training encoder
    spec = ObservationSpec(state_dim=4)
    learner = MaxInfoSACLearner(spec, 2, parse_weights("0,0,1"), SMALL)
    rng = np.random.default_rng(0)
    buf = ReplayBuffer(spec, 2, 64)
    for _ in range(64):
        s, a = rng.normal(size=4), rng.uniform(-1, 1, 2)
        buf.add({"state": s}, a, 0.0, 0.99, False, {"state": np.tanh(s) + 0.1 * np.r_[a, a]})
    batch = buf.sample(64)
    first = learner.update(batch)
    for _ in range(300):
        last = learner.update(batch)
    assert last["losses/dynamics"] < 0.3 * first["losses/dynamics"]


def test_load_learner_rebuilds_a_drq_checkpoint(tmp_path):
    from tacex_dsrl.learner import DrQLearner

    learner = DrQLearner(SPEC, 3, SMALL)
    learner.save(tmp_path / "drq.safetensors")
    loaded = load_learner(tmp_path / "drq.safetensors")
    batch = make_buffer().sample(4)
    assert type(loaded) is DrQLearner
    assert torch.equal(learner.act(batch.obs, deterministic=True), loaded.act(batch.obs, deterministic=True))


def test_a_default_learner_uses_the_paper_constants():
    """test_paper_defaults checks the config; this checks that the learner built from it runs with those values."""
    spec = ObservationSpec(state_dim=3)
    learner = MaxInfoSACLearner(spec, 2, parse_weights("0,0,1"))
    sac, dyn = LearnerConfig().sac, LearnerConfig().dynamics
    lrs = {name: {g["lr"] for g in opt.param_groups} for name, opt in learner.optimizers().items()}
    assert lrs == {
        "actor_opt": {sac.actor_lr},
        "critic_opt": {sac.critic_lr},
        "alpha_opt": {sac.temperature_lr},
        "dynamics_opt": {dyn.lr},
        "lambda_opt": {dyn.lambda_lr},
    }
    assert isinstance(learner.curiosity.dynamics_opt, torch.optim.AdamW)
    assert {g["weight_decay"] for g in learner.curiosity.dynamics_opt.param_groups} == {dyn.weight_decay}
    held = lambda opt: {id(p) for g in opt.param_groups for p in g["params"]}  # noqa: E731
    assert held(learner.actor_opt) == {id(p) for p in learner.actor.parameters()}
    assert held(learner.critic_opt) == {id(p) for p in [*learner.critic.parameters(), *learner.encoder.parameters()]}
    assert learner.lam.item() == pytest.approx(dyn.init_lambda)

    rng = np.random.default_rng(0)
    buf = ReplayBuffer(spec, 2, capacity=32, seed=0)
    for _ in range(32):
        buf.add({"state": rng.normal(size=3)}, rng.uniform(-1, 1, 2), 0.0, 0.99, False, {"state": rng.normal(size=3)})
    old_critic = [p.detach().clone() for p in learner.target_critic.parameters()]
    old_actor = [p.detach().clone() for p in learner.target_actor.parameters()]
    learner.update(buf.sample(16))
    for old, target, online in (
        (old_critic, learner.target_critic, learner.critic),
        (old_actor, learner.target_actor, learner.actor),
    ):
        for o, t, p in zip(old, target.parameters(), online.parameters()):  # tau = 0.005 Polyak averaging
            torch.testing.assert_close(t, o + sac.tau * (p.detach() - o))
        assert any(not torch.equal(o, t) for o, t in zip(old, target.parameters()))


def test_frozen_tactile_features_skip_only_the_maps_that_sense_no_force():
    """The row-sparse frozen tactile features equal tanh(Linear(symlog(map))) over every map, zero maps included."""
    from tacex_dsrl.networks import FrozenFeatures, symlog
    from tacex_dsrl.types import Observation

    spec = ObservationSpec(tactile_shape=(8, 16, 3), state_dim=2)
    torch.manual_seed(0)
    frozen = FrozenFeatures(spec, 6)
    maps = torch.zeros(7, 8, 16, 3)
    maps[1, 2, 3] = torch.tensor([2.0, -0.5, 0.25])  # one taxel of one map senses force
    maps[4] = torch.randn(8, 16, 3).clamp_min(0)  # a dense map
    maps[6, 7, 15, 1] = -3.0  # shear only
    feats = frozen(Observation(tactile=maps, state=torch.zeros(7, 2)))["tactile"]
    linear = frozen.tactile[0]
    dense = torch.tanh(linear(symlog(maps).flatten(1)))
    torch.testing.assert_close(feats, dense, rtol=0, atol=1e-6)
    assert (feats[1] - feats[0]).abs().max() > 1e-3 and (feats[6] - feats[0]).abs().max() > 1e-3
    empty = frozen(Observation(tactile=torch.zeros(3, 8, 16, 3), state=torch.zeros(3, 2)))["tactile"]
    torch.testing.assert_close(empty, torch.tanh(linear.bias).expand(3, -1), rtol=0, atol=1e-7)  # the bias alone


def test_the_dynamics_step_on_the_observed_predictions_equals_predicting_again():
    """Training the ensemble on ``observe``'s predictions is the step a fresh prediction gives, bit for bit."""
    learners = [make("maxinfo", seed=3), make("maxinfo", seed=3)]
    batch = make_buffer(seed=2).sample(8)
    for learner, reuse in zip(learners, (True, False)):
        cur = learner.curiosity
        feats = cur.features(batch.obs, learner.encoder(batch.obs))
        nxt = cur.features(batch.next_obs, learner.encoder(batch.next_obs))
        z, preds = cur.observe(feats, batch.actions)
        assert z.shape == (8,) and not z.requires_grad
        assert all(p.requires_grad and p.shape[:2] == (3, 8) for p in preds.values())
        cur.dynamics_step(
            feats, batch.actions, cur.targets(nxt, batch.next_obs), batch.rewards, preds if reuse else None
        )
    a, b = (dict(learner.curiosity.named_parameters()) for learner in learners)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    start = dict(make("maxinfo", seed=3).curiosity.named_parameters())
    assert not torch.equal(a["dynamics.net.layers.0.weight"], start["dynamics.net.layers.0.weight"])


def test_a_checkpoint_stepped_by_the_per_tensor_adam_resumes_on_the_fused_kernel(tmp_path):
    """Old checkpoints (torch's default Adam, per-tensor loop) load, and their optimizers step fused from then on."""
    learner, buf = make("maxinfo"), make_buffer()
    for name, opt in learner.optimizers().items():  # an optimizer as the learner built them before fusing
        group = opt.param_groups[0]
        kind = type(opt)
        kwargs = {"weight_decay": group["weight_decay"]} if kind is torch.optim.AdamW else {}
        plain = kind(group["params"], lr=group["lr"], **kwargs)
        owner = learner.curiosity if name in ("dynamics_opt", "lambda_opt") else learner
        setattr(owner, name, plain)
    for _ in range(2):
        learner.update(buf.sample(8))
    assert all(not opt.param_groups[0]["fused"] for opt in learner.optimizers().values())
    learner.save(tmp_path / "old.safetensors")
    loaded = load_learner(tmp_path / "old.safetensors")
    assert all(opt.param_groups[0]["fused"] for opt in loaded.optimizers().values())
    batch = buf.sample(8)
    torch.manual_seed(5)
    a = learner.update(batch)
    torch.manual_seed(5)
    b = loaded.update(batch)
    assert a.keys() == b.keys()
    assert all(a[k] == pytest.approx(b[k], rel=1e-4, abs=1e-5) for k in a)  # the same rule, float rounding apart
