"""SIGTERM / SIGINT during training: a checkpoint after the current iteration, then the signal's exit code."""

from __future__ import annotations

import os
import signal
from types import SimpleNamespace

import pytest

from fast_warp import train
from fast_warp.training.checkpoint import load_checkpoint
from fast_warp.training.progress import ProgressLogger, StopOnSignal


def test_the_first_signal_moves_the_deadline_and_a_second_one_stops_at_once():
    logger = SimpleNamespace(deadline=None, log_dir="logs")
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(SystemExit) as exit_info, StopOnSignal(logger) as stop:
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.signum == signal.SIGTERM and logger.deadline == 0.0  # training goes on to the save
        os.kill(os.getpid(), signal.SIGTERM)  # a second one: no waiting for the iteration
    assert exit_info.value.code == 128 + signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) is before  # handlers restored


def test_without_a_log_folder_the_handlers_are_left_alone():
    before = signal.getsignal(signal.SIGINT)
    with StopOnSignal(SimpleNamespace(deadline=None, log_dir=None)):
        assert signal.getsignal(signal.SIGINT) is before


@pytest.mark.slow
def test_sigterm_saves_the_iteration_and_exits_143(tmp_path, monkeypatch, capsys):
    log = ProgressLogger.log

    def log_then_signal(self, it, *args, **kwargs):
        log(self, it, *args, **kwargs)
        if it == 0:  # a scheduler's SIGTERM while the first iteration is being logged
            os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(ProgressLogger, "log", log_then_signal)
    argv = ["--env.num_worlds", "4", "--max_iterations", "50", "--out", str(tmp_path)]
    with pytest.raises(SystemExit) as exit_info:
        train.train(train.parse(argv))
    assert exit_info.value.code == 128 + signal.SIGTERM
    (run,) = tmp_path.iterdir()
    # rsl-rl's own save at iteration 0, and the stop's at the iteration the signal came in
    assert sorted(p.name for p in run.glob("model_*.pt")) == ["model_0.pt", "model_1.pt"]
    assert load_checkpoint(run / "model_1.pt")["iter"] == 1 and not (run / "policy.onnx").exists()
    assert f"stopped by SIGTERM: continue with --resume {run / 'model_1.pt'}" in capsys.readouterr().err
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
