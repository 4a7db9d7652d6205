"""Tiny LeRobot policies built locally for tests and benchmarks (nothing is downloaded).

It lives in the package, not in ``tests/``, because the benchmarks build the
same shrunk π0 as the tests; as an importable module neither needs to edit
``sys.path`` to reach it. Importing it loads nothing heavy: LeRobot loads
when a policy is built or loaded.

The policies are saved with LeRobot's ``save_pretrained`` (config.json,
model.safetensors, and the pre/post-processor JSON + safetensors) into a
directory and loaded back through ``policies.vla.load_decoder``: the same code
path that ``--policy PATH`` uses for a real checkpoint.

* π0: its sizes come from ``get_gemma_config`` and hard-coded SigLIP settings in
  ``lerobot.policies.pi0.modeling_pi0``, not from config fields, so
  :func:`shrunk_pi0` patches that module while a small π0 is built *and* while
  it is loaded. Gemma width 64 / depth 1, a one-layer 32-wide SigLIP, a 512-token
  vocabulary.
* Tokenizer: PaliGemma's tokenizer lives on the Hub, so :func:`save_tiny_tokenizer`
  writes a word-level ``PreTrainedTokenizerFast`` to a directory and the π0
  pre-processor's ``TokenizerProcessorStep`` names that directory; it is saved
  in ``policy_preprocessor.json`` and reloaded like a Hub tokenizer name.
* Diffusion: a small U-Net with the DDIM scheduler (also a DDPM variant, to
  test that it is refused).
"""

from __future__ import annotations

import contextlib
import functools
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

STATE_DIM = 8
ACTION_DIM = 7
TASK = "put the ketchup in the tray"


def save_tiny_tokenizer(directory: Path) -> Path:
    """Writes a word-level tokenizer that knows the LIBERO instruction words.

    Args:
        directory: Where to save it (``AutoTokenizer.from_pretrained`` reads it back).
    """
    from tokenizers import Tokenizer, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast

    words = sorted(set(TASK.split()) | {"pick", "up", "the", "and", "place", "it", "on", "left", "of"})
    vocab = {"<pad>": 0, "<unk>": 1, "<bos>": 2, "<eos>": 3} | {w: i + 4 for i, w in enumerate(words)}
    core = Tokenizer(models.WordLevel(vocab=vocab, unk_token="<unk>"))
    core.pre_tokenizer = pre_tokenizers.Whitespace()
    tok = PreTrainedTokenizerFast(
        tokenizer_object=core, pad_token="<pad>", unk_token="<unk>", bos_token="<bos>", eos_token="<eos>"
    )
    tok.save_pretrained(directory)
    return directory


@dataclass(frozen=True)
class PI0Size:
    """Sizes of a shrunk π0 (the real one: Gemma 2048/18 + expert 1024/18, SigLIP 1152/27).

    Args:
        width: Gemma and action-expert width.
        depth: Gemma and action-expert layers.
        vision_width: SigLIP width.
        vision_layers: SigLIP layers.
        vocab: Vocabulary size (the real one: 257152).
    """

    width: int = 64
    depth: int = 1
    vision_width: int = 32
    vision_layers: int = 1
    vocab: int = 512


