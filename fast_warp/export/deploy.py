"""An ONNX export's deploy.yaml in the format of Unitree's/mjlab's deploy stack
(``python -m fast_warp.export deploy policy.onnx --out deploy.yaml``).

The keys are those of mjlab's exported ``deploy.yaml`` (read by ``fast_warp.eval.external.load_deploy_yaml``
and Unitree's deploy code): ``joint_ids_map`` (identity: the policy's joints are in MuJoCo/SDK order,
``joint_names``), ``step_dt`` (0.02 s, 50 Hz), ``stiffness``/``damping`` (N·m/rad, N·m·s/rad),
``default_joint_pos``, ``actions.JointPositionAction`` (q* = offset + scale·a, offset = default pose,
no clip) and ``observations``: the actor layout in order, each term with ``scale`` (1.0 per column) and
``history_length`` 1. Terms that mjlab also has carry mjlab's name (``DEPLOY_NAMES``: same definition);
the others keep ours, and a deploy stack must build them as docs/observations.md defines them.
"""

from __future__ import annotations

import json
from pathlib import Path

from fast_warp import robot
from fast_warp.atomic import atomic_write_text

STEP_DT = 0.02
# Our term -> mjlab's name for the same quantity (or a name of ours where mjlab has a near-namesake
# that differs). The reference joint positions and velocities are
# consecutive in our layout and form mjlab's motion_command (reference q, then q̇).
DEPLOY_NAMES = {
    # not mjlab's base_lin_vel, which is the velocity of the IMU site, 9.5 cm from the pelvis origin
    "base_lin_vel": "pelvis_lin_vel_b",
    "base_ang_vel": "base_ang_vel",
    "anchor_pos": "motion_anchor_pos_b",
    "anchor_ori": "motion_anchor_ori_b",
    "projected_gravity": "projected_gravity",
    "joint_pos": "joint_pos_rel",
    "joint_vel": "joint_vel_rel",
    "last_action": "last_action",
}
MOTION_COMMAND = ("ref_joint_pos", "ref_joint_vel")
REFERENCE_TERMS = {"anchor_pos", "anchor_ori", "keypoint_diff", *MOTION_COMMAND}
REFERENCE_TERMS |= {"ref_root_lin_vel", "ref_root_ang_vel", "ref_com", "ref_cop"}


def deploy_terms(layout: list[tuple[str, int]]) -> list[tuple[str, int, tuple[str, ...]]]:
    """(deploy name, size, our terms) per deploy observation, in order."""
    out, i = [], 0
    while i < len(layout):
        name, size = layout[i]
        if tuple(n for n, _ in layout[i : i + 2]) == MOTION_COMMAND:
            out.append(("motion_command", size + layout[i + 1][1], MOTION_COMMAND))
            i += 2
            continue
        out.append((DEPLOY_NAMES.get(name, name), size, (name,)))
        i += 1
    return out


def _flow(values, per_line: int = 15) -> str:
    """A YAML flow list of exact floats (repr), wrapped like mjlab's files."""
    items = [repr(float(v)) for v in values]
    lines = [", ".join(items[k : k + per_line]) for k in range(0, len(items), per_line)]
    return "[" + ",\n    ".join(lines) + "]"


def deploy_yaml_text(meta: dict[str, str]) -> str:
    """deploy.yaml text from an ONNX export's metadata (training/onnx_export.py)."""
    need = ("joint_names", "stiffness", "damping", "default_joint_pos", "action_scale", "observation_layout")
    missing = [k for k in need if k not in meta]
    if missing:
        raise ValueError(f"ONNX metadata lacks {missing} (export with python -m fast_warp.export onnx)")
    names = meta["joint_names"].split(",")
    if tuple(names) != robot.JOINT_NAMES:
        raise ValueError("ONNX metadata joint_names differ from fast_warp.robot.JOINT_NAMES")
    floats = {k: [float(x) for x in meta[k].split(",")] for k in need[1:5]}
    for k, v in floats.items():
        if len(v) != robot.NUM_JOINTS:
            raise ValueError(f"ONNX metadata {k!r} has {len(v)} values, expected {robot.NUM_JOINTS}")
    layout = [(t["name"], int(t["size"])) for t in json.loads(meta["observation_layout"])["terms"]]
    lines = [
        f"# fast_warp policy (actor_obs: {meta.get('actor_obs', 'unknown')}, {meta.get('obs_dim', '?')}-d)",
        f"joint_ids_map: [{', '.join(str(j) for j in range(robot.NUM_JOINTS))}]",
        f"joint_names: [{', '.join(names)}]",
        f"step_dt: {STEP_DT}",
        f"stiffness: {_flow(floats['stiffness'])}",
        f"damping: {_flow(floats['damping'])}",
        f"default_joint_pos: {_flow(floats['default_joint_pos'])}",
        "commands: {}",
        "actions:",
        "  JointPositionAction:",
        "    clip: null",
        "    joint_names: [.*]",
        f"    scale: {_flow(floats['action_scale'])}",
        f"    offset: {_flow(floats['default_joint_pos'])}",
        "    joint_ids: null",
        "observations:",
    ]
    for name, size, ours in deploy_terms(layout):
        params = "{command_name: motion}" if ours[0] in REFERENCE_TERMS else "{}"
        lines += [f"  {name}:", f"    params: {params}", "    clip: null",
                  f"    scale: {_flow([1.0] * size)}", "    history_length: 1"]  # fmt: skip
    return "\n".join(lines) + "\n"


def write_deploy_yaml(onnx_path: str | Path, out: str | Path) -> Path:
    """Write the deploy.yaml of an ONNX export of ours."""
    from fast_warp.training.onnx_export import read_metadata

    onnx_path = Path(onnx_path)
    if not onnx_path.is_file():
        raise FileNotFoundError(f"{onnx_path}: no such ONNX file")
    out = Path(out)
    atomic_write_text(out, deploy_yaml_text(read_metadata(onnx_path)))
    return out


def observation_terms(path: str | Path) -> list[tuple[str, int]]:
    """(name, size) of a deploy.yaml's observations, in order (size = length of its scale list)."""
    import yaml

    obs = yaml.safe_load(Path(path).read_text()).get("observations") or {}
    return [(name, len(term["scale"])) for name, term in obs.items()]
