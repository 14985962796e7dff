"""The eval CLI's plain-CPU-MuJoCo side: which flags a CPU run takes, and its controller."""

from __future__ import annotations

import argparse
from pathlib import Path

from fast_warp.cli_errors import user_errors
from fast_warp.eval.policies import EXTERNAL_NAMES

CPU_BACKEND = "mujoco"  # plain CPU MuJoCo (cpu_rollout), not a batched fast_warp.sim backend
PHYSICS_HZ = (200, 1000)  # = fast_warp.eval.conditions.PHYSICS_HZ (not imported: it loads mujoco)


CONDITION_FLAGS = {"physics_hz": "--physics-hz", "action_delay_ms": "--action-delay-ms",
                   "gain_scale": "--gain-scale", "friction": "--friction", "obs_noise": "--obs-noise",
                   "seed": "--seed"}  # fmt: skip


def check_cpu_args(p: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Sim2sim flags only where they act: CPU MuJoCo runs; ours there only as an ONNX export."""
    external = args.policy in EXTERNAL_NAMES
    cpu = external or args.backend == CPU_BACKEND
    given = [flag for k, flag in CONDITION_FLAGS.items() if getattr(args, k) is not None]
    given += ["--privileged"] if args.privileged else []
    given += ["--deploy-yaml"] if args.deploy_yaml else []
    if external and args.backend not in (None, CPU_BACKEND):
        p.error(f"--backend {args.backend}: {args.policy} runs on plain CPU MuJoCo only (--backend mujoco)")
    if given and not cpu:
        p.error(f"{', '.join(given)}: sim2sim conditions need --backend mujoco (plain CPU MuJoCo)")
    if external and (
        args.obs_noise is not None or args.seed is not None or args.privileged or args.deploy_yaml
    ):
        p.error(
            f"--obs-noise/--seed/--privileged/--deploy-yaml: only for our ONNX exports, not {args.policy}"
        )
    if args.seed is not None and args.obs_noise is None:
        p.error("--seed: only read with --obs-noise")
    if cpu and not external and Path(args.policy).suffix != ".onnx":
        p.error(
            f"--backend mujoco runs an ONNX export with its metadata: export {args.policy} first "
            f"(python -m fast_warp.export onnx {args.policy} --out policy.onnx)"
        )
    batched_only = {"--segment-s": args.segment_s is not None, "--num_worlds": args.num_worlds is not None,
                    "--device": args.device is not None, "--no-com-aware": args.no_com_aware,
                    "--sim": bool(getattr(args, "sim", None))}  # fmt: skip
    if cpu and any(batched_only.values()):
        named = ", ".join(k for k, v in batched_only.items() if v)
        p.error(f"{named}: only for the batched env; CPU MuJoCo runs play whole clips on one world")
    args.num_worlds = 64 if args.num_worlds is None else args.num_worlds
    if cpu:
        from fast_warp.eval.conditions import Conditions

        kw = {k: getattr(args, k) for k in CONDITION_FLAGS if getattr(args, k) is not None}
        try:
            args.conditions = Conditions(**kw)
        except ValueError as e:
            p.error(str(e))


def cpu_policy(args: argparse.Namespace, prog: str):
    """The CPU-MuJoCo controller: a released one or our ONNX export (``DeployPolicy``)."""
    from fast_warp.eval.external import external_available, make_external

    if args.policy in EXTERNAL_NAMES:
        reason = external_available(args.policy)
        if reason:
            raise SystemExit(reason)
        return make_external(args.policy)
    from fast_warp.eval.sim2sim import DeployPolicy

    c = args.conditions
    with user_errors(prog):
        return DeployPolicy(args.policy, args.privileged, c.obs_noise, c.seed, deploy_yaml=args.deploy_yaml)
