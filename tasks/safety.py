"""A contact-force safety cap between a policy and a tactile env (``--max-contact-force NEWTONS``).

`ForceCap` reads the tactile force map each step produced (``obs["tactile"]``,
newtons, channels normal/shear/shear) and decides the next step's action:

* **engaged** when, in the latest reading, the summed normal force over both
  pads exceeds ``max_force``, or any taxel's force magnitude
  ``sqrt(normal² + shear² + shear²)`` exceeds ``max_taxel_force`` (default:
  ``max_force``). The commanded action is then overridden for that step: the
  arm **holds position** and the gripper **opens by** ``open_step`` of its
  [-1, 1] command range (0.25 by default: 5 mm of finger target per finger in
  both envs, the distance robosuite's Panda gripper moves its target in one
  20 Hz control step).
* otherwise the action passes, except that in the exploration scene a closing
  grip command may put the finger position target at most ``max_force /
  (2 kp)`` inside the measured finger opening (``state[3]``; ``kp`` is the
  finger actuators' position gain, read from the model): each finger's
  actuator force ``kp * (opening - target)`` then stays within half the cap,
  so a squeeze cannot exceed it but by the impact transient. The exploration
  scene's grip is an absolute position command, so without this a single +1
  after an intervention would jump straight back to a full squeeze (40 N
  summed on its cube). On LIBERO, whose gripper integrates its command by
  sign (5 mm of target per step), a closing command becomes 0 (the gripper
  keeps its target) when one more closing step would make the fingers'
  actuator forces ``kp * (target - qpos)`` sum above the cap
  (`libero_squeeze_after_closing`). The squeeze then settles within one
  command step (`libero_closing_step_force`: 10 N summed for the Panda
  gripper, kp 1000 N/m and 5 mm per step) below the cap, and a cap at or
  below that step could never close the gripper, so it is refused.

How each env encodes the action (read from ``tasks.libero_env``,
``tasks.tactile_gripper`` and ``tasks.explore.env``):

* LIBERO (7-d OSC_POSE, ``[dx, dy, dz, drx, dry, drz, grip]``): the pose part
  is a delta from the measured end-effector pose, so holding is zeros; the grip
  is robosuite's PandaGripper command, +1 closes and -1 opens, integrated by
  sign at 0.01 per physics substep (25 per step), so opening by one step is
  ``grip = -1``.
* Exploration scene (4-d ``[dx, dy, dz, grip]``): the motion moves a position
  target by up to ``MAX_DELTA`` metres; holding moves that target back to the
  measured pad-centre position (``state[:3]``), so the carrier stops pushing;
  the grip is absolute, width ``0.04 (1 - grip) / 2`` per finger, so opening by
  ``open_step`` is the last executed grip minus ``open_step``.

The cap acts on the reading after a step, so a step can still overshoot it by
what one step adds. Measured on scripted over-squeezes (tests/test_safety.py):
in ``explore/single`` the summed force peaks at most 1.8 N above caps of
5-30 N (43.6 N uncapped); on LIBERO task 58 (the alphabet soup can) it stays
at or below caps of 20 and 30 N (peaks 13.4 and 23.3 N; 40 N uncapped).
Approach is only overridden after the fact: under uniform random actions in
``explore/single`` (3000 steps, hand over the cube) the episode peaks reached
16.5 N at a 10 N cap and 23.8 N at 20 N (23.5 N uncapped), the hand or pads
striking the cube within one step, and pad contact went from 1.4% of steps
uncapped to 1.1% and 1.3%. Under TacEx (0,1,0) exploration (preset short, 3
seeds; ``experiments/results/safety``) a 10 N cap cut the episode peaks'
95th percentile from 27.5 to 12.9 N and their maximum from 64 to 23 N, and
steps over 10 N from 47 to 15 per 1000, at the cost of about 29% of the
pad-contact steps (0.089 to 0.063 of all steps).

Logging. Each step's ``info`` gets ``safety/force`` (summed normal force now),
``safety/intervened`` (this step's action was overridden), and the episode's
running ``safety/peak_force``, ``safety/violations`` (steps whose reading
exceeded a cap) and ``safety/interventions``. `ForceCap.stats` summarises the
finished episodes for metrics and summary JSON. With ``enforce=False`` the
wrapper only measures (the uncapped baseline of the same figures): it executes
the policy's actions unchanged and counts as violations the steps over its
level. Runs without a cap measure at ``REFERENCE_FORCE`` (10 N, the cap of
``experiments/results/safety``): every exploration run and every evaluation
(``wrap_force_cap(env, None, measure=True)``), so an uncapped run's ``safety``
figures compare with a capped run's.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, overload

import gymnasium as gym
import numpy as np

from tacex_dsrl.errors import UserError

OPEN_STEP = 0.25  # grip command range opened per intervention (robosuite Panda: 25 substeps x 0.01)
OPEN_WIDTH = 0.04  # tasks.explore.env: finger opening at grip -1 (width = OPEN_WIDTH * (1 - grip) / 2)
KINDS = ("libero", "explore")
REFERENCE_FORCE = 10.0  # N: the level uncapped runs count violations at (experiments/results/safety's cap)


@overload
def check_max_force(value: float, option: str = ...) -> float: ...
@overload
def check_max_force(value: None, option: str = ...) -> None: ...
@overload
def check_max_force(value: float | None, option: str = ...) -> float | None: ...
def check_max_force(value: float | None, option: str = "--max-contact-force") -> float | None:
    """``value`` if it is a usable cap (None: no cap).

    Args:
        value: The cap in newtons.
        option: The option's name, for the error.

    Raises:
        UserError: Not a finite number > 0.
    """
    if value is None:
        return None
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise UserError(
            f"{option} {value!r} must be a force in newtons > 0 (the summed normal force allowed on the pads)"
        )
    return float(value)


def contact_forces(tactile: np.ndarray) -> tuple[float, float]:
    """(summed normal force over all pads, largest taxel force magnitude) of one (rows, cols, 3) map."""
    t = np.asarray(tactile, np.float64)
    return float(t[..., 0].sum()), float(np.sqrt((t * t).sum(-1)).max())


def libero_squeeze_after_closing(env, obs: dict) -> float:
    """Summed finger actuator force (N) if this LIBERO step commanded closing: sum of kp * (target past the finger).

    robosuite's PandaGripper moves its command ``speed`` per physics substep
    by the sign of the grip action; its position actuators then push each
    finger with ``kp * (target - qpos)`` (force-limited) toward the target.
    While a finger is blocked by an object, that is the squeeze it applies.

    Args:
        env: The `tasks.libero_env.TactileLiberoEnv` (unwrapped).
        obs: Its latest observation (``state[6:8]``: finger joint positions).
    """
    r = env.robosuite_env
    gripper, model = r.robots[0].gripper, env.sim.model
    idx = [model.actuator_name2id(name) for name in gripper.actuators]
    low, high = model.actuator_ctrlrange[idx, 0], model.actuator_ctrlrange[idx, 1]
    substeps = int(round(r.control_timestep / r.model_timestep))
    closing = np.array([-1.0, 1.0])  # PandaGripper.format_action: +1 closes, moving its command along this
    command = np.clip(gripper.current_action + closing * gripper.speed * substeps, -1.0, 1.0)
    target = 0.5 * (high + low) + 0.5 * (high - low) * command
    push = model.actuator_gainprm[idx, 0] * (target - np.asarray(obs["state"][6:8], np.float64)) * closing
    limit = np.where(model.actuator_forcelimited[idx] > 0, model.actuator_forcerange[idx, 1], np.inf)
    return float(np.minimum(np.maximum(push, 0.0), limit).sum())


def libero_closing_step_force(env) -> float:
    """Summed squeeze (N) one closing step adds to blocked LIBERO fingers: sum of kp * target travel per step.

    Args:
        env: The `tasks.libero_env.TactileLiberoEnv` (unwrapped).
    """
    r = env.robosuite_env
    gripper, model = r.robots[0].gripper, env.sim.model
    idx = [model.actuator_name2id(name) for name in gripper.actuators]
    travel = (
        0.5
        * (model.actuator_ctrlrange[idx, 1] - model.actuator_ctrlrange[idx, 0])
        * gripper.speed
        * int(round(r.control_timestep / r.model_timestep))
    )
    return float((model.actuator_gainprm[idx, 0] * travel).sum())


def _finger_gain(env: gym.Env) -> float:
    """Position gain (N/m) of the exploration hand's finger actuators, from its MuJoCo model."""
    hand: Any = env.unwrapped  # the exploration env; gym.Env does not declare its MuJoCo ``model``
    return float(hand.model.actuator("gripper0_gripper_finger_joint1").gainprm[0])