def _gemma(size: PI0Size, variant: str):
    from lerobot.policies.pi0.modeling_pi0 import GemmaConfig

    heads = max(2, size.width // 128)
    return GemmaConfig(width=size.width, depth=size.depth, mlp_dim=4 * size.width, num_heads=heads, num_kv_heads=1,
                       head_dim=max(32, size.width // heads))


def _paligemma(size: PI0Size, real_cls, config):
    v = config.vision_config
    v.hidden_size, v.num_hidden_layers = size.vision_width, size.vision_layers
    v.num_attention_heads, v.intermediate_size = max(2, size.vision_width // 64), 2 * size.vision_width
    v.projection_dim = config.text_config.hidden_size
    config.text_config.vocab_size = size.vocab
    return real_cls(config)


def _gemma_config(size: PI0Size, real_factory, **kwargs):
    return real_factory(**(kwargs | {"vocab_size": size.vocab}))


@contextlib.contextmanager
def shrunk_pi0(size: PI0Size = PI0Size()) -> Iterator[None]:
    """Patches lerobot's π0 module so ``PI0Policy`` builds a π0 of ``size`` (default ~1 M parameters).

    Args:
        size: The sizes; the same must be active when a saved model is loaded.
    """
    from lerobot.policies.pi0 import modeling_pi0 as m

    mapping = dict(m.CONFIG_MAPPING.items())
    mapping["gemma"] = functools.partial(_gemma_config, size, m.CONFIG_MAPPING["gemma"])
    saved = (m.get_gemma_config, m.PaliGemmaForConditionalGenerationWithPiGemma, m.CONFIG_MAPPING)
    m.get_gemma_config = functools.partial(_gemma, size)
    m.PaliGemmaForConditionalGenerationWithPiGemma = functools.partial(_paligemma, size, saved[1])
    m.CONFIG_MAPPING = mapping
    try:
        yield
    finally:
        m.get_gemma_config, m.PaliGemmaForConditionalGenerationWithPiGemma, m.CONFIG_MAPPING = saved


def _libero_features(image_size: int):
    from lerobot.configs import FeatureType, PolicyFeature

    inputs = {
        "observation.images.image": PolicyFeature(FeatureType.VISUAL, (3, image_size, image_size)),
        "observation.images.image2": PolicyFeature(FeatureType.VISUAL, (3, image_size, image_size)),
        "observation.state": PolicyFeature(FeatureType.STATE, (STATE_DIM,)),
    }
    outputs = {"action": PolicyFeature(FeatureType.ACTION, (ACTION_DIM,))}
    return inputs, outputs


def _stats() -> dict[str, dict[str, torch.Tensor]]:
    g = torch.Generator().manual_seed(1)
    return {
        "observation.state": {"mean": torch.randn(STATE_DIM, generator=g), "std": torch.rand(STATE_DIM, generator=g) + 0.5},
        "action": {"mean": torch.randn(ACTION_DIM, generator=g) * 0.1, "std": torch.rand(ACTION_DIM, generator=g) + 0.5},
    }


def build_tiny_pi0(
    directory: Path, tokenizer_dir: Path, image_size: int = 28, size: PI0Size = PI0Size(), num_inference_steps: int = 2
) -> Path:
    """Builds a small random π0 with LIBERO features and saves it like a checkpoint.

    Args:
        directory: Output directory (policy + processors).
        tokenizer_dir: A tokenizer directory from :func:`save_tiny_tokenizer`.
        image_size: Side of the policy's (square) image resolution.
        size: Model sizes (load it under ``shrunk_pi0(size)``).
        num_inference_steps: Flow-matching steps (π0's default: 10).
    """
    from lerobot.policies.pi0 import PI0Config, PI0Policy
    from lerobot.policies.pi0 import processor_pi0
    from lerobot.processor import TokenizerProcessorStep

    inputs, outputs = _libero_features(image_size)
    cfg = PI0Config(
        input_features=inputs, output_features=outputs, image_resolution=(image_size, image_size),
        num_inference_steps=num_inference_steps, device="cpu", tokenizer_max_length=16,
    )
    with shrunk_pi0(size):
        torch.manual_seed(0)
        policy = PI0Policy(cfg)
    local_tok = functools.partial(TokenizerProcessorStep, tokenizer_name=str(tokenizer_dir))
    with _patched(processor_pi0, "TokenizerProcessorStep", lambda **kw: local_tok(**(kw | {"tokenizer_name": str(tokenizer_dir)}))):
        pre, post = processor_pi0.make_pi0_pre_post_processors(cfg, dataset_stats=_stats())
    return _save(policy, pre, post, directory)


def build_tiny_diffusion(directory: Path, scheduler: str = "DDIM", image_size: int = 32) -> Path:
    """Builds a small random Diffusion policy (one camera) and saves it like a checkpoint.

    Args:
        directory: Output directory (policy + processors).
        scheduler: ``"DDIM"`` or ``"DDPM"``.
        image_size: Side of the camera image.
    """
    from lerobot.policies.diffusion import DiffusionConfig, DiffusionPolicy
    from lerobot.policies.diffusion.processor_diffusion import make_diffusion_pre_post_processors

    inputs, outputs = _libero_features(image_size)
    del inputs["observation.images.image2"]
    cfg = DiffusionConfig(
        input_features=inputs, output_features=outputs, n_obs_steps=1, horizon=24, n_action_steps=20,
        noise_scheduler_type=scheduler, num_inference_steps=3, num_train_timesteps=20,
        down_dims=(16, 32), kernel_size=3, n_groups=4, diffusion_step_embed_dim=16,
        vision_backbone="resnet18", pretrained_backbone_weights=None, use_group_norm=True,
        spatial_softmax_num_keypoints=8, crop_shape=None, device="cpu",
    )
    torch.manual_seed(0)
    policy = DiffusionPolicy(cfg)
    stats = _stats() | {"observation.images.image": {"mean": torch.full((3, 1, 1), 0.5), "std": torch.full((3, 1, 1), 0.25)}}
    stats["action"] |= {"min": -torch.ones(ACTION_DIM), "max": torch.ones(ACTION_DIM)}
    stats["observation.state"] |= {"min": -torch.ones(STATE_DIM) * 2, "max": torch.ones(STATE_DIM) * 2}
    pre, post = make_diffusion_pre_post_processors(cfg, dataset_stats=stats)
    return _save(policy, pre, post, directory)


@contextlib.contextmanager
def _patched(module, name, value):
    saved = getattr(module, name)
    setattr(module, name, value)
    try:
        yield
    finally:
        setattr(module, name, saved)


def _save(policy, pre, post, directory: Path) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    policy.save_pretrained(directory)
    pre.save_pretrained(directory)
    post.save_pretrained(directory)
    return directory


def libero_observation(image_size: int = 32, seed: int = 0) -> dict[str, np.ndarray]:
    """One observation shaped like the tactile LIBERO env's (unbatched numpy)."""
    rng = np.random.default_rng(seed)
    return {
        "image": rng.integers(0, 256, (image_size, image_size, 3), dtype=np.uint8),
        "wrist_image": rng.integers(0, 256, (image_size, image_size, 3), dtype=np.uint8),
        "state": rng.normal(size=STATE_DIM).astype(np.float32),
        "tactile": rng.random((32, 64, 3), dtype=np.float32),
    }


_BUILT: dict[str, Path] = {}
_ROOT: list[tempfile.TemporaryDirectory] = []  # made on first use, removed when the process exits


def checkpoint(kind: str) -> Path:
    """Builds (once per process) and returns a small saved policy directory.

    Test modules share these through plain session fixtures; memoizing here
    keeps two modules from building the same model twice. They live in a
    temporary directory that is removed when the process exits.

    Args:
        kind: ``"pi0"``, ``"diffusion"`` (DDIM) or ``"diffusion-ddpm"``.
    """
    if kind not in _BUILT:
        if not _ROOT:
            _ROOT.append(tempfile.TemporaryDirectory(prefix="tacex-policies-"))
        root = Path(_ROOT[0].name)
        if kind == "pi0":
            tok = save_tiny_tokenizer(root / "tokenizer")
            _BUILT[kind] = build_tiny_pi0(root / "pi0", tok)
        elif kind == "diffusion":
            _BUILT[kind] = build_tiny_diffusion(root / "diffusion", "DDIM")
        elif kind == "diffusion-ddpm":
            _BUILT[kind] = build_tiny_diffusion(root / "diffusion-ddpm", "DDPM")
        else:
            raise ValueError(f"unknown tiny checkpoint {kind!r}; known: 'pi0', 'diffusion', 'diffusion-ddpm'")
    return _BUILT[kind]


def load_tiny(kind: str, **kwargs):
    """Loads a tiny checkpoint through ``policies.vla.load_decoder`` (π0 under :func:`shrunk_pi0`)."""
    from policies.vla import load_decoder

    with shrunk_pi0() if kind == "pi0" else contextlib.nullcontext():
        return load_decoder(checkpoint(kind), **kwargs)
