"""Quaternion helpers of the external-policy observation builders (see ``fast_warp.npquat``)."""

from fast_warp.npquat import quat_conj, quat_mul, quat_to_matrix, quat_to_rotvec, roll_pitch, rotate_inv

__all__ = ["quat_conj", "quat_mul", "quat_to_rotvec", "quat_to_matrix", "rotate_inv", "roll_pitch"]
