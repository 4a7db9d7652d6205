"""tacex-dsrl: the model code every experiment shares.

Configs, encoders, the ensemble dynamics model, the modality-weighted TacEx
bonus, SAC/MaxInfoSAC losses and learners, and the replay buffer. Importing
this package loads nothing heavy; submodules import torch when used.
"""

__version__ = "0.1.0"
