"""Observation normalisation that an unseen but legal input cannot blow up.

rsl-rl's ``EmpiricalNormalization`` divides by the running std (+1e-2). An input that never moved in
the training data (the wrists of the procedural clips) has a std of ~0, so a real clip that moves it
arrives hundreds of standard deviations out and the policy's actions explode. ``RobustNormalization``
keeps rsl-rl's running statistics (same buffers, so checkpoints load either way) but divides by
``max(std, std_floor)`` and clips the result to ``±clip``.
"""

from __future__ import annotations

import torch
from rsl_rl.modules.normalization import EmpiricalNormalization

DEFAULT_CLIP = 10.0  # normalised units; ~all legal inputs of a trained policy lie within ±5
DEFAULT_STD_FLOOR = 0.05  # raw units (rad, m, m/s): a joint that never moved still has this spread


class RobustNormalization(EmpiricalNormalization):
    """Running mean/std normaliser whose output is clipped to ±``clip`` and whose std is floored
    at ``std_floor``, so inputs never seen during training (std ~0) stay bounded.
    """

    def __init__(self, shape, clip: float = DEFAULT_CLIP, std_floor: float = DEFAULT_STD_FLOOR, **kwargs):
        super().__init__(shape, **kwargs)
        if not clip > 0 or not std_floor >= 0:
            raise ValueError(f"obs_clip must be > 0 and obs_std_floor >= 0, got {clip}, {std_floor}")
        self.clip, self.std_floor = float(clip), float(std_floor)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Normalise ``x`` (batch, dim): clamp((x − μ) / (max(σ, std_floor) + eps), ±clip)."""
        z = (x - self._mean) / (torch.clamp(self._std, min=self.std_floor) + self.eps)
        return torch.clamp(z, -self.clip, self.clip)

    def extra_repr(self) -> str:
        """Clip and std floor for ``print(module)``."""
        return f"clip=±{self.clip:g}, std_floor={self.std_floor:g}"


def make_robust(model: torch.nn.Module, clip: float | None, std_floor: float | None) -> None:
    """Swap a model's rsl-rl normaliser for a ``RobustNormalization`` with the same statistics."""
    old = getattr(model, "obs_normalizer", None)
    if not isinstance(old, EmpiricalNormalization) or clip is None:
        return
    new = RobustNormalization(old._mean.shape[1:], clip=clip, std_floor=std_floor or 0.0, eps=old.eps)
    new.load_state_dict(old.state_dict())
    model.obs_normalizer = new.to(old._mean.device)
