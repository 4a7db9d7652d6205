"""Steering heads, their baselines, and the frozen-VLA noise decoder.

Importing this package loads nothing heavy: LeRobot is imported only when a
decoder is loaded (``policies.vla.load_decoder``).

* ``policies.vla``: ``VLADecoder.decode(observation, noise) -> action chunk``.
* ``policies.noise``: the ``tiled`` / ``full`` noise action spaces.
* ``policies.steering_head``: the SAC noise policy (Encoder + Actor), Hub-ready.
* ``policies.evaluation``: success rate of a VLA, with Gaussian or steered noise.
"""
