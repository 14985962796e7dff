"""Why a policy drifts from its reference root: lag along the path, sideways error, heading, distance.

    python examples/diagnose_drift.py --policy fast_warp/data/checkpoints/base.pt \
        --motions corpus:twist2_walks --motion-root ~/motions

Runs ``fast_warp.eval``'s evaluation (one world per clip from frame 0, ``--protocol``'s terminations,
the trajectory recorded) and prints, per clip, at the last tracked frame: the horizontal root error
split into its component along the reference's direction of travel (negative: behind) and across it,
the heading error, and how far the robot and the reference have travelled from their start. A robot
that lags on a straight path with a small heading error is stepping too short, not turning away.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

HEADING_FRAMES = 25  # 0.5 s at 50 Hz
MIN_STEP = 0.05  # m the reference must move in that time to have a direction of travel


def yaw(quat_wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = np.moveaxis(quat_wxyz, -1, 0)
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def drift_rows(root: np.ndarray, ref_root: np.ndarray, quat: np.ndarray, ref_quat: np.ndarray,
               frames: np.ndarray) -> list[dict]:  # fmt: skip
    """Per clip (leading axis), at its last tracked frame: along/across error (m), heading error (deg,
    last and mean |.|), distance travelled by robot and reference (m). root/ref_root: (W, T, 3)."""
    rows = []
    for i, f in enumerate(frames):
        t = max(int(f), 2)  # frames tracked: recorded steps 0 .. f-1 (two at least, for the path direction)
        err = root[i, t - 1, :2] - ref_root[i, t - 1, :2]
        # the reference's direction of travel over the last half second (one frame's step is noisy)
        step = ref_root[i, t - 1, :2] - ref_root[i, max(t - 1 - HEADING_FRAMES, 0), :2]
        along = across = float("nan")  # a reference that (nearly) stands still has no direction
        if np.linalg.norm(step) >= MIN_STEP:
            heading = step / np.linalg.norm(step)
            along = float(err @ heading)
            across = float(heading[0] * err[1] - heading[1] * err[0])
        dyaw = np.degrees(np.angle(np.exp(1j * (yaw(quat[i, :t]) - yaw(ref_quat[i, :t])))))
        rows.append({
            "along": along,
            "across": across,
            "yaw_last": float(dyaw[-1]),
            "yaw_mean": float(np.abs(dyaw).mean()),
            "travel": float(np.linalg.norm(root[i, t - 1, :2] - root[i, 0, :2])),
            "ref_travel": float(np.linalg.norm(ref_root[i, t - 1, :2] - ref_root[i, 0, :2])),
        })  # fmt: skip
    return rows


def main(argv: list[str] | None = None) -> None:
    from fast_warp.env.config import EnvConfig
    from fast_warp.env.tracking import TrackingEnv
    from fast_warp.eval.policies import load_policy, stored_env_config
    from fast_warp.eval.rollout_runner import eval_env_config, evaluate_in_env
    from fast_warp.motions.sets import load_motions

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--policy", default="fast_warp/data/checkpoints/base.pt")
    p.add_argument("--motions", default="corpus:twist2_walks")
    p.add_argument("--motion-root", default=None)
    p.add_argument("--protocol", default="base_comparison")
    p.add_argument("--device", default=None)
    a = p.parse_args(argv)
    env_cfg = stored_env_config(a.policy) or EnvConfig()
    motions = load_motions(a.motions, a.motion_root)
    env = TrackingEnv(eval_env_config(env_cfg, a.motions, a.protocol, len(motions), a.device), motions)
    policy = load_policy(a.policy, env.get_observations(), env.num_actions, env.device)
    res = evaluate_in_env(policy, env, record=True, progress="rollout")
    tr = res.trajectories
    root, ref = tr["body_pos_w"][:, :, 0], tr["ref_body_pos_w"][:, :, 0]  # pelvis (the root body)
    rows = drift_rows(root, ref, tr["body_quat_w"][:, :, 0], tr["ref_body_quat_w"][:, :, 0],
                      res.per_motion["frames"])  # fmt: skip
    print("| clip | tracked | frames | along (m) | across (m) | heading at end / mean (deg) "
          "| travelled: robot / reference (m) |\n|---|---|---:|---:|---:|---:|---:|")  # fmt: skip
    table = zip(res.names, res.per_motion["success"], res.per_motion["frames"], rows, strict=True)
    for name, ok, f, r in table:
        along, across = (("–" if np.isnan(v) else f"{v:+.2f}") for v in (r["along"], r["across"]))
        print(f"| {name} | {'yes' if ok else 'no'} | {int(f)} | {along} | {across} | "
              f"{r['yaw_last']:+.0f} / {r['yaw_mean']:.0f} | "
              f"{r['travel']:.2f} / {r['ref_travel']:.2f} |")  # fmt: skip


if __name__ == "__main__":
    torch.set_num_threads(1)
    main()
