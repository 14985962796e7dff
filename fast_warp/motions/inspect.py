"""Summary statistics and a diagnostic plot of one motion file."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fast_warp import robot
from fast_warp.motions.format import Motion


@dataclass
class MotionStats:
    """Summary statistics of a clip: duration, support phases, CoM-CoP distance and root speed."""

    name: str
    frames: int
    duration: float  # s
    single_support: float  # fraction of frames with exactly one foot in contact
    double_support: float
    flight: float
    com_cop_mean: float  # m, horizontal CoM-CoP distance
    com_cop_p95: float
    com_cop_max: float
    root_speed_mean: float  # m/s, pelvis linear speed
    root_speed_max: float
    # m/s, horizontal speed of a foot (ankle body) on the frames it is marked in contact, over both feet:
    # a planted foot is still, so this is the reference's foot skating (NaN: no contact frame)
    foot_skate_median: float
    foot_skate_p90: float


FEET = robot.END_EFFECTOR_BODIES[:2]  # left, right ankle: the order of ``Motion.contact``'s columns


def foot_skate(motion: Motion) -> np.ndarray:
    """Horizontal speed (m/s) of each foot on its contact frames, both feet concatenated.

    A physical robot cannot follow a reference whose planted feet slide: it either slides too (foot
    slip) or falls behind the reference root. Retargeted clips roll heel to toe during stance, so a
    few cm/s is normal (G1 Moves: ~0.03 m/s median); TWIST2's walks: ~0.2 m/s."""
    speeds = [
        np.linalg.norm(motion.body_lin_vel_w[motion.contact[:, k] > 0.5, robot.body_index(foot), :2], axis=1)
        for k, foot in enumerate(FEET)
    ]
    return np.concatenate(speeds)


def summarize(motion: Motion) -> MotionStats:
    """Statistics of ``motion`` (see ``MotionStats``)."""
    feet_down = motion.contact.sum(axis=1)
    skate = foot_skate(motion)
    com_cop = np.linalg.norm(motion.com_w[:, :2] - motion.cop_w[:, :2], axis=1)
    root_speed = np.linalg.norm(motion.body_lin_vel_w[:, robot.body_index(robot.ROOT_BODY)], axis=1)
    return MotionStats(
        name=motion.name,
        frames=motion.num_frames,
        duration=motion.duration,
        single_support=float(np.mean(feet_down == 1)),
        double_support=float(np.mean(feet_down == 2)),
        flight=float(np.mean(feet_down == 0)),
        com_cop_mean=float(com_cop.mean()),
        com_cop_p95=float(np.percentile(com_cop, 95)),
        com_cop_max=float(com_cop.max()),
        root_speed_mean=float(root_speed.mean()),
        root_speed_max=float(root_speed.max()),
        foot_skate_median=float(np.median(skate)) if skate.size else float("nan"),
        foot_skate_p90=float(np.percentile(skate, 90)) if skate.size else float("nan"),
    )


def format_stats(s: MotionStats, motion: Motion | None = None) -> str:
    """Human-readable multi-line report of ``s`` (plus provenance when ``motion`` is given)."""
    lines = [
        f"motion      {s.name}",
        f"duration    {s.duration:.2f} s, {s.frames} frames at 50 fps",
        f"contact     single {100 * s.single_support:.1f} %, double {100 * s.double_support:.1f} %, "
        f"flight {100 * s.flight:.1f} %",
        f"CoM-CoP xy  mean {s.com_cop_mean:.3f} m, p95 {s.com_cop_p95:.3f} m, max {s.com_cop_max:.3f} m",
        f"root speed  mean {s.root_speed_mean:.2f} m/s, max {s.root_speed_max:.2f} m/s",
        f"foot skate  median {s.foot_skate_median:.3f} m/s, p90 {s.foot_skate_p90:.3f} m/s "
        "(horizontal foot speed while in contact)",
    ]
    if motion is not None:
        lines += [f"source      {motion.source or '-'}", f"licence     {motion.licence or '-'}"]
        lines += [f"preprocess  {step}" for step in motion.preprocessing]
    return "\n".join(lines)


def format_table(stats: list[MotionStats]) -> str:
    """One row per clip and a last row of medians over the clips (a set: corpus, folder, bundled)."""
    head = ("| clip | s | single | double | flight | CoM-CoP mean (m) | root speed (m/s) | foot skate median "
            "(m/s) | p90 |")  # fmt: skip
    lines = [head, "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]

    def row(name: str, v: list[float]) -> str:
        return (f"| {name} | {v[0]:.1f} | {100 * v[1]:.0f} % | {100 * v[2]:.0f} % | {100 * v[3]:.0f} % | "
                f"{v[4]:.3f} | {v[5]:.2f} | {v[6]:.3f} | {v[7]:.3f} |")  # fmt: skip

    values = [
        [s.duration, s.single_support, s.double_support, s.flight, s.com_cop_mean, s.root_speed_mean,
         s.foot_skate_median, s.foot_skate_p90]
        for s in stats
    ]  # fmt: skip
    lines += [row(s.name, v) for s, v in zip(stats, values, strict=True)]
    lines.append(row(f"median of {len(stats)} clips", list(np.nanmedian(np.array(values), axis=0))))
    return "\n".join(lines)


def plot_motion(motion: Motion, path: str | Path) -> None:
    """Save joint trajectories, contact bands and the CoM/CoP ground track to an image file."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.arange(motion.num_frames) / motion.fps
    fig, (ax_joints, ax_contact, ax_track) = plt.subplots(
        3, 1, figsize=(10, 11), gridspec_kw={"height_ratios": [3, 1, 3]}
    )
    ax_joints.plot(t, motion.joint_pos, linewidth=0.7)
    ax_joints.set(title=f"{motion.name}: joint positions (29)", xlabel="time [s]", ylabel="rad")
    for i, (side, colour) in enumerate((("left", "tab:blue"), ("right", "tab:orange"))):
        ax_contact.fill_between(t, i, i + 0.8 * motion.contact[:, i], step="mid", color=colour, label=side)
    ax_contact.set(title="foot contact", xlabel="time [s]", yticks=[0.4, 1.4], yticklabels=["left", "right"])
    ax_track.plot(motion.com_w[:, 0], motion.com_w[:, 1], label="CoM (ground projection)")
    ax_track.plot(motion.cop_w[:, 0], motion.cop_w[:, 1], linewidth=0.7, label="CoP")
    ax_track.set(title="ground track", xlabel="x [m]", ylabel="y [m]", aspect="equal")
    ax_track.legend()
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
