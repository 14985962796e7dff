"""Action delay: the new PD target reaches the actuators a few physics substeps into the policy step.

Not part of the paper's randomisation. In plain MuJoCo a 20 ms delay costs the shipped base 4 of
performer M's 20 clips at 200 Hz (privileged, 70 → 50 %; docs/deploy.md). Training with
``RandomizationConfig.action_delay_ms = (lo, hi)`` draws a delay of d substeps per world at every reset,
d uniform over the multiples of the physics timestep in [lo, hi]. Within a policy step, substeps k < d
keep the previous step's target and substeps k ≥ d apply the new one; d = substeps (a whole policy step)
applies every target one step late. The sim2sim harness's ``action_delay_ms`` condition
(``fast_warp.eval.conditions``) is the same model with one fixed d. At a reset the held target is the
reset state's joint positions (the robot holds where it stands until its first target arrives).

The draws use the randomisation module's ``world_rng`` (salt 7) with a device launch counter of their
own, so the other randomisation streams are the same with the delay on or off, and a captured CUDA
graph draws fresh delays at every replay. The batched evaluation (``fast_warp.eval``) runs with
``randomize`` off, so without a delay; the CPU sim2sim harness evaluates one.
"""

from __future__ import annotations

import math

import warp as wp

from fast_warp import robot
from fast_warp.kernels.randomization import advance_counter, make_counter, world_rng

NUM_JOINTS = wp.constant(robot.NUM_JOINTS)
JOINT_QPOS = wp.constant(7)  # qpos of joint j is qpos[7 + j] (after the free root's 3 + 4)


@wp.kernel
def sample_delay_kernel(
    mask: wp.array(dtype=wp.bool),
    seed: int,
    counter: wp.array(dtype=wp.int32),
    lo: int,
    hi: int,
    delay: wp.array(dtype=wp.int32),
):
    """Per world in mask: delay[w] ~ uniform integer in [lo, hi] substeps."""
    w = wp.tid()
    if not mask[w]:
        return
    st = world_rng(seed, 7, counter[0], w)
    delay[w] = wp.randi(st, lo, hi + 1)


@wp.kernel
def hold_reset_pose_kernel(
    mask: wp.array(dtype=wp.bool),
    qpos: wp.array2d(dtype=float),
    target_prev: wp.array2d(dtype=float),
):
    """Per world in mask: the held target is the reset state's joint positions."""
    w = wp.tid()
    if not mask[w]:
        return
    for j in range(NUM_JOINTS):
        target_prev[w, j] = qpos[w, JOINT_QPOS + j]


@wp.kernel
def delayed_target_kernel(
    substep: int,
    delay: wp.array(dtype=wp.int32),
    target_prev: wp.array2d(dtype=float),
    target_new: wp.array2d(dtype=float),
    ctrl: wp.array2d(dtype=float),
):
    """ctrl[w, j] = target_prev[w, j] while substep < delay[w], then target_new[w, j]."""
    w, j = wp.tid()
    if substep < delay[w]:
        ctrl[w, j] = target_prev[w, j]
    else:
        ctrl[w, j] = target_new[w, j]


def delay_substeps(range_ms: tuple[float, float], timestep_s: float, substeps: int) -> tuple[int, int]:
    """(lo, hi) in substeps of ``timestep_s`` for a delay range in ms; ValueError names a bad range."""
    step_ms = 1000.0 * timestep_s
    lo_ms, hi_ms = (float(x) for x in range_ms)
    if not 0.0 <= lo_ms <= hi_ms <= substeps * step_ms + 1e-9:
        raise ValueError(
            f"randomization.action_delay_ms {range_ms}: need 0 <= low <= high <= one policy step "
            f"({substeps} substeps of {step_ms:g} ms = {substeps * step_ms:g} ms)"
        )
    out = []
    for ms in (lo_ms, hi_ms):
        k = ms / step_ms
        if not math.isclose(k, round(k), abs_tol=1e-6):
            raise ValueError(
                f"randomization.action_delay_ms {range_ms}: {ms:g} ms is not a multiple of the "
                f"{step_ms:g} ms timestep"
            )
        out.append(int(round(k)))
    return out[0], out[1]


class ActionDelay:
    """Per-world delay (substeps), the held and the new PD target, and their launchers.

    ``ctrl`` is the sim's (N, 29) PD-target array, which ``apply`` writes. ``TrackingEnv`` writes each
    step's target into ``target_new``; ``apply(k)`` runs before physics substep k
    (``BatchedSim.before_substep``); ``end_step()`` makes the new target the held one;
    ``reset(mask, qpos)`` draws the reset worlds' delays and holds their reset pose.
    """

    def __init__(self, ctrl: wp.array, lo: int, hi: int, seed: int):
        if not 0 <= lo <= hi:
            raise ValueError(f"delay substeps ({lo}, {hi}): need 0 <= low <= high")
        self.ctrl, self.lo, self.hi, self.seed = ctrl, lo, hi, seed
        self.num_worlds, self.device = num_worlds, device = ctrl.shape[0], ctrl.device
        self.delay = wp.zeros(num_worlds, dtype=wp.int32, device=device)
        self.target_prev = wp.zeros((num_worlds, robot.NUM_JOINTS), dtype=float, device=device)
        self.target_new = wp.zeros((num_worlds, robot.NUM_JOINTS), dtype=float, device=device)
        self.calls = make_counter(device)

    def reset(self, mask: wp.array, qpos: wp.array) -> None:
        """Masked worlds: a fresh delay, and their reset joint positions as the held target."""
        advance_counter(self.calls)
        ins = [mask, self.seed, self.calls, self.lo, self.hi]
        wp.launch(sample_delay_kernel, self.num_worlds, inputs=ins, outputs=[self.delay], device=self.device)
        wp.launch(hold_reset_pose_kernel, self.num_worlds, inputs=[mask, qpos], outputs=[self.target_prev],
                  device=self.device)  # fmt: skip

    def apply(self, substep: int) -> None:
        """Write the sim's ctrl for physics substep ``substep``: held or new target, per world."""
        ins = [substep, self.delay, self.target_prev, self.target_new]
        dim = (self.num_worlds, robot.NUM_JOINTS)
        wp.launch(delayed_target_kernel, dim, inputs=ins, outputs=[self.ctrl], device=self.device)

    def end_step(self) -> None:
        """After the step's substeps: the new target becomes the held one."""
        wp.copy(self.target_prev, self.target_new)
