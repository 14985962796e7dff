"""``python -m fast_warp.teleop serve`` as a real process, and ``track`` through its CLI entry point."""

import json
import subprocess
import sys
import threading
import time

import pytest

from fast_warp.teleop.__main__ import main
from fast_warp.teleop.publisher import FaultConfig, Publisher, PublisherConfig
from fast_warp.teleop.source import MotionSource
from fast_warp.teleop.tracker import Tracker, TrackerConfig


def test_serve_process_streams_to_a_tracker(small_policy, endpoint):
    cmd = [sys.executable, "-m", "fast_warp.teleop", "serve", "--endpoint", endpoint, "--frames", "60",
           "--wait-subscriber", "60", "--drop", "0.1", "--garbage", "0.1", "--seed", "3"]  # fmt: skip
    stop = threading.Event()
    with Tracker(small_policy[2], TrackerConfig(endpoint=endpoint, status_interval_s=0)) as tracker:
        loop = threading.Thread(target=tracker.run, args=(stop,))
        loop.start()
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
            time.sleep(0.2)
        finally:
            stop.set()
            loop.join(timeout=5)
    assert proc.returncode == 0, proc.stderr
    sent = json.loads(proc.stdout.strip().splitlines()[-1])
    s = tracker.stats
    assert sent["produced"] == 60 and sent["dropped"] > 0
    assert s.gaps == sent["dropped"] and s.received == 60 - sent["dropped"]
    assert sum(s.malformed.values()) == sum(sent["garbage"].values())


def test_track_cli(small_policy, endpoint, tmp_path):
    cfg = PublisherConfig(endpoint=endpoint, max_frames=50, wait_subscriber_s=10.0, faults=FaultConfig())
    pub = Publisher(MotionSource.from_spec("squat"), cfg)
    thread = threading.Thread(target=pub.run)
    thread.start()
    out = tmp_path / "stats.json"
    try:
        args = ["track", "--policy", str(small_policy[1]), "--endpoint", endpoint, "--duration", "2.5",
                "--json", str(out), "--quiet"]  # fmt: skip
        assert main(args) == 0
    finally:
        thread.join(timeout=10)
        pub.close()
    stats = json.loads(out.read_text())
    assert stats["received"] == 50 and stats["streams"] == 1 and stats["ticks"] > 100
    assert stats["state_ticks"]["TRACKING"] > 0 and stats["rx_to_action_ms"]["n"] == 50


@pytest.mark.parametrize("command", ["serve", "track", "bench"])
def test_help(command, capsys):
    with pytest.raises(SystemExit) as e:
        main([command, "--help"])
    assert e.value.code == 0 and "--endpoint" in capsys.readouterr().out
