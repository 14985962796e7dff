"""TrackingEnv._step_device is graph-capturable (issue 5), checked on Warp's CPU device.

On CUDA the env captures ``_step_device`` once and replays the recorded launches. A replay is the
same as an eager call only if the call's work is fixed: the same kernels and torch ops in the same
order with the same arguments (random streams advance through device counters, not Python ones), no
Python state that changes between calls, no fresh torch tensors (allocations inside a capture would
be freed and reused behind the graph's back) and no host reads. These tests run ``_step_device``
eagerly twice and compare a trace of everything it launches.
"""

from __future__ import annotations

import sys

import mujoco_warp as mjw
import numpy as np
import pytest
import torch
import warp as wp
from torch.utils._python_dispatch import TorchDispatchMode

from fast_warp.env import EnvConfig, TrackingEnv
from fast_warp.env.tracking import SUCCESS_DECAY
from fast_warp.kernels.randomization import RandomizationConfig
from fast_warp.kernels.rewards import REWARD_TERMS

from .test_tracking_env import NUM_WORLDS, motion_dir  # noqa: F401  (module fixture)


def _sig(x):
    """Hashable identity of a launch argument: buffers by address/shape/dtype, values by value."""
    if isinstance(x, wp.array):
        return ("wp", x.ptr, x.shape, str(x.dtype))
    if isinstance(x, torch.Tensor):
        return ("torch", x.data_ptr(), tuple(x.shape), x.stride(), str(x.dtype))
    if isinstance(x, list | tuple):
        return tuple(_sig(v) for v in x)
    if isinstance(x, dict):
        return tuple((k, _sig(v)) for k, v in sorted(x.items()))
    if hasattr(x, "_ctype"):  # Warp struct instance: its bytes (array fields as pointers)
        return ("struct", type(x).__name__, bytes(x._ctype))
    if isinstance(x, wp.Device | wp.Stream):
        return str(x)
    if isinstance(x, int | float | bool | str | type(None) | torch.dtype):
        return x
    try:  # Warp vectors, quaternions, matrices
        return (type(x).__name__, tuple(float(v) for v in x))
    except TypeError:
        return (type(x).__name__, repr(x))


class _TorchTrace(TorchDispatchMode):
    """Records every aten op with its arguments, and the ops whose results are fresh tensors or values."""

    def __init__(self, trace: list):
        super().__init__()
        self.trace, self.fresh = trace, []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        self.trace.append(("torch", str(func), _sig(list(args)), _sig(kwargs)))
        if any(r.alias_info is None for r in func._schema.returns):
            self.fresh.append(str(func))  # allocates a tensor or returns a value to the host
        return func(*args, **kwargs)


def _caller_module() -> str:
    """Module of the first frame above the tracer that is not Warp itself (wp.zeros → zero_ …)."""
    f = sys._getframe(2)
    while f is not None and f.f_globals.get("__name__", "").startswith("warp"):
        f = f.f_back
    return "" if f is None else f.f_globals.get("__name__", "")


@pytest.fixture
def traced(monkeypatch):
    """``run(env)`` calls env._step_device() and returns (trace, fresh torch ops).

    mujoco-warp's ``wp.capture_while``/``wp.capture_if`` (solver iterations, collision branches) are
    conditional nodes in a graph but loop on the host when eager: each counts as one entry (its
    function and arguments), and what runs inside it is not traced. mujoco-warp's own launches are
    traced by kernel only: eager, it allocates scratch arrays per call (graph-owned memory once
    captured, as in BatchedSim's own graph), so their addresses differ between eager calls.
    """
    trace: list = []
    depth = [0]

    def wrap(name, fn, owner_is_array=False, conditional=False):
        def rec(*args, **kwargs):
            if depth[0] == 0:
                head = args[0] if args else kwargs.get("kernel")
                key = "array" if owner_is_array else getattr(head, "key", getattr(head, "__name__", None))
                if conditional:
                    key = tuple(getattr(v, "__name__", None) for v in kwargs.values() if callable(v))
                if _caller_module().startswith("mujoco_warp"):
                    trace.append((name, key, "mujoco_warp"))
                else:
                    values = {k: v for k, v in kwargs.items() if not callable(v)}
                    trace.append((name, key, _sig(list(args)), _sig(values)))
            depth[0] += conditional
            try:
                return fn(*args, **kwargs)
            finally:
                depth[0] -= conditional

        return rec

    for name in ("launch", "launch_tiled", "copy", "capture_while", "capture_if"):
        cond = name.startswith("capture_")
        monkeypatch.setattr(wp, name, wrap(name, getattr(wp, name), conditional=cond))
    for name in ("zero_", "fill_", "assign"):
        monkeypatch.setattr(wp.array, name, wrap(name, getattr(wp.array, name), owner_is_array=True))

    def run(env):
        trace.clear()
        mode = _TorchTrace(trace)
        with wp.ScopedDevice(env.wp_device), mode:
            env._step_device()
        return list(trace), mode.fresh

    return run


_OBJECTS = (
    "",
    "sim",
    "randomizer",
    "sampler",
    "observer",
    "terminations",
    "rewards",
    "contacts",
    "action_delay",
)