def action_kind(env: gym.Env) -> str:
    """``"libero"`` (7-d OSC_POSE action) or ``"explore"`` (4-d absolute-grip action) for ``env``.

    Raises:
        UserError: Any other action space.
    """
    shape = getattr(env.action_space, "shape", None)
    if shape == (7,):
        return "libero"
    if shape == (4,):
        return "explore"
    raise UserError(
        f"the force cap knows LIBERO's 7-d OSC action and the exploration scene's 4-d action, "
        f"not an action of shape {shape}"
    )


@dataclass
class EpisodeSafety:
    """One episode's safety figures.

    Args:
        peak_force: Largest summed normal force read (N).
        peak_taxel_force: Largest single-taxel force magnitude read (N).
        violations: Steps whose reading exceeded a cap.
        interventions: Steps whose action was overridden.
        steps: Steps taken.
    """

    peak_force: float = 0.0
    peak_taxel_force: float = 0.0
    violations: int = 0
    interventions: int = 0
    steps: int = 0


@dataclass
class _Finished:
    episodes: list[EpisodeSafety] = field(default_factory=list)


class ForceCap(gym.Wrapper):
    """The contact-force safety layer (see the module docstring).

    Args:
        env: A tactile env (``obs["tactile"]``) with LIBERO's or the exploration scene's action.
        max_force: Cap on the summed normal force over the pads (N).
        max_taxel_force: Cap on any taxel's force magnitude (N); None takes ``max_force``.
        open_step: Grip command range opened per intervention.
        enforce: False only measures (no override): the uncapped baseline.

    Raises:
        UserError: A bad cap, or an env without a tactile map or with another action.
    """

    def __init__(
        self,
        env: gym.Env,
        max_force: float,
        max_taxel_force: float | None = None,
        open_step: float = OPEN_STEP,
        enforce: bool = True,
    ) -> None:
        super().__init__(env)
        self.max_force = check_max_force(max_force)
        self.max_taxel_force = check_max_force(max_taxel_force, "max_taxel_force") or self.max_force
        if "tactile" not in getattr(env.observation_space, "spaces", {}):
            raise UserError(
                "the force cap needs a tactile env (an observation with a 'tactile' force map); "
                "build the env with tactile=True"
            )
        self.kind, self.open_step, self.enforce = action_kind(env), open_step, enforce
        self.squeeze_margin = self.max_force / (2 * _finger_gain(env)) if self.kind == "explore" else None
        self._robosuite = hasattr(env.unwrapped, "robosuite_env")  # LIBERO itself, not a stand-in with its action
        if self.kind == "libero" and enforce and self._robosuite:
            step = libero_closing_step_force(env.unwrapped)
            if self.max_force <= step:
                raise UserError(
                    f"--max-contact-force {self.max_force:g} is at or below the {step:g} N one LIBERO gripper "
                    "command step adds to a squeeze, so the gripper could never close; give more than that"
                )
        self.episode = EpisodeSafety()
        self._done = _Finished()
        self._grip = -1.0  # the exploration scene's executed grip command (its resets open the hand)
        self._obs: dict | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Resets the env and the episode's figures; returns (obs, info)."""
        if self.episode.steps:
            self._done.episodes.append(self.episode)
        obs, info = self.env.reset(seed=seed, options=options)
        self.episode, self._grip, self._obs = EpisodeSafety(), -1.0, obs
        return obs, {**info, **self._info(obs, False)}

    def engaged(self, obs: dict) -> bool:
        """True if ``obs``'s reading exceeds a cap."""
        total, taxel = contact_forces(obs["tactile"])
        return total > self.max_force or taxel > self.max_taxel_force

    def safe_action(self, action: np.ndarray, obs: dict) -> tuple[np.ndarray, bool]:
        """The action to execute after ``obs`` and whether it overrides ``action``.

        Args:
            action: The policy's action.
            obs: The latest observation.
        """
        a = np.array(action, dtype=np.float64).reshape(-1)
        over = self.enforce and self.engaged(obs)
        if self.kind == "libero":
            if over:
                a[:6], a[6] = 0.0, -1.0
            elif (
                self.enforce
                and a[6] > 0
                and self._robosuite
                and libero_squeeze_after_closing(self.env.unwrapped, obs) > self.max_force
            ):
                a[6] = 0.0  # robosuite's gripper integrates sign(grip): 0 keeps its target where it is
            return a, over
        if over:
            a[:3] = self._hold_motion(obs)
            a[3] = max(-1.0, self._grip - self.open_step)
        elif self.enforce:
            a[3] = min(float(np.clip(a[3], -1.0, 1.0)), self._closest_grip(obs))
        self._grip = float(np.clip(a[3], -1.0, 1.0))
        return a, over

    def _closest_grip(self, obs: dict) -> float:
        # the grip whose finger target sits squeeze_margin inside the measured opening
        assert self.squeeze_margin is not None  # set for the "explore" kind, the only one that calls this
        target = max(0.0, float(obs["state"][3]) - self.squeeze_margin)
        return 1.0 - 2.0 * target / OPEN_WIDTH

    def _hold_motion(self, obs: dict) -> np.ndarray:
        from tasks.explore.env import MAX_DELTA

        target = getattr(self.env.unwrapped, "target", None)  # the carrier's position target
        if target is None:
            return np.zeros(3)
        return np.clip((np.asarray(obs["state"][:3], np.float64) - target) / MAX_DELTA, -1.0, 1.0)

    def step(self, action):
        """Executes the safe action; returns (obs, reward, terminated, truncated, info) with ``safety/*`` keys."""
        if self.enforce:
            executed, over = self.safe_action(action, self._obs)
            action = executed.astype(np.asarray(action).dtype)
        else:
            over = False  # measure-only: the policy's action object itself goes to the env
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._obs = obs
        self.episode.steps += 1
        self.episode.interventions += int(over)
        return obs, reward, terminated, truncated, {**info, **self._info(obs, over)}

    def _info(self, obs: dict, over: bool) -> dict[str, Any]:
        total, taxel = contact_forces(obs["tactile"])
        ep = self.episode
        ep.peak_force, ep.peak_taxel_force = max(ep.peak_force, total), max(ep.peak_taxel_force, taxel)
        if total > self.max_force or taxel > self.max_taxel_force:
            ep.violations += 1
        return {
            "safety/force": total,
            "safety/taxel_force": taxel,
            "safety/intervened": bool(over),
            "safety/peak_force": ep.peak_force,
            "safety/violations": ep.violations,
            "safety/interventions": ep.interventions,
        }

    def get_counter_state(self) -> dict[str, Any]:
        """The per-episode figures so far and the executed grip (JSON-ready), for a checkpoint.

        Exploration checkpoints are taken between episodes, so this with the
        env's own state is all a resumed run needs to report the same `stats`
        as its uninterrupted twin.
        """
        return {"episode": asdict(self.episode), "done": [asdict(e) for e in self._done.episodes], "grip": self._grip}

    def set_counter_state(self, state: dict[str, Any]) -> None:
        """Restores what `get_counter_state` returned."""
        self.episode = EpisodeSafety(**state["episode"])
        self._done = _Finished([EpisodeSafety(**e) for e in state["done"]])
        self._grip = float(state["grip"])

    def stats(self) -> dict[str, Any]:
        """Summary of the finished episodes (and the current one if it has steps), JSON-ready.

        Returns:
            ``{"max_force", "max_taxel_force", "enforced", "episodes", "steps", "interventions",
            "violations", "intervention_rate", "peak_force": [per episode], "peak_force_max",
            "peak_force_mean"}``.
        """
        eps = self._done.episodes + ([self.episode] if self.episode.steps else [])
        peaks = [e.peak_force for e in eps]
        steps = sum(e.steps for e in eps)
        return {
            "max_force": self.max_force,
            "max_taxel_force": self.max_taxel_force,
            "enforced": self.enforce,
            "episodes": len(eps),
            "steps": steps,
            "interventions": sum(e.interventions for e in eps),
            "violations": sum(e.violations for e in eps),
            "intervention_rate": sum(e.interventions for e in eps) / steps if steps else 0.0,
            "peak_force": peaks,
            "peak_force_max": max(peaks, default=0.0),
            "peak_force_mean": float(np.mean(peaks)) if peaks else 0.0,
        }


def wrap_force_cap(env: gym.Env, max_force: float | None, measure: bool = False) -> gym.Env:
    """``env`` behind a `ForceCap` of ``max_force`` newtons; for None (the CLI's flag unset) ``env`` itself.

    Args:
        env: A tactile env.
        max_force: ``--max-contact-force`` or None.
        measure: Without a cap, wrap ``env`` in a measure-only ``ForceCap(env, REFERENCE_FORCE,
            enforce=False)`` instead of returning it bare: the actions pass unchanged, the safety
            figures are recorded.
    """
    cap = check_max_force(max_force)
    if cap is not None:
        return ForceCap(env, cap)
    return ForceCap(env, REFERENCE_FORCE, enforce=False) if measure else env
