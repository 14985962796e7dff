"""``python -m fast_warp.bench update --profile``: one profiled update, summed per operator (CPU here)."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from fast_warp.bench.__main__ import main
from fast_warp.bench.update import build_algorithm, profile_update
from fast_warp.training.config import train_preset


def test_profile_update_sums_the_operators_of_one_update():
    tc = replace(train_preset("cpu"), device="cpu")
    alg = build_algorithm(tc, 8, "cpu")
    p = profile_update(alg, torch.device("cpu"))
    names = [r.name for r in p.ops]
    assert p.wall_ms > 0 and 0 < p.busy_ms and p.kernels >= len(p.ops) > 10
    assert "aten::bmm" in names  # the experts' batched matmuls
    assert [r.ms for r in p.ops] == sorted((r.ms for r in p.ops), reverse=True)
    assert sum(r.share for r in p.ops) == pytest.approx(1.0)
    assert sum(r.ms for r in p.ops) == pytest.approx(p.busy_ms)


def test_the_update_benchmark_prints_each_rows_profile(capsys):
    main(["update", "--device", "cpu", "--preset", "cpu", "--num_worlds", "8", "--updates", "1",
          "--warmup", "0", "--variants", "sync-free-fused", "--profile", "--top", "3"])  # fmt: skip
    out = capsys.readouterr().out
    header = "| operator | calls | self ms | share |"
    assert "profile of one update, sync-free-fused:" in out and header in out
    table = out.split(header)[1].strip().splitlines()
    assert len(table) == 1 + 3  # the separator and --top rows


@pytest.mark.parametrize(
    "argv, message",
    [(["physics", "--profile"], "--profile: only for the update benchmark"),
     (["update", "--top", "5"], "--top: only for the profile benchmark and update --profile")],
)  # fmt: skip
def test_profile_flags_are_refused_where_they_would_not_act(argv, message, capsys):
    with pytest.raises(SystemExit):
        main(argv)
    assert message in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, message",
    [(["update", "--device", "cpu", "--variants", "graphed"],
      "graphed: cuda_graph_update needs a CUDA device"),
     (["update", "--device", "cuda", "--variants", "rsl-rl,graphed-bf16", "--torch_compile_mode", "default"],
      "graphed-bf16: cuda_graph_update excludes train.torch_compile_mode")],
)  # fmt: skip
def test_graphed_rows_named_where_they_cannot_run_are_refused(argv, message, capsys):
    with pytest.raises(SystemExit):
        main(argv)
    assert message in capsys.readouterr().err
