"""DPPO on LeRobot's π0 (policies.dppo): the stochastic chain, its log-prob, the update's scope, saving."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from policies import tiny as pf
from policies.dppo import (
    DPPOConfig,
    DPPODecoder,
    DPPOLearner,
    DPPORollout,
    denoise_discounts,
    dppo_config,
    make_chain,
    scoped_parameters,
)
from tacex_dsrl.errors import UserError
from tacex_dsrl.types import Observation, ObservationSpec

SPEC = ObservationSpec(state_dim=pf.STATE_DIM)


def _decoder():
    return pf.load_tiny("pi0", instruction=pf.TASK)  # a fresh π0 each call (the build is memoized)


def _observations(n: int) -> dict[str, np.ndarray]:
    obs = [pf.libero_observation(32, seed) for seed in range(n)]
    return {k: np.stack([o[k] for o in obs]) for k in obs[0]}


def _sampled(cfg: DPPOConfig = DPPOConfig(), n: int = 2, seed: int = 0):
    d = DPPODecoder.from_vla(_decoder(), cfg)
    noise = d.sample_noise(n, torch.Generator().manual_seed(seed))
    batch, chain, actions = d.sample(_observations(n), noise)
    return d, noise, batch, chain, actions


def test_chain_log_prob_is_the_sum_of_hand_computed_gaussian_log_densities():
    cfg = DPPOConfig()
    d, noise, batch, chain, actions = _sampled(cfg)
    k, n, sigma = cfg.num_steps, cfg.finetune_steps, cfg.sigma
    assert chain.states.shape == (2, n + 1, 50, 32) and chain.log_probs.shape == (2, n)
    # x_{k+1} - mean_k = sigma * eps_{k+1}: each fine-tuned step's density from its draw alone.
    eps = noise[:, k - n + 1 :]  # the draws of steps K-n .. K-1
    dims = 50 * 32
    hand = -0.5 * eps.double().pow(2).flatten(2).sum(-1) - dims * (math.log(sigma) + 0.5 * math.log(2 * math.pi))
    torch.testing.assert_close(chain.log_probs.double(), hand, rtol=1e-5, atol=1e-2)
    torch.testing.assert_close(chain.log_prob, chain.log_probs.sum(-1))
    # π0's ratio reads the real action dims (7 of the padded 32) of the whole chunk, clamped and averaged.
    elem = (-0.5 * eps.double().pow(2) - math.log(sigma) - 0.5 * math.log(2 * math.pi)).clamp(-5, 2)
    torch.testing.assert_close(chain.ratio_log_probs.double(), elem[..., :7].mean((-1, -2)), rtol=1e-5, atol=1e-5)
    # The same densities with LeRobot's own denoise_step for the velocity, and torch's Normal.
    chain_mod = d.chain
    prefix = chain_mod.prefix(batch)
    with torch.no_grad():
        for j in range(n):
            x = chain.states[:, j]
            t = torch.full((2,), 1.0 - (k - n + j) / k)
            v = chain_mod.model.denoise_step(prefix.state, prefix.pad_masks, prefix.past_key_values, x, t)
            lp = torch.distributions.Normal(x - v / k, sigma).log_prob(chain.states[:, j + 1]).flatten(1).sum(-1)
            torch.testing.assert_close(chain.log_probs[:, j], lp, rtol=1e-5, atol=1e-2)
    torch.testing.assert_close(actions, d.postprocessor(chain.states[:, -1, :, :7]).float())


def test_without_step_noise_the_chain_is_lerobots_own_sampler():
    d = DPPODecoder.from_vla(_decoder())
    noise = d.sample_noise(2, torch.Generator().manual_seed(1))
    batch, chain, _ = d.sample(_observations(2), noise, deterministic=True)
    pol = d.policy
    images, masks = pol._preprocess_images(batch)
    ref = pol.model.sample_actions(
        images,
        masks,
        batch["observation.language.tokens"],
        batch["observation.language.attention_mask"],
        pol.prepare_state(batch),
        noise=noise[:, 0],
        num_steps=10,
    )
    assert torch.equal(chain.states[:, -1], ref)


def test_ppo_ratio_is_exactly_one_before_the_first_update():
    d, _, batch, chain, _ = _sampled()
    recomputed = d.chain.log_probs(batch, chain.states)
    assert recomputed.requires_grad  # the fine-tuned steps carry gradients to action_out_proj
    assert torch.equal(recomputed.detach(), chain.log_probs)
    assert torch.equal((recomputed.detach() - chain.log_probs).exp(), torch.ones_like(chain.log_probs))
    ratio = (d.chain.ratio_terms(d.chain.log_densities(batch, chain.states)).detach() - chain.ratio_log_probs).exp()
    assert torch.equal(ratio, torch.ones_like(ratio))


def _rollout(d: DPPODecoder, learner: DPPOLearner, steps: int = 2, envs: int = 2) -> DPPORollout:
    n = steps * envs
    obs = _observations(n)
    noise = d.sample_noise(n, torch.Generator().manual_seed(5))
    batch, chain, _ = d.sample(obs, noise)
    state = torch.as_tensor(obs["state"]).reshape(steps, envs, -1)
    values = learner.value(Observation(state=state.reshape(n, -1))).reshape(steps, envs)
    rewards = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    shape = (steps, envs)
    return DPPORollout(
        Observation(state=state),
        batch,
        chain.states.reshape(steps, envs, *chain.states.shape[1:]),
        chain.ratio_log_probs.reshape(*shape, -1),
        values,
        rewards,
        torch.full(shape, 0.999**20),
        torch.tensor([[0.0, 0.0], [1.0, 0.0]]),
        torch.zeros(shape),
        torch.zeros(shape),
    )


@pytest.mark.parametrize("scope", ["action_out_proj", "action_projections"])
def test_after_an_update_only_the_selected_parameters_changed(scope):
    cfg = DPPOConfig(scope=scope, epochs=2, minibatches=2, actor_lr=1e-3, hidden=(16,))
    d = DPPODecoder.from_vla(_decoder(), cfg)
    learner = DPPOLearner(d.chain, SPEC, cfg)
    before = {k: v.clone() for k, v in d.policy.state_dict().items()}
    selected = {f"model.{n}" for n in scoped_parameters(d.chain.model, scope)}
    x_before = d.sample(_observations(2), d.sample_noise(2, torch.Generator().manual_seed(9)))[1].states
    info = learner.update(_rollout(d, learner))
    assert info["ppo/minibatch_steps"] == 4.0
    after = d.policy.state_dict()
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    assert changed == selected, (sorted(changed ^ selected))[:5]
    # The early steps use the frozen snapshot: the chain up to the first fine-tuned step is unchanged.
    noise = d.sample_noise(2, torch.Generator().manual_seed(9))
    x_after = d.sample(_observations(2), noise)[1].states
    assert torch.equal(x_before[:, 0], x_after[:, 0]) and not torch.equal(x_before[:, -1], x_after[:, -1])
    for name, snap in d.chain.snapshot.items():
        assert torch.equal(snap, before[name])
    # Only the trained tensors are in the actor's optimizer.
    held = {id(p) for group in learner.actor_opt.param_groups for p in group["params"]}
    assert held == {id(p) for p in d.chain.trainable.values()}


def test_fine_tuned_pi0_saves_as_a_lerobot_policy_directory(tmp_path):
    cfg = DPPOConfig(epochs=1, minibatches=1, actor_lr=1e-3, hidden=(16,))
    d = DPPODecoder.from_vla(_decoder(), cfg)
    learner = DPPOLearner(d.chain, SPEC, cfg)
    learner.update(_rollout(d, learner))
    out = d.save_pretrained(tmp_path / "dppo-pi0")
    for name in ("config.json", "model.safetensors", "policy_preprocessor.json", "policy_postprocessor.json"):
        assert (out / name).is_file(), name
    from policies.vla import load_decoder

    with pf.shrunk_pi0():
        back = load_decoder(out, instruction=pf.TASK)
    mine, theirs = d.policy.state_dict(), back.policy.state_dict()
    assert mine.keys() == theirs.keys()
    assert all(torch.equal(mine[k], theirs[k]) for k in mine)
    # LeRobot's own sampler of the saved policy (now num_inference_steps = 10) is the deterministic fine-tuned chain.
    assert back.policy.config.num_inference_steps == cfg.num_steps
    draws = d.sample_noise(1, torch.Generator().manual_seed(0))
    obs = pf.libero_observation(32, 0)
    torch.testing.assert_close(back.decode(obs, draws[:, 0]), d.sample(obs, draws, deterministic=True)[2])


def test_denoise_discounts_weight_the_final_step_most():
    torch.testing.assert_close(denoise_discounts(5, 0.9), torch.tensor([0.9**4, 0.9**3, 0.9**2, 0.9, 1.0]))


def test_unknown_fine_tune_scope_is_one_user_error_sentence():
    with pytest.raises(UserError) as err:
        DPPOConfig(scope="decoder_only")
    msg = str(err.value)
    assert "'decoder_only'" in msg and "action_out_proj" in msg and "action_expert" in msg and "\n" not in msg
    with pytest.raises(UserError, match="unknown DPPO setting"):
        dppo_config(clip_ratio=0.1)


def test_a_policy_without_a_denoising_chain_is_one_user_error_sentence():
    from lerobot.configs import FeatureType, PolicyFeature
    from lerobot.policies.act import ACTConfig, ACTPolicy

    act = ACTPolicy(
        ACTConfig(
            input_features={
                "observation.state": PolicyFeature(FeatureType.STATE, (8,)),
                "observation.environment_state": PolicyFeature(FeatureType.ENV, (2,)),
            },
            output_features={"action": PolicyFeature(FeatureType.ACTION, (7,))},
            dim_model=16,
            n_heads=2,
            dim_feedforward=32,
            n_encoder_layers=1,
            n_decoder_layers=1,
            chunk_size=4,
            n_action_steps=4,
            use_vae=False,
            pretrained_backbone_weights=None,
            device="cpu",
        )
    )
    with pytest.raises(UserError) as err:
        make_chain(act)
    msg = str(err.value)
    assert "'act'" in msg and "pi0" in msg and "\n" not in msg


@pytest.mark.parametrize(
    "kw", [{"finetune_steps": 11}, {"finetune_steps": 0}, {"sigma": 0.0}, {"gamma_denoise": 1.2}, {"clip": -0.01}]
)
def test_bad_dppo_settings_are_user_errors(kw):
    with pytest.raises(UserError):
        DPPOConfig(**kw)


def test_defaults_are_the_issue_hyperparameters():
    cfg = DPPOConfig()
    assert (cfg.sigma, cfg.num_steps, cfg.finetune_steps, cfg.gamma_denoise, cfg.scope) == (
        0.1,
        10,
        5,
        0.9,
        "action_out_proj",
    )
    assert (cfg.clip, cfg.actor_lr, cfg.critic_lr) == (1e-2, 5e-5, 1e-3)
    assert dataclasses.replace(cfg, scope="all").scope == "all"


# -- LeRobot's Diffusion policy with DDIM ---------------------------------------------------------
def _diffusion(cfg: DPPOConfig) -> DPPODecoder:
    return DPPODecoder.from_vla(pf.load_tiny("diffusion"), cfg)


DIFFUSION_CFG = DPPOConfig(num_steps=3, finetune_steps=2, hidden=(16,))  # the tiny policy's 3 DDIM steps


def test_diffusion_chain_without_step_noise_is_lerobots_ddim_sampler_and_its_log_prob_is_gaussian():
    d = _diffusion(DIFFUSION_CFG)
    obs = _observations(2)
    noise = d.sample_noise(2, torch.Generator().manual_seed(2))
    assert noise.shape == (2, 4, 24, 7)
    batch, chain, actions = d.sample(obs, noise, deterministic=True)
    ref = d.policy.predict_action_chunk(batch, noise=noise[:, 0])  # LeRobot's own DDIM loop, n_action_steps of it
    torch.testing.assert_close(chain.actions, ref, rtol=0, atol=1e-6)
    assert actions.shape == (2, 20, 7)
    _, chain, _ = d.sample(obs, noise)
    eps = noise[:, 2:].double()  # the draws of the two fine-tuned steps
    hand = -0.5 * eps.pow(2).flatten(2).sum(-1) - 24 * 7 * (math.log(0.1) + 0.5 * math.log(2 * math.pi))
    torch.testing.assert_close(chain.log_probs.double(), hand, rtol=1e-5, atol=1e-3)
    assert torch.equal(d.chain.log_probs(batch, chain.states).detach(), chain.log_probs)
    # The ratio's log-prob (DPPO's code): element densities clamped to [-5, 2], averaged over the executed
    # actions (n_obs_steps - 1 = 0 onwards, the first ratio_horizon of them), by hand from the draws.
    elem = (-0.5 * eps.pow(2) - math.log(0.1) - 0.5 * math.log(2 * math.pi)).clamp(-5, 2)
    torch.testing.assert_close(chain.ratio_log_probs.double(), elem[:, :, :20].mean((-1, -2)), rtol=1e-5, atol=1e-5)
    short = DPPODecoder.from_vla(pf.load_tiny("diffusion"), dataclasses.replace(DIFFUSION_CFG, ratio_horizon=4))
    _, chain4, _ = short.sample(obs, noise)
    torch.testing.assert_close(chain4.ratio_log_probs.double(), elem[:, :, :4].mean((-1, -2)), rtol=1e-5, atol=1e-5)
    again = d.chain.ratio_terms(d.chain.log_densities(batch, chain.states)).detach()
    assert torch.equal(again, chain.ratio_log_probs)  # the ratio is exactly 1 before any update


def test_diffusion_update_changes_only_the_unet_output_projection():
    cfg = dataclasses.replace(DIFFUSION_CFG, epochs=1, minibatches=2, actor_lr=1e-3)
    d = _diffusion(cfg)
    learner = DPPOLearner(d.chain, SPEC, cfg)
    n = 4
    obs = _observations(n)
    batch, chain, _ = d.sample(obs, d.sample_noise(n, torch.Generator().manual_seed(3)))
    state = torch.as_tensor(obs["state"]).reshape(n, 1, -1)
    zeros = torch.zeros(n, 1)
    rollout = DPPORollout(
        Observation(state=state),
        batch,
        chain.states[:, None],
        chain.ratio_log_probs[:, None],
        learner.value(Observation(state=state.reshape(n, -1)))[:, None],
        torch.tensor([[1.0], [0.0], [0.5], [0.0]]),
        torch.full((n, 1), 0.99),
        zeros + 1,
        zeros,
        zeros,
    )
    before = {k: v.clone() for k, v in d.policy.state_dict().items()}
    info = learner.update(rollout)
    assert info["ppo/minibatch_steps"] == 2.0
    after = d.policy.state_dict()
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    assert changed and all(k.startswith("diffusion.unet.final_conv.") for k in changed), sorted(changed)
    # Through the update path too, the first minibatch is exactly on-policy.
    one = dataclasses.replace(cfg, minibatches=1)
    fresh = _diffusion(one)
    info = DPPOLearner(fresh.chain, SPEC, one).update(rollout)
    assert info["ppo/ratio"] == 1.0 and info["ppo/approx_kl"] == 0.0


def test_a_ddpm_diffusion_policy_is_one_user_error_sentence():
    decoder_policy = __import__("lerobot.policies.diffusion", fromlist=["DiffusionPolicy"]).DiffusionPolicy
    policy = decoder_policy.from_pretrained(pf.checkpoint("diffusion-ddpm"))
    with pytest.raises(UserError) as err:
        make_chain(policy)
    assert "DDPM" in str(err.value) and "DDIM" in str(err.value) and "\n" not in str(err.value)


def test_dppo_learner_state_round_trips_and_refuses_another_config(tmp_path):
    from policies.dppo import load_learner, save_learner

    cfg = dataclasses.replace(DIFFUSION_CFG, epochs=1, minibatches=1, actor_lr=1e-3)
    d = _diffusion(cfg)
    learner = DPPOLearner(d.chain, SPEC, cfg)
    with torch.no_grad():
        for p in d.chain.trainable.values():
            p.add_(0.01)
    learner.num_updates = 3
    save_learner(learner, tmp_path / "dppo.safetensors")
    fresh = _diffusion(cfg)
    other = DPPOLearner(fresh.chain, SPEC, cfg)
    load_learner(other, tmp_path / "dppo.safetensors")
    assert other.num_updates == 3
    for n, p in d.chain.trainable.items():
        assert torch.equal(p, fresh.chain.trainable[n])
        assert torch.equal(d.chain.snapshot[f"model.{n}"], fresh.chain.snapshot[f"model.{n}"])
        assert not torch.equal(p, fresh.chain.snapshot[f"model.{n}"])
    assert all(
        torch.equal(a, b)
        for a, b in zip(learner.value_head.state_dict().values(), other.value_head.state_dict().values())
    )
    wrong = DPPOLearner(_diffusion(dataclasses.replace(cfg, clip=0.2)).chain, SPEC)
    with pytest.raises(UserError, match="different config"):
        load_learner(wrong, tmp_path / "dppo.safetensors")


@pytest.mark.parametrize("finetune_steps", [2, 3])
def test_evaluation_runs_the_trained_chain_without_step_noise_and_the_saved_policy_matches_it_only_when_all_steps_train(
    finetune_steps,
):
    cfg = dataclasses.replace(DIFFUSION_CFG, finetune_steps=finetune_steps, epochs=1, minibatches=1, actor_lr=1e-2)
    d = _diffusion(cfg)
    sampler = d.mean_decoder()
    assert sampler.noise_shape == (24, 7)
    obs = _observations(2)
    x0 = torch.randn(2, 24, 7, generator=torch.Generator().manual_seed(4))
    lerobot = lambda: d.postprocessor(d.policy.predict_action_chunk(d.preprocess(obs), noise=x0)).float()  # noqa: E731
    torch.testing.assert_close(sampler.decode(obs, x0), lerobot(), rtol=0, atol=1e-6)  # before any update
    learner = DPPOLearner(d.chain, SPEC, cfg)
    n = 4
    batch, chain, _ = d.sample(_observations(n), d.sample_noise(n, torch.Generator().manual_seed(3)))
    state = torch.as_tensor(_observations(n)["state"]).reshape(n, 1, -1)
    zeros = torch.zeros(n, 1)
    rollout = DPPORollout(
        Observation(state=state),
        batch,
        chain.states[:, None],
        chain.ratio_log_probs[:, None],
        learner.value(Observation(state=state.reshape(n, -1)))[:, None],
        torch.tensor([[1.0], [0.0], [0.5], [0.0]]),
        torch.full((n, 1), 0.99),
        zeros + 1,
        zeros,
        zeros,
    )
    learner.update(rollout)
    # the sampler is the training chain with every per-step draw 0: frozen snapshot early, trained parameters late
    draws = torch.zeros(2, *d.noise_shape)
    draws[:, 0] = x0
    assert torch.equal(sampler.decode(obs, x0), d.sample(obs, draws)[2])
    changed = not torch.allclose(sampler.decode(obs, x0), lerobot(), rtol=0, atol=1e-6)
    assert changed == (finetune_steps < cfg.num_steps)  # LeRobot's sampler runs the trained weights at every step


# -- learning on the toy (policies.toy) -------------------------------------------------------------
def _toy_dppo(directory, cfg: DPPOConfig) -> DPPODecoder:
    """The toy's frozen Diffusion (DDIM) base policy as a DPPO decoder."""
    from policies import toy

    return DPPODecoder.from_vla(toy.load_base_policy(directory), cfg)


