"""Configuration of the tracking environment (dataclasses; every field is a CLI override)."""

from __future__ import annotations

from dataclasses import dataclass, field

from fast_warp.kernels.observations import ObsNoiseConfig
from fast_warp.kernels.randomization import RandomizationConfig
from fast_warp.kernels.rewards import RewardConfig
from fast_warp.kernels.sampler import SamplerConfig
from fast_warp.sim.batched import SimConfig


@dataclass
class EnvConfig:
    num_worlds: int = 64
    device: str | None = None  # None: CUDA when available, else Warp's CPU device
    seed: int = 0
    backend: str = "mujoco_warp"  # physics: "mujoco_warp" | "newton" (fast_warp.sim.backend.BACKENDS)
    # A motion file, a folder of clips, "bundled:stable|lowq" (shipped procedural clips), "corpus:NAME"
    # (fast_warp/data/corpora/NAME.yaml) or a corpus manifest .yaml (fast_warp.motions.sets).
    motions: str = "bundled:stable"
    motion_root: str | None = None  # where a corpus's relative paths start (default $FAST_WARP_MOTIONS)
    episode_length_s: float = 10.0  # episodes also end (successfully) at the clip's last frame
    com_aware: bool = True  # CoM-aware tracking weight + balance reward (False: the ablation)
    randomize: bool = True  # domain randomisation and pushes (False: evaluation physics)
    obs_noise: bool = True  # actor observation noise (False: evaluation)
    termination_protocol: str = "train"  # "train" | "base_comparison" | "com_ablation" (kernels.terminations)
    # CUDA: capture the whole env step (physics, task kernels, resets, observations) as one CUDA graph
    # after a warm-up step (TrackingEnv._step_device). Ignored on the CPU, which always runs eagerly.
    # Off: on an H100 it ran correctly but only 1 % faster (BENCHMARKS.md); the physics is always a graph.
    capture_graph: bool = False
    sim: SimConfig = field(default_factory=SimConfig)
    rewards: RewardConfig = field(default_factory=RewardConfig)
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    noise: ObsNoiseConfig = field(default_factory=ObsNoiseConfig)
    sampler: SamplerConfig = field(default_factory=SamplerConfig)
