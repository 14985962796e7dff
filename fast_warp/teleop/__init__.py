"""Teleoperation: stream retargeted reference frames over ZeroMQ and track them live with the ONNX policy.

schema (wire format) · source (FrameSource) · publisher (``serve``) · states (fault state machine) ·
reference (streamed frames → reference) · observation (ACTOR_LAYOUT in NumPy) · world (CPU MuJoCo
G1) · policy (onnxruntime) · tracker (``track``) · bench (``bench``). See docs/teleop.md.
"""

from fast_warp.teleop.schema import SCHEMA_VERSION, Frame, SchemaError, decode, encode

__all__ = ["SCHEMA_VERSION", "Frame", "SchemaError", "decode", "encode"]