@pytest.fixture(scope="module")
def toy_base(tmp_path_factory):
    from policies import toy

    directory = tmp_path_factory.mktemp("dppo-toy") / "base"
    toy.train_base_policy(directory, toy.BasePolicyConfig(seed=0))
    return directory


def _held_draws(d: DPPODecoder, rows: int, cols: int, g: torch.Generator) -> torch.Tensor:
    """Chain draws (rows * cols, K + 1, ...): x_0 and the frozen steps' draws shared by each row's cols."""
    noise = d.sample_noise(rows * cols, g)
    frozen = d.chain.cfg.num_steps - d.chain.cfg.finetune_steps  # noise[:, 1 : frozen + 1]: the frozen steps' draws
    noise[:, : frozen + 1] = torch.randn(rows, frozen + 1, *noise.shape[2:], generator=g).repeat_interleave(cols, 0)
    return noise


def _passage_choices(d: DPPODecoder, x0s: int, draws: int, seed: int = 0) -> torch.Tensor:
    """Whether the first chunk from the start heads right, (x0s, draws): per draw of x_0 and the frozen steps'
    noise (rows), over the fine-tuned steps' draws (columns)."""
    noise = _held_draws(d, x0s, draws, torch.Generator().manual_seed(seed))
    obs = {"state": np.tile(np.array([[0.0, -0.7, 1.0]], np.float32), (x0s * draws, 1))}
    return (d.sample(obs, noise)[2][:, :, 0].sum(1) > 0).float().view(x0s, draws)


