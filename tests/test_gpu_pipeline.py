"""examples/gpu_pipeline.sh pretrain: a training run stopped by a signal still leaves its slim copy.

The stage's control flow is tested with a stand-in interpreter ($PYTHON) that writes a checkpoint and
exits with a chosen status, so no GPU or training is needed.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
STUB = """#!/usr/bin/env bash
# stand-in for python: `-m fast_warp.train ... --out RUNS --name NAME` writes a checkpoint and exits
# $TRAIN_STATUS; `-m fast_warp.training.checkpoint slim SRC DST` copies SRC to DST
if [ "$2" = fast_warp.train ]; then
  args="$*"
  while [ $# -gt 0 ]; do case $1 in --out) out=$2 ;; --name) name=$2 ;; esac; shift; done
  if [ -z "${NO_CKPT:-}" ]; then
    mkdir -p "$out/20260101_000000_$name" && echo weights > "$out/20260101_000000_$name/model_7.pt"
  fi
  echo "training log line: $args"
  exit "$TRAIN_STATUS"
fi
if [ "$2" = fast_warp.training.checkpoint ]; then cp "$4" "$5"; exit 0; fi
exit 9
"""


def run_pretrain(tmp_path: Path, status: int, **extra: str) -> tuple[subprocess.CompletedProcess, Path]:
    stub = tmp_path / "python"
    stub.write_text(STUB)
    stub.chmod(0o755)
    results = tmp_path / "results"
    env = {**os.environ, "PYTHON": str(stub), "TRAIN_STATUS": str(status), "MOTIONS": str(tmp_path),
           "RESULTS": str(results), "RUNS": str(tmp_path / "runs"), **extra}  # fmt: skip
    done = subprocess.run(["bash", str(REPO / "examples/gpu_pipeline.sh"), "pretrain"], env=env,
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    return done, results


@pytest.mark.parametrize("status", [0, 143, 130])
def test_a_finished_or_signalled_run_is_slimmed_and_its_status_kept(tmp_path, status):
    done, results = run_pretrain(tmp_path, status)
    assert done.returncode == status, done.stderr
    assert (results / "base_real.pt").read_text() == "weights\n"
    assert "training log line" in (results / "pretrain_base_real.log").read_text()


def test_pretrain_resumes_a_run_folder_with_a_same_second_suffix(tmp_path):
    """train.new_run_dir names a second run started in the same second <stamp>_<name>_2: still this name's."""
    earlier = tmp_path / "runs" / "20251231_235959_base_real_2"
    earlier.mkdir(parents=True)
    (earlier / "model_9.pt").write_text("older weights\n")
    done, results = run_pretrain(tmp_path, 0)
    assert done.returncode == 0, done.stderr
    assert f"--resume {earlier / 'model_9.pt'}" in (results / "pretrain_base_real.log").read_text()


def test_pretrain_resumes_only_its_own_name(tmp_path):
    """Another name that ends in this one (x_base_real), or this name with a suffix that is not a same-second
    counter (base_real_s1), is another run: not resumed, even when newer."""
    for other in ("20251231_235959_x_base_real", "20251231_235959_base_real_s1"):
        (tmp_path / "runs" / other).mkdir(parents=True)
        (tmp_path / "runs" / other / "model_9.pt").write_text("another run\n")
    done, results = run_pretrain(tmp_path, 0)
    assert done.returncode == 0, done.stderr
    assert "--resume" not in (results / "pretrain_base_real.log").read_text()
    assert (results / "base_real.pt").read_text() == "weights\n"


@pytest.mark.parametrize("status, rc", [(0, 1), (143, 143)])
def test_a_run_without_a_checkpoint_is_named_and_a_stopped_one_keeps_its_status(tmp_path, status, rc):
    done, results = run_pretrain(tmp_path, status, NO_CKPT="1")
    assert done.returncode == rc
    assert "pretrain: run base_real left no checkpoint" in done.stderr
    assert not (results / "base_real.pt").exists()


def test_a_failed_run_is_not_slimmed(tmp_path):
    done, results = run_pretrain(tmp_path, 1)
    assert done.returncode == 1
    assert not (results / "base_real.pt").exists()


ADAPT_STUB = """#!/usr/bin/env bash
# stand-in for python: `-m fast_warp.adapt ...` appends its arguments to $CALLS and writes --out's files
echo "$*" >> "$CALLS"
while [ $# -gt 0 ]; do case $1 in --out) out=$2 ;; esac; shift; done
mkdir -p "$out" && echo "{}" > "$out/results.json" && echo "table" > "$out/comparison.md"
echo png > "$out/pareto.png" && echo png > "$out/curves_target_eval.png"
"""


def test_adaptreal_deals_the_seeds_to_parallel_parts_and_merges_them(tmp_path):
    """ADAPT_PROCS=2 with seeds 0,1,2: one process with seeds 0,2 and one with seed 1, side by side, each
    in its own part folder, then one --merge of both parts into the target's folder."""
    stub, calls, runs = tmp_path / "python", tmp_path / "calls.txt", tmp_path / "runs"
    stub.write_text(ADAPT_STUB)
    stub.chmod(0o755)
    env = {**os.environ, "PYTHON": str(stub), "CALLS": str(calls), "MOTIONS": str(tmp_path),
           "RESULTS": str(tmp_path / "results"), "RUNS": str(runs), "ADAPT_TARGETS": "g1moves_m",
           "ADAPT_SEEDS": "0,1,2", "ADAPT_PROCS": "2", "ADAPT_ARGS": "--max_minutes 8"}  # fmt: skip
    for _ in range(2):  # the second call: the target's folder (merged by the first) is a part too
        done = subprocess.run(["bash", str(REPO / "examples/gpu_pipeline.sh"), "adaptreal"], env=env,
                              capture_output=True, text=True, timeout=60)  # fmt: skip
        assert done.returncode == 0, done.stderr
    lines = calls.read_text().splitlines()[:3]
    dest = runs / "adapt_g1moves_m"
    parts = sorted(line for line in lines if "--merge" not in line)
    assert len(parts) == 2 and all("--max_minutes 8" in p and "--resume true" in p for p in parts)
    assert f"--seeds 0,2 --out {dest}.p0" in parts[0] and f"--seeds 1 --out {dest}.p1" in parts[1]
    assert lines[-1] == f"-m fast_warp.adapt --merge {dest}.p0,{dest}.p1 --out {dest}"
    assert (tmp_path / "results" / "adapt_g1moves_m.md").read_text() == "table\n"
    again = calls.read_text().splitlines()[3:]
    assert again[-1] == f"-m fast_warp.adapt --merge {dest},{dest}.p0,{dest}.p1 --out {dest}"


def test_adaptreal_sweeps_into_their_own_folder(tmp_path):
    """ADAPT_SWEEP=kl=... (the alias of kl_coef): every part gets --sweep, and the parts merge into
    adapt_<target>_sweep_kl_coef, not into the comparison's folder; its table, Pareto plot and curves are
    copied under that name."""
    stub, calls, runs = tmp_path / "python", tmp_path / "calls.txt", tmp_path / "runs"
    stub.write_text(ADAPT_STUB)
    stub.chmod(0o755)
    env = {**os.environ, "PYTHON": str(stub), "CALLS": str(calls), "MOTIONS": str(tmp_path),
           "RESULTS": str(tmp_path / "results"), "RUNS": str(runs), "ADAPT_TARGETS": "g1moves_m",
           "ADAPT_SEEDS": "0,1", "ADAPT_PROCS": "2", "ADAPT_VARIANTS": "fast",
           "ADAPT_SWEEP": "kl=0.1,1"}  # fmt: skip
    done = subprocess.run(["bash", str(REPO / "examples/gpu_pipeline.sh"), "adaptreal"], env=env,
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert done.returncode == 0, done.stderr
    lines = calls.read_text().splitlines()
    dest = runs / "adapt_g1moves_m_sweep_kl_coef"
    assert all("--sweep kl=0.1,1" in line and "--variant fast" in line for line in lines[:2])
    assert lines[-1] == f"-m fast_warp.adapt --merge {dest}.p0,{dest}.p1 --out {dest}"  # alias: one folder
    results = tmp_path / "results"
    assert (results / "adapt_g1moves_m_sweep_kl_coef.md").read_text() == "table\n"
    assert (results / "adapt_g1moves_m_sweep_kl_coef_pareto.png").is_file()
    assert (results / "curves_g1moves_m_sweep_kl_coef.png").is_file()
    assert not (runs / "adapt_g1moves_m").exists()


@pytest.mark.parametrize("tag, ok", [("paper", True), ("a/b", False)])
def test_adaptreal_keeps_a_tagged_comparison_apart(tmp_path, tag, ok):
    """ADAPT_TAG=paper: adapt_<target>_paper for the run, its results and curves; a tag that is no folder-name
    part is refused before anything runs."""
    stub, calls, runs = tmp_path / "python", tmp_path / "calls.txt", tmp_path / "runs"
    stub.write_text(ADAPT_STUB)
    stub.chmod(0o755)
    env = {**os.environ, "PYTHON": str(stub), "CALLS": str(calls), "MOTIONS": str(tmp_path),
           "RESULTS": str(tmp_path / "results"), "RUNS": str(runs), "ADAPT_TARGETS": "asap_video",
           "ADAPT_VARIANTS": "fast", "ADAPT_TAG": tag}  # fmt: skip
    done = subprocess.run(["bash", str(REPO / "examples/gpu_pipeline.sh"), "adaptreal"], env=env,
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    if not ok:
        assert done.returncode == 2 and "ADAPT_TAG 'a/b'" in done.stderr and not calls.exists()
        return
    assert done.returncode == 0, done.stderr
    assert f"--out {runs / 'adapt_asap_video_paper'}" in calls.read_text()
    assert (tmp_path / "results" / "adapt_asap_video_paper.md").read_text() == "table\n"
    assert (tmp_path / "results" / "curves_asap_video_paper.png").is_file()
    assert not (runs / "adapt_asap_video").exists()


def test_e2e_runs_each_world_count_with_and_without_the_sync_free_rollout(tmp_path):
    """E2E_WORLDS="512 1024": four short gpu-preset runs, the sync-free one first at each count, on the
    real train split when MOTIONS is set; their logs go to one file."""
    stub, calls = tmp_path / "python", tmp_path / "calls.txt"
    stub.write_text(
        '#!/usr/bin/env bash\necho "$*" >> "$CALLS"\n[ "$1" = -c ] && exit 1  # no pytest here\n'
        'echo "summary of $*"\n'
    )
    stub.chmod(0o755)
    env = {**os.environ, "PYTHON": str(stub), "CALLS": str(calls), "MOTIONS": str(tmp_path / "m"),
           "RESULTS": str(tmp_path / "results"), "RUNS": str(tmp_path / "runs"),
           "E2E_WORLDS": "512 1024"}  # fmt: skip
    done = subprocess.run(["bash", str(REPO / "examples/gpu_pipeline.sh"), "e2e"], env=env,
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert done.returncode == 0, done.stderr
    calls_made = calls.read_text().splitlines()
    assert calls_made[-1] == "-c import pytest"  # last, on cached kernels; the stand-in has no pytest
    lines = [line for line in calls_made if line.startswith("-m fast_warp.train")]
    want = [(w, s) for w in (512, 1024) for s in ("true", "false")]
    assert len(lines) == 4 and len(calls_made) == 5
    for line, (worlds, sync_free) in zip(lines, want, strict=True):
        assert line.startswith("-m fast_warp.train --preset gpu") and "--max_iterations 25" in line
        assert f"--env.num_worlds {worlds} " in line and f"--train.sync_free_collection {sync_free} " in line
        assert f"--env.motions corpus:g1moves_train --env.motion_root {tmp_path / 'm'}" in line
    log = (tmp_path / "results" / "e2e.log").read_text()
    assert log.count("summary of") == 4 and "== 1024 worlds, train.sync_free_collection false" in log


def test_e2e_pairs_any_train_flag_with_extra_arguments_and_refuses_a_bad_flag(tmp_path):
    """E2E_FLAG=train.cuda_graph_update E2E_ARGS="--train.bf16 true": the pair toggles that flag, both
    runs get the extra arguments; a flag that is not a train field is refused before any run."""
    stub, calls = tmp_path / "python", tmp_path / "calls.txt"
    stub.write_text('#!/usr/bin/env bash\necho "$*" >> "$CALLS"\n[ "$1" = -c ] && exit 1\necho "summary"\n')
    stub.chmod(0o755)
    env = {**os.environ, "PYTHON": str(stub), "CALLS": str(calls), "RESULTS": str(tmp_path / "results"),
           "RUNS": str(tmp_path / "runs"), "E2E_WORLDS": "4096", "E2E_FLAG": "train.cuda_graph_update",
           "E2E_ARGS": "--train.bf16 true"}  # fmt: skip
    script = str(REPO / "examples/gpu_pipeline.sh")
    done = subprocess.run(["bash", script, "e2e"], env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    lines = [c for c in calls.read_text().splitlines() if c.startswith("-m fast_warp.train")]
    assert len(lines) == 2
    for line, value in zip(lines, ("true", "false"), strict=True):
        assert f"--train.cuda_graph_update {value} --train.bf16 true --out" in line
        assert f"--name e2e_4096_cuda_graph_update_{value}" in line
    log = (tmp_path / "results" / "e2e.log").read_text()
    assert "== 4096 worlds, train.cuda_graph_update false, --train.bf16 true" in log
    calls.unlink()
    bad = subprocess.run(["bash", script, "e2e"], env={**env, "E2E_FLAG": "bf16"}, capture_output=True,
                         text=True, timeout=60)  # fmt: skip
    assert bad.returncode == 2 and "E2E_FLAG 'bf16' is not a train.<bool field>" in bad.stderr
    assert not calls.exists()


ABLATION_STUB = """#!/usr/bin/env bash
# stand-in for python: `-m fast_warp.train` appends its arguments to $CALLS and writes model_$STUB_IT.pt;
# `-m fast_warp.training.checkpoint slim SRC DST` copies SRC to DST
if [ "$2" = fast_warp.train ]; then
  echo "$*" >> "$CALLS"
  while [ $# -gt 0 ]; do case $1 in --out) out=$2 ;; --name) name=$2 ;; esac; shift; done
  mkdir -p "$out/20260101_000000_$name" && echo "$name" > "$out/20260101_000000_$name/model_$STUB_IT.pt"
  echo "training log line"
  exit "${STUB_STATUS:-0}"
fi
if [ "$2" = fast_warp.training.checkpoint ]; then cp "$4" "$5"; exit 0; fi
exit 9
"""


def run_ablation(tmp_path: Path, **extra: str) -> tuple[subprocess.CompletedProcess, list[str]]:
    stub = tmp_path / "python"
    stub.write_text(ABLATION_STUB)
    stub.chmod(0o755)
    calls = tmp_path / "calls.txt"
    calls.unlink(missing_ok=True)
    env = {**os.environ, "PYTHON": str(stub), "CALLS": str(calls), "MOTIONS": str(tmp_path), "STUB_IT": "9",
           "RESULTS": str(tmp_path / "results"), "RUNS": str(tmp_path / "runs"), **extra}  # fmt: skip
    done = subprocess.run(["bash", str(REPO / "examples/gpu_pipeline.sh"), "ablation"], env=env,
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    return done, calls.read_text().splitlines() if calls.exists() else []


def test_ablation_runs_every_arm_and_seed_with_its_flags_and_returns_their_checkpoints(tmp_path):
    done, calls = run_ablation(tmp_path, ABL_ARMS="com,nocom,exp_shape", ABL_SEEDS="0,1")
    assert done.returncode == 0, done.stderr
    by_name = {c.split("--name ")[1].split()[0]: c for c in calls}
    assert sorted(by_name) == sorted(f"abl_{a}_s{s}" for a in ("com", "nocom", "exp_shape") for s in (0, 1))
    assert "--env.com_aware false" in by_name["abl_nocom_s1"]
    assert "--env.rewards.balance_shape exp" in by_name["abl_exp_shape_s0"]
    assert "com_aware" not in by_name["abl_com_s0"] and "balance_shape" not in by_name["abl_com_s0"]
    assert "--env.seed 1 --train.seed 2" in by_name["abl_com_s1"]
    done, calls = run_ablation(tmp_path, ABL_ARMS="bf16_compiled,bf16_graphed", ABL_SEEDS="3")
    assert done.returncode == 0 and len(calls) == 2, done.stderr
    by_name = {c.split("--name ")[1].split()[0]: c for c in calls}  # side by side: any order
    compiled, graphed = by_name["abl_bf16_compiled_s3"], by_name["abl_bf16_graphed_s3"]
    assert "--train.bf16 true --train.torch_compile_mode default --env.seed 3 --train.seed 4" in compiled
    assert "--train.bf16 true --train.cuda_graph_update true --env.seed 3 --train.seed 4" in graphed
    assert all("--resume" not in c and "--init_from" not in c for c in calls)  # from scratch
    results = tmp_path / "results"
    assert (results / "abl_nocom_s1.pt").read_text() == "abl_nocom_s1\n"
    assert (results / "ablation_logs.tar.xz").exists()
    assert not [p for p in results.iterdir() if p.is_dir()]  # only the files to copy off the machine


def test_ablation_resumes_each_run_up_to_the_same_iteration(tmp_path):
    run_ablation(tmp_path, ABL_ARMS="com", ABL_SEEDS="0")  # a first call: model_9.pt, 10 iterations done
    done, calls = run_ablation(tmp_path, ABL_ARMS="com", ABL_SEEDS="0", ABL_ITERS="25")
    assert done.returncode == 0, done.stderr
    assert len(calls) == 1 and "--max_iterations 15" in calls[0]
    assert "--resume " in calls[0] and "_abl_com_s0/model_9.pt" in calls[0]
    done, calls = run_ablation(tmp_path, ABL_ARMS="com", ABL_SEEDS="0", ABL_ITERS="10")
    assert calls == [] and "has its 10 iterations" in done.stdout


@pytest.mark.parametrize(
    "extra, message",
    [({"ABL_ARMS": "com,nocomm"}, "unknown arm 'nocomm'"), ({"ABL_SEEDS": "0,a"}, "seed 'a' is not"),
     ({"ABL_SEEDS": "08"}, "seed '08' is not"), ({"ABL_ITERS": "4e2"}, "ABL_ITERS '4e2' is not"),
     ({"ABL_ARMS": "com,nocom,com"}, "arm 'com' given twice"), ({"ABL_SEEDS": "1,1"}, "seed '1' given twice"),
     ({"MOTIONS": ""}, "ablation: set MOTIONS")],
)  # fmt: skip
def test_ablation_refuses_a_bad_arm_seed_or_budget_before_starting_any_run(tmp_path, extra, message):
    done, calls = run_ablation(tmp_path, **extra)
    assert done.returncode == 2 and message in done.stderr
    assert calls == [] and not list((tmp_path / "runs").glob("*_abl_*"))  # none started, not even com's


@pytest.mark.parametrize("status, rc", [(143, 0), (1, 1)])
def test_ablation_fails_when_a_run_fails_but_not_when_one_was_stopped(tmp_path, status, rc):
    done, calls = run_ablation(tmp_path, ABL_ARMS="com", ABL_SEEDS="0", STUB_STATUS=str(status))
    assert done.returncode == rc and len(calls) == 1, done.stdout + done.stderr
    assert ("failed with status 1" in done.stdout) == (rc == 1)
    assert (tmp_path / "results" / "abl_com_s0.pt").exists() == (rc == 0)  # a stopped run is still slimmed
