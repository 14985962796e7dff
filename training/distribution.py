"""The action distribution: rsl-rl's Gaussian with a state-independent std, sampled without a host read.

``torch.normal(mean, std)`` with a tensor std checks ``std >= 0`` on the host: one CUDA synchronisation per
action sample (found by torch's sync debug mode on a GPU, in every rollout step). Here the std is
clamped positive by construction, and ``mean + std * ε`` with ``ε`` drawn by ``torch.randn`` from the same
generator is the very computation ``torch.normal`` makes after its check: the same numbers, bit for bit.
A NaN std, which ``torch.normal``'s check refused, now gives NaN actions: the training loop's NaN record
names them (``FastPPO``) at the rollout's end, before anything is learnt.
"""

from __future__ import annotations

import torch
from rsl_rl.modules import distribution as rsl_distribution

CLASS_NAME = "fast_warp.training.distribution:GaussianDistribution"  # as rsl-rl's distribution_cfg names it


class GaussianDistribution(rsl_distribution.GaussianDistribution):
    """rsl-rl's ``GaussianDistribution`` (same parameters, state dict and log-probabilities) whose
    ``sample`` makes no host read; a ``distribution_cfg`` names it by ``CLASS_NAME``."""

    def sample(self) -> torch.Tensor:
        """A sample of N(mean, std²) per element: ``mean + std * ε``, ε ~ N(0, 1)."""
        normal = self._distribution
        if normal is None:
            raise RuntimeError("GaussianDistribution.sample() before update(): no mean to sample around")
        with torch.no_grad():  # a sample carries no graph, as torch.distributions' sample()
            eps = torch.randn(normal.batch_shape, dtype=normal.loc.dtype, device=normal.loc.device)
            return eps.mul_(normal.scale).add_(normal.loc)
