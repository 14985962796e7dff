"""PPO and model settings (dataclasses; every field is a CLI flag), the two presets and the observation
groups the models read.

Kept free of torch and rsl-rl so ``--help`` and config parsing stay fast; ``fast_warp.training.ppo``
re-exports them."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

# rsl-rl ``obs_groups``: the actor reads the env's "policy" observations, the critic its "critic" ones.
OBS_GROUPS = {"actor": ["policy"], "critic": ["critic"]}
PRESETS = ("cpu", "gpu")
# Env fields each preset sets (applied only where EnvConfig has the field); train_preset gives the PPO side.
ENV_PRESETS: dict[str, dict[str, object]] = {
    "cpu": {"num_worlds": 64, "device": "cpu"},
    "gpu": {"num_worlds": 4096},
}


@dataclass(frozen=True)
class ModelConfig:
    """Actor or critic network: MoE (or plain MLP) sizes, activation and input normalisation."""

    kind: Literal["moe", "mlp"] = "moe"  # "mlp" = rsl-rl's plain MLPModel (ablation)
    num_experts: int = 12  # experts in the mixture
    hidden_dims: tuple[int, ...] = (512, 256, 128)  # hidden layers of each expert
    gate_hidden_ratio: float = 0.5  # gate hidden size = ratio * input size
    gate_hidden_dim: int | None = None  # gate hidden size itself (None: from the ratio); --init_from sets it
    activation: str = "elu"  # activation of experts and gate
    obs_normalization: bool = True  # running mean/std normalisation of the input
    obs_clip: float | None = 10.0  # normalised inputs clipped to ±this (None: rsl-rl's unclipped normaliser)
    obs_std_floor: float = 0.05  # the normaliser divides by max(std, this): never-seen motion stays bounded


@dataclass(frozen=True)
class TrainConfig:
    """PPO / runner settings; defaults are the FAST paper's hyper-parameter table."""

    num_steps_per_env: int = 24  # rollout length per env per iteration
    max_iterations: int = 30000  # learning iterations (not stated in the paper)
    save_interval: int = 500  # checkpoint every N iterations
    num_learning_epochs: int = 5  # PPO epochs per iteration
    num_mini_batches: int = 4  # mini-batches per epoch
    gamma: float = 0.99  # discount
    lam: float = 0.95  # GAE lambda
    clip_param: float = 0.2  # PPO ratio clip (also the value clip)
    value_loss_coef: float = 1.0  # value loss weight
    entropy_coef: float = 0.01  # entropy bonus weight
    learning_rate: float = 1e-3  # initial learning rate
    schedule: Literal["adaptive", "fixed"] = "adaptive"  # adaptive: scale LR by 1.5 to track desired_kl
    desired_kl: float = 0.01  # KL target of the adaptive schedule
    min_lr: float = 1e-5  # lower LR bound of the adaptive schedule
    max_lr: float = 1e-2  # upper LR bound (rsl-rl caps at 1e-2 itself)
    max_grad_norm: float = 1.0  # gradient clipping (actor and critic separately)
    use_clipped_value_loss: bool = True  # clip value updates like the policy ratio
    init_noise_std: float = 1.0  # initial action std (state-independent, learnt)
    tf32: bool = True  # allow TF32 matmuls on CUDA (big speed-up for 12 experts)
    bf16: bool = False  # bf16 autocast for the PPO update (rsl-rl use_mixed_precision)
    sync_free_update: bool = True  # FastPPO's update: no host sync in the minibatch loop (False: rsl-rl's)
    fused_adam: bool = True  # Adam fused=True (one kernel); False: foreach (capturable if sync-free)
    # rollout without host reads: NaN check and episode statistics read once per iteration (False: rsl-rl's
    # per-step reads)
    sync_free_collection: bool = True
    torch_compile_mode: str | None = None  # e.g. "default"; None disables torch.compile
    # the whole update (every epoch and minibatch) as one CUDA graph, replayed each iteration: same math,
    # far fewer launches (training/update_graph.py); CUDA, sync-free update, one GPU, no torch_compile_mode
    cuda_graph_update: bool = False
    init_at_random_ep_len: bool = False  # randomise episode_length_buf at start
    seed: int = 1  # torch seed for network init and sampling
    device: str | None = None  # training device; None = the env's device
    experiment_name: str = "fast_g1"  # rsl-rl experiment name
    actor: ModelConfig = field(default_factory=ModelConfig)
    critic: ModelConfig = field(default_factory=ModelConfig)


def train_preset(name: str) -> TrainConfig:
    """Training preset by name: "gpu" is the paper's setup; "cpu" a tiny network that learns visibly
    in minutes on 2 cores."""
    if name == "gpu":
        return TrainConfig()
    if name == "cpu":
        # Small MoE, 2 mini-batches of 768 samples (64 worlds x 24 steps), a calmer initial std (0.5):
        # with the paper's 1.0 the untrained G1 falls within ~0.4 s and 2 cores learn little in minutes.
        small = ModelConfig(num_experts=4, hidden_dims=(128, 64, 32))
        return TrainConfig(
            max_iterations=60, save_interval=20, num_mini_batches=2, init_noise_std=0.5,
            actor=small, critic=small, tf32=False,
        )  # fmt: skip
    raise ValueError(f"unknown preset {name!r}; choose 'cpu' or 'gpu'")