def _python_state(env) -> dict:
    """Plain Python attributes of the env and its parts, and the identity of every buffer attribute."""
    out = {}
    for path in _OBJECTS:
        obj = getattr(env, path) if path else env
        if obj is None:  # an optional part that is off (action_delay)
            continue
        for k, v in vars(obj).items():
            if isinstance(v, int | float | bool | str | type(None)) or (
                isinstance(v, tuple) and all(isinstance(e, int | float | str) for e in v)
            ):
                out[f"{path}.{k}"] = v
            elif isinstance(v, wp.array | torch.Tensor) or v is None:
                out[f"{path}.{k}"] = ("buffer", id(v))
            elif k == "_graph":
                out[f"{path}.{k}"] = id(v)
    return out


def _make(motion_dir, **kw) -> TrackingEnv:  # noqa: F811
    return TrackingEnv(EnvConfig(num_worlds=NUM_WORLDS, device="cpu", motions=str(motion_dir), seed=7, **kw))


def _outputs(env) -> dict[str, torch.Tensor]:
    t = wp.to_torch
    return {
        "policy": env.obs_actor.clone(), "critic": env.obs_critic.clone(), "reward": env._reward.clone(),
        "dones": env.dones.clone(), "qpos": env.sim.qpos.clone(), "qvel": env.sim.qvel.clone(),
        "ctrl": env.sim.ctrl.clone(), "clip": env.clip_id.clone(), "time": env.motion_time.clone(),
        "friction": t(env.sim.model.geom_friction).clone(), "term_sums": env.term_sums.clone(),
    }  # fmt: skip


def test_capture_flag_is_cuda_only(motion_dir):  # noqa: F811
    env = _make(motion_dir, capture_graph=True)
    assert env.cfg.capture_graph and not env.use_graph  # CPU: eager, whatever the flag says
    env.step(torch.zeros(NUM_WORLDS, env.num_actions))
    assert env._graph is None and env.sim._graph is None


@pytest.mark.parametrize("fast_reset,delay", [(True, False), (False, False), (True, True)])
def test_step_device_launches_are_fixed(motion_dir, traced, monkeypatch, fast_reset, delay):  # noqa: F811
    """Two calls launch the same kernels/ops with the same arguments, change no Python state and
    allocate no torch tensors: replaying the first call's graph is the same as running the second.
    Both reset paths (EnvConfig.fast_reset); the fast one never calls mujoco-warp's kinematics. With
    the action delay on, its hook's launches between the substeps too."""
    rand = RandomizationConfig(action_delay_ms=(0.0, 20.0) if delay else (0.0, 0.0))
    env = _make(motion_dir, fast_reset=fast_reset, randomization=rand)
    assert (env.action_delay is not None) == delay
    if fast_reset:
        for name in ("kinematics", "com_pos", "com_vel"):
            monkeypatch.setattr(mjw, name, lambda *a, _n=name, **k: pytest.fail(f"mjw.{_n} called"))
    gen = torch.Generator().manual_seed(0)
    env.action_in.copy_(torch.randn(NUM_WORLDS, env.num_actions, generator=gen))
    counters = (env.step_counter, env.randomizer.calls, env.sampler.draws)
    counters += (env.action_delay.calls,) if delay else ()
    c0 = [int(c.numpy()[0]) for c in counters]
    state0 = _python_state(env)
    trace1, fresh1 = traced(env)
    state1 = _python_state(env)
    c1 = [int(c.numpy()[0]) for c in counters]
    env.action_in.copy_(torch.randn(NUM_WORLDS, env.num_actions, generator=gen))  # new data, same buffer
    trace2, fresh2 = traced(env)
    assert _python_state(env) == state1 == state0
    assert fresh1 == [] and fresh2 == [], f"torch ops that allocate or read back: {sorted(set(fresh1))}"
    kernels = {e[1] for e in trace1 if e[0] == "launch"}
    expected = ["push_kernel", "reset_state_kernel", "sample_kernel", "actor_obs_kernel", "reward_kernel"]
    fused = ["body_kinematics_kernel", "reset_buffers_kernel"]
    expected += ["delayed_target_kernel", "sample_delay_kernel", "hold_reset_pose_kernel"] * delay
    for k in expected + fused * fast_reset:
        assert any(k in str(name) for name in kernels), k  # the trace sees the task kernels
    if not fast_reset:
        assert not any(k in str(name) for name in kernels for k in fused)
    # The kinematics refresh: every world after the physics, then the reset worlds (mask, early exit:
    # one launch over every world with the same arguments at each call, whatever the mask holds).
    kin = [e for e in trace1 if e[0] == "launch" and "body_kinematics_kernel" in str(e[1])]
    assert len(kin) == 2 * fast_reset
    if fast_reset:
        first, second = (dict(e[3])["inputs"] for e in kin)
        assert first[-2:] == (None, 0)  # every world
        assert second[-2:] == (_sig(env.wp_reset_mask), 1)  # the reset worlds
        assert dict(kin[0][3])["dim"] == dict(kin[1][3])["dim"] == NUM_WORLDS
    assert any(e[0] == "torch" for e in trace1) and len(trace1) > 100  # ... torch ops and physics
    assert len(trace1) == len(trace2)
    for i, (a, b) in enumerate(zip(trace1, trace2, strict=True)):
        assert a == b, f"launch {i} differs between calls:\n{a}\n{b}"
    # The random streams moved on through their device counters: one env step, push + 4 reset
    # draws of the randomiser (randomize=True), one sampler draw.
    c2 = [int(c.numpy()[0]) for c in counters]
    steps = [1, 5, 1] + [1] * delay  # the delay's own counter: one draw per reset pass
    assert [b - a for a, b in zip(c0, c1, strict=True)] == steps
    assert [b - a for a, b in zip(c1, c2, strict=True)] == steps
    if delay:  # one hook launch per substep, each with its substep index
        hook = [dict(e[3])["inputs"][0] for e in trace1 if e[0] == "launch" and "delayed_target" in str(e[1])]
        assert hook == list(range(env.cfg.sim.substeps))


