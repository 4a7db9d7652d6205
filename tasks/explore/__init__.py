"""From-scratch exploration scenes (paper section 4.1): a floating tactile hand.

``tasks.make_env("explore/single")`` and ``tasks.make_env("explore/multi")``
build `ExploreEnv`; MuJoCo loads only then.
"""

from tasks.explore.reward import PickPlaceReward, tolerance

SCENE_NAMES: tuple[str, ...] = ("explore/single", "explore/multi")

__all__ = ["SCENE_NAMES", "PickPlaceReward", "tolerance"]
