"""FAST adaptation settings: the variants, the paper's coefficients, the residual's std modes and inits,
and ``AdaptConfig``.

Kept free of torch and rsl-rl so ``python -m fast_warp.adapt --help`` and flag checks stay fast;
``fast_warp.training.adapt_ppo`` and ``fast_warp.training.residual`` re-export them."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

STD_MODES = ("base", "shared", "learned")  # ResidualModel's std_mode (fast_warp.training.residual)
RESIDUAL_INITS = ("orthogonal", "standard")  # ResidualModel's init of the residual's hidden layers

VARIANTS = ("frozen", "scratch", "finetune", "residual", "parseval", "kl", "fast")
# Not in the paper's seven (not in ``--variant all``): the unregularised residual with the √s-orthogonal
# init of the Parseval variants, to report the residual with both inits.
EXTRA_VARIANTS = ("residual_orth",)
ALL_VARIANTS = VARIANTS + EXTRA_VARIANTS
RESIDUAL_VARIANTS = ("residual", "residual_orth", "parseval", "kl", "fast")
# The defaults: the paper's hyper-parameter table (λ_p, λ_k), by target success at >= 95 % source
# retention at the comparison's budget (3 seeds; BENCHMARKS "Session 2026-12-25", docs/adaptation.md).
# On performer M, FAST at these values reached 71.7 ± 2.4 % against 68.3 ± 2.4 at λ_k = 0.1 (within the
# spread); on ASAP's videos FAST at λ_k = 0.1 reached 57.1 ± 0.9 % against the residual's 66.0 ± 0.9.
# FAST at these values has not run on ASAP from the shipped base.
PAPER_COEFS = {"parseval_coef": 1e-7, "kl_coef": 1e-4}
# The KL term binding: the smallest λ_k of the sweeps on performer M (1e-4, 0.1, 1, 10) at which the
# source joint error stayed at the base's. It was the default, chosen by that error, until ASAP's check.
RETAIN_COEFS = {"parseval_coef": 1e-7, "kl_coef": 0.1}


@dataclass
class AdaptConfig:
    """Adaptation settings. Coefficient defaults: PAPER_COEFS (the paper's table)."""

    variant: str = "fast"  # one of VARIANTS or EXTRA_VARIANTS (adapt.py also accepts "all")
    parseval_coef: float = PAPER_COEFS["parseval_coef"]  # λ_p
    parseval_scale: float = 2.0  # s
    kl_coef: float = PAPER_COEFS["kl_coef"]  # λ_k
    budget: int = 50  # PPO iterations, the same for every variant
    seed: int = 0
    residual_hidden_dims: tuple[int, ...] = (512, 256, 128)
    # residual policy std: base (the frozen base's, Proposition 2), shared (one learnable std, also π_b's
    # covariance in the KL) or learned (its own learnable std, KL to the base's std)
    std_mode: Literal["base", "shared", "learned"] = "base"
    # residual hidden-layer init: auto (standard for residual and kl, orthogonal for parseval, fast and
    # residual_orth), orthogonal (√s-orthogonal) or standard (PyTorch default); last layer always zero
    residual_init: Literal["auto", "orthogonal", "standard"] = "auto"

    def __post_init__(self) -> None:
        if self.std_mode not in STD_MODES:
            raise ValueError(f"std_mode {self.std_mode!r}: expected one of {STD_MODES}")
        if self.residual_init not in ("auto", *RESIDUAL_INITS):
            choices = ("auto", *RESIDUAL_INITS)
            raise ValueError(f"residual_init {self.residual_init!r}: expected one of {choices}")

    def _check_variant(self) -> None:
        if self.variant not in ALL_VARIANTS:
            raise ValueError(f"unknown variant {self.variant!r}; expected one of {ALL_VARIANTS}")

    def coefs(self) -> tuple[float, float]:
        """(λ_p, λ_k) actually used by this variant: the ablations switch the terms off."""
        self._check_variant()
        use_p = self.variant in ("parseval", "fast")
        use_k = self.variant in ("kl", "fast")
        return (self.parseval_coef if use_p else 0.0), (self.kl_coef if use_k else 0.0)

    def init(self) -> str:
        """The residual's hidden-layer init for this variant ("orthogonal" or "standard").

        Auto: the Parseval variants start at the Parseval optimum (√s-orthogonal), the others from a
        standard init, so the Parseval ablation does not compare two nets that both start at its optimum.
        """
        self._check_variant()
        if self.variant == "residual_orth":
            if self.residual_init == "standard":
                raise ValueError("residual_init standard contradicts variant residual_orth (orthogonal init)")
            return "orthogonal"
        if self.residual_init != "auto":
            return self.residual_init
        return "orthogonal" if self.variant in ("parseval", "fast") else "standard"

    @property
    def is_residual(self) -> bool:
        """True for the variants that train a residual on a frozen base (validates ``variant`` first)."""
        self._check_variant()
        return self.variant in RESIDUAL_VARIANTS