def test_step_device_deterministic_and_equal_to_step(motion_dir):  # noqa: F811
    """Two envs of one seed through _step_device agree bit for bit, and with step() (host part on top)."""
    a, b, c = _make(motion_dir), _make(motion_dir), _make(motion_dir)
    gen = torch.Generator().manual_seed(2)
    for _ in range(3):
        act = 0.8 * torch.randn(NUM_WORLDS, a.num_actions, generator=gen)
        with wp.ScopedDevice(a.wp_device):
            for env in (a, b):
                env.action_in.copy_(act)
                env._step_device()
        obs, rew, dones, extras = c.step(act)
        oa, ob, oc = _outputs(a), _outputs(b), _outputs(c)
        for k in oa:
            assert torch.equal(oa[k], ob[k]), k
            assert torch.equal(oa[k], oc[k]), k
        assert torch.equal(obs["policy"], oa["policy"]) and torch.equal(rew, oa["reward"])
        assert torch.equal(dones, oa["dones"]) and torch.equal(extras["time_outs"], c._time_out)
    # observation noise and randomisation actually draw (not a frozen stream): noisy policy rows differ
    # from the noise-free critic copy of the same terms
    d = a.obs_actor.shape[1]
    assert not torch.equal(a.obs_actor, a.obs_critic[:, :d])


def test_step_makes_no_torch_host_read(motion_dir, monkeypatch):  # noqa: F811
    """step() (the device part and the host part: log, observations) converts no tensor to a Python value
    or a host copy, so a training rollout (sync-free collection) never waits for the GPU in the env. Up to
    the step after random actions first end an episode (the reset path ran), and over at least two of the
    sampler's updates (every 3 steps here). On CPU the device part runs eagerly; on CUDA it is the graph
    whose replay test_step_device_launches_are_fixed vouches for."""
    from fast_warp.kernels.sampler import SamplerConfig
    from tests.training import SyncOpTrace, spy_reads

    env = _make(motion_dir, sampler=SamplerConfig(update_every=3))
    gen = torch.Generator().manual_seed(5)
    done_at = None
    for step in range(200):
        act = 2.0 * torch.randn(NUM_WORLDS, env.num_actions, generator=gen)
        with monkeypatch.context() as m, SyncOpTrace() as trace:  # Python reads, and syncs inside aten ops
            calls = spy_reads(m)
            _, _, dones, _ = env.step(act)
        assert calls == [] and trace.ops == [], (step, calls, trace.ops)
        if done_at is not None and step >= 6:
            break
        if done_at is None and dones.any():
            done_at = step
    assert done_at is not None  # an episode ended and its world was reset


def test_log_matches_direct_reductions(motion_dir):  # noqa: F811
    """The host part's log reads the step's persistent buffers (episode sums taken before the reset)."""
    env = _make(motion_dir, randomize=False, obs_noise=False)
    gen = torch.Generator().manual_seed(4)
    seen_done = False
    acc, count = torch.zeros(len(REWARD_TERMS)), torch.zeros(())
    for _ in range(40):
        before = env.term_sums.clone()
        _, _, dones, extras = env.step(2.0 * torch.randn(NUM_WORLDS, env.num_actions, generator=gen))
        # Episode_Reward/* is the decayed mean over recent finished episodes (never a 0 for "none")
        acc = acc * SUCCESS_DECAY + ((before + env._terms) * dones.unsqueeze(1)).sum(0)
        count = count * SUCCESS_DECAY + dones.sum()
        ep = acc / count.clamp(min=1e-6)
        got = torch.stack([extras["log"][f"Episode_Reward/{n}"] for n in REWARD_TERMS])
        torch.testing.assert_close(got, ep, atol=1e-6, rtol=1e-5)
        torch.testing.assert_close(
            torch.stack([extras["log"][f"Reward/{n}"] for n in REWARD_TERMS]), env._terms.mean(0)
        )
        assert (env.term_sums[dones] == 0).all() and (env.episode_length_buf[dones] == 0).all()
        seen_done |= bool(dones.any())
    assert seen_done, "large random actions must end some episodes"
    assert np.isfinite(float(extras["log"]["Episode/success_rate"]))
