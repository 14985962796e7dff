"""Evaluation: FAST's metrics, failure protocols, our and released policies, reports (docs/evaluation.md);
sim2sim in plain CPU MuJoCo (sim2sim, conditions, gap: docs/deploy.md)."""

from fast_warp.eval.metrics import METRICS, FrameSample, MetricAccumulator, MotionSetResult, summarize
from fast_warp.eval.protocols import PROTOCOLS, describe, failure_bits, protocol_config

__all__ = [
    "METRICS", "PROTOCOLS", "FrameSample", "MetricAccumulator", "MotionSetResult",
    "describe", "failure_bits", "protocol_config", "summarize",
]  # fmt: skip
