"""A frozen LeRobot policy as a noise-to-action decoder: ``decode(observation, noise)``.

Any LeRobot ``PreTrainedPolicy`` whose action sampling starts from noise fits:
π0, π0.5 and SmolVLA (flow matching), and Diffusion with the DDIM scheduler.
Nothing outside this module knows which one it is.

The observation is the tactile LIBERO env's dict (``image``, ``wrist_image``,
``state``; ``tactile`` is ignored: the VLA never saw touch). It is mapped to
the features the policy's config declares by ``policies.cameras`` (the way
LeRobot's LIBERO processor does: images rotated by 180 degrees, channel-first
floats in [0, 1]; the 8-value state eef pos, axis-angle, gripper qpos passed
through; cameras chosen by feature name or ``camera_map``), then run
through the policy's own saved pre-processor (normalization, tokenization),
``predict_action_chunk(batch, noise=...)``, and the post-processor
(unnormalization), giving actions in the env's units.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from policies import cameras
from policies.cameras import ObservationMap, default_cameras, observation_map
from policies.noise import NoiseSpace
from policies.pretrained import resolve_pretrained

log = logging.getLogger(__name__)

FLOW_POLICIES = ("pi0", "pi05", "smolvla")  # noise (B, chunk_size, max_action_dim)
SUPPORTED = (*FLOW_POLICIES, "diffusion")
POLICY_FILES = ("config.json", "model.safetensors", "policy_preprocessor.json", "policy_postprocessor.json")
STATE_DIM = cameras.STATE_DIM  # eef pos (3), axis-angle (3), gripper qpos (2): LeRobot's LIBERO state
CAMERAS = cameras.ENV_CAMERAS  # env observation keys: agent view, eye-in-hand


class VLADecoder:
    """A frozen LeRobot policy that maps (observation, initial noise) to an action chunk.

    Args:
        policy: A loaded LeRobot ``PreTrainedPolicy`` (frozen here: eval mode, no grads).
        preprocessor: Its saved pre-processor pipeline.
        postprocessor: Its saved post-processor pipeline.
        instruction: The language command sent with every observation.
        camera_map: Overrides of the camera of single image features (feature -> ``image``,
            ``wrist_image``/``wrist`` or ``none``; or ``--camera-map`` text); the rest are
            chosen by name, see ``policies.cameras``.
        flip_images: Rotate images by 180 degrees, as LeRobot's LIBERO processor does.
        name: Where the policy came from (repo id or path), for messages and cards.

    Attributes:
        steerable: True: the action chunk is a function of the initial noise, so a steering head
            can choose it (``policies.runner.PolicyRunner``, for every other policy, is not).
    """

    steerable = True

    def __init__(
        self,
        policy: Any,
        preprocessor: Any,
        postprocessor: Any,
        instruction: str = "",
        camera_map: Mapping[str, str | None] | str | None = None,
        flip_images: bool = True,
        name: str = "",
    ) -> None:
        cfg = policy.config
        if cfg.type not in SUPPORTED:
            raise ValueError(f"policy type {cfg.type!r} does not sample from noise; accepted: {', '.join(SUPPORTED)}")
        if cfg.type == "diffusion" and cfg.noise_scheduler_type != "DDIM":
            raise ValueError(
                f"Diffusion policy {name or '(unnamed)'} uses the {cfg.noise_scheduler_type} scheduler, "
                "which adds fresh "
                "noise at every step, so its actions are not a function of the initial noise; steering needs "
                '"noise_scheduler_type": "DDIM" in its config.json'
            )
        policy.eval()
        policy.requires_grad_(False)
        policy.reset()
        self.policy, self.preprocessor, self.postprocessor = policy, preprocessor, postprocessor
        self.instruction, self.flip_images, self.name = instruction, flip_images, name
        self.obs_map: ObservationMap = observation_map(cfg, camera_map, flip_images)
        self.device = torch.device(cfg.device or "cpu")
        for step in getattr(preprocessor, "steps", ()):
            if hasattr(step, "input_tokenizer"):
                step.input_tokenizer = _MemoTokenizer(step.input_tokenizer)

    @property
    def policy_type(self) -> str:
        """LeRobot's policy type name (``pi0``, ``pi05``, ``smolvla``, ``diffusion``)."""
        return self.policy.config.type

    @property
    def noise_shape(self) -> tuple[int, int]:
        """Shape of one initial noise, (chunk_len, noise_dim); π0: (50, 32)."""
        cfg = self.policy.config
        if cfg.type == "diffusion":
            return (cfg.horizon, cfg.action_feature.shape[0])
        return (cfg.chunk_size, cfg.max_action_dim)

    @property
    def camera_map(self) -> dict[str, str]:
        """Policy image feature -> env camera key, for the features that get an image."""
        return dict(self.obs_map.cameras)

    @property
    def n_action_steps(self) -> int:
        """Actions LeRobot executes per policy query (``config.n_action_steps``).

        LeRobot runs the policy again when these are spent, so an eval that
        executes ``query_frequency`` actions per chunk executes
        ``min(query_frequency, n_action_steps)`` to act as LeRobot does.
        """
        return int(self.policy.config.n_action_steps)

    @property
    def chunk_size(self) -> int:
        """Number of actions ``decode`` returns per chunk."""
        cfg = self.policy.config
        return cfg.n_action_steps if cfg.type == "diffusion" else cfg.chunk_size

    @property
    def action_dim(self) -> int:
        """Size of one env action."""
        return self.policy.config.output_features["action"].shape[0]

    def noise_space(self, kind: str, magnitude: float = 1.0) -> NoiseSpace:
        """The steering action space over this decoder's noise.

        Args:
            kind: ``"tiled"`` (one noise_dim vector over the chunk) or ``"full"``.
            magnitude: Bound of the steering action (paper: 1.0).
        """
        return NoiseSpace(kind, *self.noise_shape, magnitude=magnitude)

    def sample_noise(self, batch_size: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """The base policy's own noise: i.i.d. standard Gaussian, (B, chunk_len, noise_dim).

        Args:
            batch_size: Number of noises.
            generator: Optional torch RNG.
        """
        return torch.randn(batch_size, *self.noise_shape, generator=generator)

    @torch.no_grad()
    def decode(self, observation: Mapping[str, Any], noise: torch.Tensor) -> torch.Tensor:
        """Runs the frozen policy from the given initial noise.

        Args:
            observation: Env observation dict (``image``, ``wrist_image``, ``state``),
                unbatched or with a leading batch dimension; numpy or torch.
            noise: Initial noise (B, chunk_len, noise_dim), see ``noise_shape``.

        Returns:
            Actions (B, chunk_size, action_dim), float32 on the CPU, in env units.
        """
        batch = self.preprocess(observation)
        return self.decode_batch(batch, noise)

    @torch.no_grad()
    def decode_batch(self, batch: dict[str, Any], noise: torch.Tensor) -> torch.Tensor:
        """``decode`` for an already pre-processed batch (see ``preprocess``).

        Args:
            batch: Output of ``preprocess``.
            noise: Initial noise (B, chunk_len, noise_dim).
        """
        bsize = batch["observation.state"].shape[0]
        if tuple(noise.shape) != (bsize, *self.noise_shape):
            raise ValueError(
                f"noise must have shape {(bsize, *self.noise_shape)} (batch, chunk_len, noise_dim); "
                f"got {tuple(noise.shape)}"
            )
        noise = noise.to(self.device, torch.float32)
        actions = self.policy.predict_action_chunk(batch, noise=noise)
        return self.postprocessor(actions).float()

    def preprocess(self, observation: Mapping[str, Any]) -> dict[str, Any]:
        """Maps an env observation to the policy's pre-processed input batch.

        Args:
            observation: Env observation dict, unbatched or batched.
        """
        raw = self.to_lerobot(observation)
        batch = self.preprocessor(raw)
        if self.policy_type == "diffusion" and self.policy.config.n_obs_steps > 1:
            # No history is kept: repeat the current observation, as LeRobot does at an episode's start.
            n = self.policy.config.n_obs_steps
            batch["observation.state"] = batch["observation.state"][:, None].expand(-1, n, -1)
            for key in self.policy.config.image_features:
                batch[key] = batch[key][:, None].expand(-1, n, -1, -1, -1)
        elif self.policy_type == "diffusion":
            batch["observation.state"] = batch["observation.state"][:, None]
        return batch

    def to_lerobot(self, observation: Mapping[str, Any]) -> dict[str, Any]:
        """Maps an env observation to LeRobot's raw feature names (before the pre-processor).

        Args:
            observation: Env observation dict, unbatched or batched.
        """
        return self.obs_map.to_lerobot(observation, self.instruction)


def default_camera_map(image_features: Mapping[str, Any]) -> dict[str, str]:
    """Guesses which env camera feeds each policy image feature (see ``policies.cameras``).

    ``...wrist...``, ``...hand...`` or ``...image2`` features get the wrist
    camera; the first other feature gets the agent view; the rest stay empty
    (π0-family policies mask missing cameras) and are not in the result.

    Args:
        image_features: The policy config's image features (name -> feature).
    """
    return {k: v for k, v in default_cameras(list(image_features)).items() if v is not None}


def load_decoder(
    policy: str | Path,
    *,
    device: str = "cpu",
    instruction: str = "",
    tokenizer: str | None = None,
    camera_map: Mapping[str, str] | None = None,
    flip_images: bool = True,
) -> VLADecoder:
    """Loads a LeRobot checkpoint and its pre/post-processors as a frozen decoder.

    Args:
        policy: Hub repo id or local directory written by LeRobot's ``save_pretrained``
            (config.json, model.safetensors, policy_pre/postprocessor.json).
        device: Torch device for the policy.
        instruction: Language command for every observation.
        tokenizer: Local tokenizer directory replacing the one named in the
            pre-processor (PaliGemma's tokenizer is on the Hub).
        camera_map: Policy image feature -> env camera key (see ``default_camera_map``).
        flip_images: Rotate images by 180 degrees (LeRobot's LIBERO convention).

    Raises:
        FileNotFoundError: Files are missing, or the repo id cannot be downloaded.
        ValueError: The policy does not sample from noise, or uses DDPM.
    """
    cfg, path = load_config(policy)
    if cfg.type not in SUPPORTED:
        raise ValueError(
            f"policy {str(policy)!r} has type {cfg.type!r}, which does not sample from noise; "
            f"accepted: {', '.join(SUPPORTED)}"
        )
    model, pre, post = load_model(policy, cfg, path, device, tokenizer)
    return VLADecoder(
        model, pre, post, instruction=instruction, camera_map=camera_map, flip_images=flip_images, name=str(policy)
    )


def is_steerable(config: Any) -> bool:
    """Whether a policy's actions are a function of its initial noise (``VLADecoder`` accepts it).

    Args:
        config: A LeRobot policy config.
    """
    return config.type in FLOW_POLICIES or (config.type == "diffusion" and config.noise_scheduler_type == "DDIM")


def load_config(policy: str | Path) -> tuple[Any, Path]:
    """Finds a checkpoint (local directory or Hub repo id) and reads its policy config.

    Args:
        policy: Hub repo id or local directory written by LeRobot's ``save_pretrained``.

    Returns:
        (config, local directory).

    Raises:
        FileNotFoundError: Files are missing, or the repo id cannot be downloaded.
    """
    import lerobot.policies  # noqa: F401  (registers every policy config type; a fresh process knows none)
    from lerobot.configs import PreTrainedConfig

    path = resolve_pretrained(policy, POLICY_FILES, "policy")
    return PreTrainedConfig.from_pretrained(path), path


def load_model(policy: str | Path, cfg: Any, path: Path, device: str, tokenizer: str | None) -> tuple[Any, Any, Any]:
    """Loads the weights and the saved pre/post-processors of a checkpoint whose config is read.

    Args:
        policy: The name the user gave (for messages).
        cfg: Its config (``load_config``); its device is set to ``device``.
        path: Its local directory.
        device: Torch device for the policy.
        tokenizer: Local tokenizer directory replacing the one named in the pre-processor.

    Returns:
        (policy, preprocessor, postprocessor).

    Raises:
        FileNotFoundError: A file the policy names (its tokenizer, SmolVLA's VLM config) cannot be loaded.
    """
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    cfg.device = device
    try:
        with contextlib.redirect_stdout(io.StringIO()) as chatter:  # π0 prints a banner and load notes
            model = get_policy_class(cfg.type).from_pretrained(path, config=cfg)
    except OSError as err:
        named = getattr(cfg, "vlm_model_name", None)
        fix = (
            (
                f"its VLM config {named!r} cannot be loaded; write it to a local directory and point "
                "vlm_model_name in the policy's config.json at it"
            )
            if named
            else "a file it names cannot be loaded"
        )
        raise FileNotFoundError(f"could not build policy {str(policy)!r} ({type(err).__name__}): {fix}") from None
    log.debug("loading %s: %s", policy, chatter.getvalue())
    overrides = _preprocessor_overrides(path, device, tokenizer)
    try:
        pre, post = make_pre_post_processors(cfg, pretrained_path=str(path), preprocessor_overrides=overrides)
    except OSError as err:
        raise FileNotFoundError(
            f"could not load the tokenizer of policy {str(policy)!r} ({type(err).__name__}); pass a local "
            "tokenizer directory with tokenizer= (--tokenizer on the command line)"
        ) from None
    return model, pre, post


def _preprocessor_overrides(path: Path, device: str, tokenizer: str | None) -> dict[str, dict]:
    steps = {s["registry_name"] for s in json.loads((path / "policy_preprocessor.json").read_text())["steps"]}
    overrides: dict[str, dict] = {}
    if "device_processor" in steps:
        overrides["device_processor"] = {"device": device}
    if "rename_observations_processor" in steps:
        overrides["rename_observations_processor"] = {"rename_map": {}}  # batches use the policy's names already
    if tokenizer is not None:
        if "tokenizer_processor" not in steps:
            raise ValueError(f"policy {str(path)!r} has no tokenizer step, so tokenizer={tokenizer!r} cannot apply")
        overrides["tokenizer_processor"] = {"tokenizer_name": str(tokenizer)}
    return overrides


class _MemoTokenizer:
    """Remembers the tokens of each instruction: an episode sends the same one every chunk."""

    def __init__(self, tokenizer: Any) -> None:
        self.tokenizer = tokenizer
        self.memo: dict[Any, Any] = {}

    def __call__(self, text: Any, **kwargs: Any) -> dict[str, torch.Tensor]:
        key = (tuple(text) if isinstance(text, list) else text, repr(sorted(kwargs.items())))
        if key not in self.memo:
            if len(self.memo) >= 64:
                self.memo.clear()
            self.memo[key] = self.tokenizer(text, **kwargs)
        return {k: v.clone() if isinstance(v, torch.Tensor) else v for k, v in self.memo[key].items()}

    def __getattr__(self, name: str) -> Any:
        return getattr(self.tokenizer, name)