def _deadline_successes(d: DPPODecoder, rows: int, cols: int) -> np.ndarray:
    """Success on ``toy.dppo_env`` (rows, cols): row r holds reset seed, x_0 and the frozen steps' draws of every
    chunk fixed (a generator per row and chunk), column c draws the fine-tuned steps' noise."""
    from policies import toy

    envs = [toy.dppo_env() for _ in range(rows * cols)]
    obs = [e.reset(seed=toy.EVAL_SEED + i // cols)[0] for i, e in enumerate(envs)]
    live, wins, chunk = list(range(rows * cols)), np.zeros(rows * cols), 0
    while live:
        noise = torch.cat(
            [_held_draws(d, 1, cols, torch.Generator().manual_seed(1000 * r + chunk)) for r in range(rows)]
        )[live]
        actions = d.sample({"state": np.stack([obs[i]["state"] for i in live])}, noise)[2].numpy()
        still = []
        for j, i in enumerate(live):
            for a in actions[j, : toy.STEERING.train.query_frequency]:
                obs[i], _, term, trunc, info = envs[i].step(a)
                if term or trunc:
                    wins[i] = info["is_success"]
                    break
            else:
                still.append(i)
        live, chunk = still, chunk + 1
    return wins.reshape(rows, cols)


def _within_share(outcome: torch.Tensor | np.ndarray) -> float:
    """The share of the outcome's variance within rows: what the fine-tuned steps' draws decide."""
    x = torch.as_tensor(outcome, dtype=torch.float64)
    return (x.var(1, unbiased=False).mean() / x.var(unbiased=False)).item()


@pytest.mark.slow
def test_on_the_toy_the_late_steps_decide_speed_but_not_the_passage(toy_base):
    # Why DPPO learns on the deadline toy and not on the two-passage task DSRL steers: the policy gradient only
    # sees the outcome's dependence on the fine-tuned steps' draws. The passage is decided by x_0 and the early
    # (frozen) steps; whether the goal is reached in time depends on the late steps too.
    late, every = DPPOConfig(finetune_steps=5), DPPOConfig(finetune_steps=10)
    passage = {
        c.finetune_steps: _within_share(_passage_choices(_toy_dppo(toy_base, c), 200, 16)) for c in [late, every]
    }
    assert passage[5] < 0.01 and passage[10] > 0.03, passage  # measured: 0.000 and 0.070 (200 x 16 draws)
    wins = _deadline_successes(_toy_dppo(toy_base, late), 60, 8)
    assert 0.15 <= wins.mean() <= 0.75, wins.mean()
    assert _within_share(wins) > 0.2, _within_share(wins)  # measured: 0.35 (100 x 16 draws)


def test_the_deadline_ends_a_late_episode_as_a_failure_and_a_timely_one_as_a_success():
    from policies import toy

    env = toy.dppo_env()
    env.reset(seed=0)
    results = [env.step(np.zeros(2)) for _ in range(toy.DPPO_DEADLINE)]
    assert [r[2] for r in results] == [False] * (toy.DPPO_DEADLINE - 1) + [True]  # terminated, not truncated
    assert not any(r[3] for r in results) and sum(r[1] for r in results) == 0 and not results[-1][4]["is_success"]
    env.reset(seed=0)
    env.p = toy.GOAL - np.array([0.0, toy.GOAL_RADIUS + 0.01])
    _, reward, terminated, truncated, info = env.step(np.array([0.0, 1.0]))
    assert (reward, terminated, truncated, info["is_success"]) == (1.0, True, False, True)


@pytest.mark.slow
@pytest.mark.usefixtures("one_torch_thread")
def test_dppo_fine_tuning_raises_the_toy_base_policys_success(tmp_path):
    """Measured (``python benchmarks/dppo_learning.py --seeds S``, 100 episodes, 30k env steps, 56-58 updates):
    base 0.43 / 0.38 / 0.33, fine-tuned 0.88 / 0.88 / 0.64 for seeds 0 / 1 / 2 (paired +0.42 ± 0.06). At the
    earlier actor lr 1e-3 seed 0 ended at 0.36 on one CPU and 0.82 on another (``experiments/results/dppo_toy``)."""
    from policies import toy

    r = toy.dppo_experiment(tmp_path, seed=0, episodes=100, env_steps=30_000)
    base, tuned = r["base"]["success_rate"], r["tuned"]["success_rate"]
    assert 0.15 <= base <= 0.75, r  # imperfect, and not hopeless
    assert tuned >= base + 0.2, r
    assert r["env_steps"] >= 30_000
