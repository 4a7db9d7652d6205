"""Offline RL on a frozen exploration buffer: relabel, then train a learner (IQL, SAC) without env steps.

`relabel` returns a copy whose rewards are recomputed from a stored extra
(the object positions after each transition); observations, actions,
discounts and dones are untouched. `FrozenBuffer` makes the arrays read-only,
so nothing can be added during offline training, and `train_offline` takes
no env at all: the only env steps are those of the caller's ``evaluate``
callback, on an env of its own.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from tacex_dsrl.learner import SACLearner
from tacex_dsrl.replay import ReplayBuffer

FINAL_CHECKPOINTS = 10  # paper: mean over the final ten evaluation checkpoints


def relabel(
    buffer: ReplayBuffer, reward_fn: Callable[[np.ndarray], np.ndarray], key: str = "next_object_pos"
) -> ReplayBuffer:
    """A copy of ``buffer`` whose rewards are ``reward_fn(extra)`` per transition.

    Args:
        buffer: A buffer with extra ``key``.
        reward_fn: Maps the (size, *shape) extra to (size,) rewards.
        key: Which extra the reward reads.

    Raises:
        KeyError: If the buffer has no extra ``key``.
        ValueError: If ``reward_fn`` returns the wrong shape.
    """
    values = buffer.extra(key)
    rewards = np.asarray(reward_fn(values), dtype=np.float32)
    if rewards.shape != (len(buffer),):
        raise ValueError(f"reward_fn returned shape {rewards.shape}, expected ({len(buffer)},)")
    out = copy.deepcopy(buffer)
    out.fields["rewards"][: len(buffer)] = rewards
    return out


class FrozenBuffer:
    """A read-only view of a buffer: sampling works, writing raises.

    Args:
        buffer: The buffer to freeze (its arrays are made read-only in place).
    """

    def __init__(self, buffer: ReplayBuffer) -> None:
        for array in buffer.fields.values():
            array.flags.writeable = False
        self._buffer = buffer
        self.spec, self.action_dim = buffer.spec, buffer.action_dim

    def __len__(self) -> int:
        return len(self._buffer)

    def sample(self, batch_size: int, device="cpu"):
        """A uniformly sampled Batch (see `ReplayBuffer.sample`)."""
        return self._buffer.sample(batch_size, device)

    def state_statistics(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-dimension mean and standard deviation of the buffer's states, float32 (state_dim,) each.

        Raises:
            KeyError: If the buffer stores no state.
        """
        states = self._buffer.fields["obs/state"][: len(self)]
        return states.mean(0).astype(np.float32), states.std(0).astype(np.float32)

    def add(self, *args, **kwargs) -> None:
        """Always raises: offline training must not add data."""
        raise RuntimeError("this buffer is frozen for offline training; nothing can be added to it")


@dataclass
class OfflineLog:
    """Evaluations of an offline run.

    Args:
        eval_updates: Update count at each evaluation.
        eval_returns: Mean task return at each evaluation.
        info: The last update's logging info.
        seconds: Wall-clock time.
    """

    eval_updates: list[int] = field(default_factory=list)
    eval_returns: list[float] = field(default_factory=list)
    info: dict[str, float] = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def final_return(self) -> float:
        """Mean return over the final ten evaluation checkpoints (fewer if fewer ran)."""
        tail = self.eval_returns[-FINAL_CHECKPOINTS:]
        return float(np.mean(tail)) if tail else float("nan")


def train_offline(
    learner: SACLearner,
    buffer: FrozenBuffer,
    updates: int,
    batch_size: int,
    evaluate: Callable[[SACLearner], float],
    eval_every: int,
) -> OfflineLog:
    """``updates`` gradient steps on a frozen buffer, evaluating every ``eval_every``.

    Args:
        learner: The offline learner (SAC).
        buffer: The frozen, relabelled buffer.
        updates: Gradient steps.
        batch_size: Minibatch size.
        evaluate: learner -> mean return, on the caller's own evaluation env.
        eval_every: Updates between evaluations (the last update is always evaluated).

    Raises:
        ValueError: If ``eval_every`` is not positive.
    """
    if eval_every <= 0:
        raise ValueError(f"eval_every must be positive, got {eval_every}")
    log, start = OfflineLog(), time.perf_counter()
    for k in range(1, updates + 1):
        log.info = learner.update(buffer.sample(batch_size, learner.device))
        if k % eval_every == 0 or k == updates:
            log.eval_updates.append(k)
            log.eval_returns.append(float(evaluate(learner)))
    log.seconds = time.perf_counter() - start
    return log
