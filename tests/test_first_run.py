"""A newcomer's first run: fast --help, no no-GPU warning on a CPU machine, a compile notice when the
Warp kernel cache is cold, and quiet model construction."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from fast_warp import first_run

HEAVY = ("torch", "rsl_rl", "mujoco_warp", "tensordict")  # warp itself (0.5 s): configs live beside kernels


def _python(code: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "FAST_WARP_WARP_VERBOSE"}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)


def _help_loads(module: str, call: str) -> subprocess.CompletedProcess:
    """Run ``call`` (a --help) after importing ``fast_warp.<module>``; stdout ends with the heavy modules
    that got imported."""
    out = _python(
        f"import sys\nfrom fast_warp import {module}\n"
        f"try:\n    {call}\nexcept SystemExit:\n    pass\n"
        f"print([m for m in {HEAVY!r} if m in sys.modules])"
    )
    return out


def test_train_help_imports_no_heavy_module():
    # --help used to import torch, rsl-rl, tensordict and mujoco-warp first (7 s idle, 36 s loaded)
    out = _help_loads("train", "train.parse(['--help'])")
    stdout = out.stdout
    assert out.returncode == 0, out.stderr
    assert "--env.sim.nconmax" in stdout and stdout.strip().endswith("[]"), stdout[-300:]


def test_adapt_help_imports_no_heavy_module():
    # --help used to import torch, rsl-rl, warp and the env first (7.5 s idle)
    out = _help_loads("adapt", "adapt.main(['--help'])")
    stdout = out.stdout
    assert out.returncode == 0, out.stderr
    assert "--residual_init" in stdout and stdout.strip().endswith("[]"), stdout[-300:]


def test_adapt_announces_compile_before_its_first_env(tmp_path, monkeypatch):
    from fast_warp import adapt

    calls = []
    monkeypatch.setattr(first_run, "announce_compile", lambda device: calls.append(device))

    def no_env(*a, **k):
        raise SystemExit("stop before the env")

    monkeypatch.setattr(adapt, "MotionSetEvaluator", no_env)
    with pytest.raises(SystemExit, match="stop before the env"):
        adapt.main(["--budget", "1", "--device", "cpu", "--out", str(tmp_path / "o")])
    assert calls == ["cpu"]


def test_sim_config_pointer_names_an_existing_bench():
    out = _python(
        "from fast_warp import train\ntry:\n    train.parse(['--help'])\nexcept SystemExit:\n    pass"
    )
    nconmax = " ".join(out.stdout.split("--env.sim.nconmax", 1)[1].split()[:30])
    assert "fast_warp.bench contacts" in nconmax and "--measure" not in out.stdout


@pytest.mark.skipif(
    sys.platform != "linux" or Path("/proc/driver/nvidia/version").exists(),
    reason="needs a machine without GPU",
)
def test_no_cuda_driver_warning_on_a_cpu_machine():
    plain = _python("import warp\nwarp.init()")
    assert first_run.NO_DRIVER_WARNING in plain.stderr  # what Warp prints by itself here
    ours = _python(
        "from fast_warp.first_run import init_warp\ninit_warp()\nimport warp\nprint(warp.is_cuda_available())"
    )
    assert ours.returncode == 0 and ours.stdout.strip() == "False"
    assert first_run.NO_DRIVER_WARNING not in ours.stderr + ours.stdout


def test_kernel_cache_cold_detection(tmp_path, monkeypatch):
    import warp as wp

    monkeypatch.setattr(wp.config, "kernel_cache_dir", str(tmp_path))
    assert first_run.kernel_cache_is_cold("cpu") and first_run.kernel_cache_is_cold("cuda:0")
    mod = tmp_path / "wp_mujoco_warp._src.solver_3c4bce4"
    mod.mkdir()
    (mod / "wp_mujoco_warp._src.solver_3c4bce4.cpp").write_text("")
    assert first_run.kernel_cache_is_cold("cpu")  # source only: not compiled yet
    (mod / "wp_mujoco_warp._src.solver_3c4bce4.cpu115a1a1f.o").write_bytes(b"")
    assert not first_run.kernel_cache_is_cold("cpu") and first_run.kernel_cache_is_cold("cuda:0")
    monkeypatch.setattr(wp.config, "kernel_cache_dir", str(tmp_path / "missing"))
    assert first_run.kernel_cache_is_cold("cpu")


@pytest.mark.parametrize("cold", [True, False])
def test_compile_notice_only_when_cold(cold, monkeypatch, capsys):
    monkeypatch.setattr(first_run, "kernel_cache_is_cold", lambda device: cold)
    first_run.announce_compile("cpu")
    out = capsys.readouterr().out
    assert ("compiling MuJoCo-Warp" in out and "first run only" in out) == cold


@pytest.mark.parametrize(
    "argv, wanted, unwanted",
    [
        (["fast_warp.eval"], "twist2, unitree_mimic", "('twist2'"),
        (["fast_warp.motions", "synth"], "OVERWRITES the bundled clips", "usage: fast_warp.motions"),
        (["fast_warp.train"], '"gaussian", "exp" or "paper"', "one of BALANCE_SHAPES"),
        (["fast_warp.teleop", "bench"], "frames to publish", "``"),
        (["fast_warp.training.checkpoint", "slim"], "slim checkpoint to write", "``"),
    ],
)
def test_help_text(argv, wanted, unwanted):
    out = subprocess.run([sys.executable, "-m", *argv, "--help"], capture_output=True, text=True, timeout=300)
    text = " ".join(out.stdout.split())  # argparse wraps lines
    assert out.returncode == 0 and wanted in text and unwanted not in text, text[:400]
