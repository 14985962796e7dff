"""Configuration of the tracking environment (dataclasses; every field is a CLI override).

One home per value: the world count, device, seed and CoM-aware switch live here, and the nested
configs that also carry them (``SimConfig.num_worlds``, ``RewardConfig.com_aware``, the sampler and
randomiser seeds, ``RewardConfig.dt`` = physics timestep × substeps) are set from them in
``__post_init__`` (``DERIVED``). They have no flag of their own; naming one is refused
(``fast_warp.config_cli``), so every value a run is given reaches the object it names.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import ClassVar, Literal

from fast_warp.kernels.observations import ObsNoiseConfig, actor_layout
from fast_warp.kernels.randomization import RandomizationConfig
from fast_warp.kernels.rewards import RewardConfig
from fast_warp.kernels.sampler import SamplerConfig
from fast_warp.sim.config import SimConfig


@dataclass
class EnvConfig:
    """Everything that defines a ``TrackingEnv``: world count, device, physics backend, motions,
    episode length, CoM-aware rewards, randomisation, observation layout and termination protocol.

    Sub-configs: ``sim`` (physics), ``rewards``, ``randomization`` and ``noise`` (actor observation noise).
    """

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
    # Actor observation layout (kernels.observations.ACTOR_LAYOUTS): "full" (ACTOR_LAYOUT) or "robot"
    # (no base linear velocity or global position: deployable without a state estimator). The
    # critic stays privileged either way.
    actor_obs: Literal["full", "robot"] = "full"
    termination_protocol: str = "train"  # "train" | "base_comparison" | "com_ablation" (kernels.terminations)
    # CUDA: capture the whole env step (physics, task kernels, resets, observations) as one CUDA graph
    # after a warm-up step (TrackingEnv._step_device). Ignored on the CPU, which always runs eagerly.
    # Off: on an H100 it ran correctly but only 1 % faster (BENCHMARKS.md); the physics is always a graph.
    capture_graph: bool = False
    # Reset path and kinematics refreshes (TrackingEnv._step_device / _reset_masked): True runs the
    # reset's reference lookup and buffer clears on the reset worlds only (mask early-exit, one kernel
    # for the clears) and refreshes the kinematics with one fused kernel (kernels.kinematics: the
    # fields the task reads), every world after the physics and the reset worlds after the reset;
    # False is the previous path (all-world lookup, torch masked fills, mujoco-warp kinematics +
    # com_pos + com_vel of every world at both points), kept for comparison (python -m
    # fast_warp.bench env / task). Either way rewards and observations read the post-step state.
    fast_reset: bool = True
    sim: SimConfig = field(default_factory=SimConfig)
    rewards: RewardConfig = field(default_factory=RewardConfig)
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    noise: ObsNoiseConfig = field(default_factory=ObsNoiseConfig)
    sampler: SamplerConfig = field(default_factory=SamplerConfig)

    # nested field -> the field(s) of this config it follows (no flag of its own; see the module docstring)
    DERIVED: ClassVar[dict[str, tuple[str, ...]]] = {
        "sim.num_worlds": ("num_worlds",),
        "sim.device": ("device",),
        "rewards.com_aware": ("com_aware",),
        "rewards.dt": ("sim.scene.timestep", "sim.substeps"),
        "sampler.seed": ("seed",),
        "randomization.seed": ("seed",),
    }

    def __post_init__(self) -> None:
        actor_layout(self.actor_obs)  # refuses an unknown layout name
        # New nested objects (replace), never edits: dataclasses.replace shares them with the source config.
        self.sim = replace(self.sim, num_worlds=self.num_worlds, device=self.device)
        dt = self.sim.scene.timestep * self.sim.substeps
        self.rewards = replace(self.rewards, com_aware=self.com_aware, dt=dt)
        self.sampler = replace(self.sampler, seed=self.seed)
        self.randomization = replace(self.randomization, seed=self.seed)

    def resolved(self) -> EnvConfig:
        """A copy with the derived fields set again (after in-place edits like ``cfg.com_aware = False``)."""
        return replace(self)
