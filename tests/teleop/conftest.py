"""Shared fixtures: one small freshly initialised actor exported to ONNX, and free loopback ports."""

import socket

import pytest

from fast_warp.teleop.policy import OnnxPolicy, export_fresh_policy


@pytest.fixture(scope="session")
def small_policy(tmp_path_factory):
    """(torch actor, ONNX path, OnnxPolicy) of an untrained 4-expert MoE actor of ACTOR_LAYOUT width."""
    actor, path = export_fresh_policy(tmp_path_factory.mktemp("teleop") / "policy.onnx", small=True, seed=0)
    return actor, path, OnnxPolicy(path)


@pytest.fixture
def endpoint() -> str:
    """A free TCP port on 127.0.0.1 (other test sessions run concurrently on this host)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp://127.0.0.1:{s.getsockname()[1]}"
