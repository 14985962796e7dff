#!/usr/bin/env bash
# The whole FAST story on one GPU, in stages of about 10 minutes each on an H100 (run them one at a time,
# or all in a row):
#
#   examples/gpu_pipeline.sh bench   # physics / env / task-kernel / Newton throughput tables
#   examples/gpu_pipeline.sh e2e     # end-to-end PPO steps/s: the rollout with and without per-step reads
#   examples/gpu_pipeline.sh train   # pretrain the gpu preset on the bundled stable motions
#   examples/gpu_pipeline.sh adapt   # all seven adaptation variants on the low-quality set (+ video)
#   ADAPT_VARIANTS=fast,residual,parseval examples/gpu_pipeline.sh adapt           # first part
#   ADAPT_VARIANTS=kl,finetune,scratch ADAPT_FROM=prev_out examples/gpu_pipeline.sh adapt  # resumes
#   (ADAPT_RESUME=1 instead of ADAPT_FROM resumes $RUNS/adapt_all in place, where the first part ran)
#   examples/gpu_pipeline.sh export  # FAST's rollouts (both sets) to USD; needs usd-core
#   MOTIONS=~/motions examples/gpu_pipeline.sh pretrain  # the general base on the real corpus (resumable)
#   MOTIONS=~/motions examples/gpu_pipeline.sh ablation  # Table 2 / balance-shape arms, side by side
#   MOTIONS=~/motions examples/gpu_pipeline.sh evalreal  # that base on the train split and three OOD sets
#   MOTIONS=~/motions examples/gpu_pipeline.sh adaptreal # adaptation from it to ASAP's videos and performer M
#   examples/gpu_pipeline.sh all     # the four in a row
#
# Results go to $RESULTS (default ./gpu_results): small files (logs, tables, slim checkpoints, plots),
# at most 8 per stage (10 for adapt with ADAPT_VIDEO), easy to copy off the GPU host. Full runs live in
# $RUNS (default ~/fast_warp_runs) between stages.
set -euo pipefail
RESULTS=${RESULTS:-gpu_results}
RUNS=${RUNS:-$HOME/fast_warp_runs}
TRAIN_MIN=${TRAIN_MIN:-6}          # pretraining wall-clock budget (minutes)
ADAPT_ITERS=${ADAPT_ITERS:-50}     # PPO iterations per adaptation variant (the same for all)
ADAPT_VARIANTS=${ADAPT_VARIANTS:-all}  # all, or a comma list (split the seven over several runs)
# the interpreter: python3 first (do not make a `python` symlink to it in another folder: Python finds
# its virtual environment beside the path it was started as)
PYTHON=${PYTHON:-$(command -v python3 || command -v python)}
mkdir -p "$RESULTS" "$RUNS"
export PYTHONUNBUFFERED=1 GIT_PYTHON_REFRESH=quiet

# A run's folders in $RUNS: <stamp>_<name>, or <stamp>_<name>_2 ... _9 when runs of that name started in
# the same second (fast_warp.train's new_run_dir); the stamp is %Y%m%d_%H%M%S, so no other name matches.
STAMP='[0-9][0-9][0-9][0-9][0-9][0-9][0-9][0-9]_[0-9][0-9][0-9][0-9][0-9][0-9]'
newest_checkpoint() {  # the newest model_*.pt of run name $1 ("" if there is none)
  ls -t "$RUNS"/${STAMP}_"$1"{,_[0-9]}/model_*.pt 2>/dev/null | head -1 || true
}

bench() {
  run() { "$@" || echo "FAILED ($?): $*"; }
  {
    run "$PYTHON" -m fast_warp.bench physics --num_worlds 4096,8192 --steps 200 \
      --collisions full,floor,corpus --iterations 5,3 --ls_iterations 10 --substeps 2 --pose random
    run "$PYTHON" -m fast_warp.bench env --num_worlds 4096,8192 --steps 200  # fast_reset and the old path
    run "$PYTHON" -m fast_warp.bench task --num_worlds 4096,8192 --steps 100
    run "$PYTHON" -m fast_warp.bench profile --num_worlds 4096 --steps 20  # GPU ms per kernel of a step
    run "$PYTHON" -m fast_warp.bench update --num_worlds 4096 --updates 20 --profile --top 30  # + where it goes
    run "$PYTHON" -m fast_warp.bench newton --num_worlds 4096 --steps 200
    # smoke test of the training stack on this device (2 iterations), before the long run
    run "$PYTHON" -m fast_warp.train --preset gpu --env.num_worlds 512 --max_iterations 2 --out "$RUNS/smoke" \
      --export_onnx false
  } 2>&1 | tr '\r' '\n' | grep -v "^train: " | tee "$RESULTS/bench.log"
}

e2e() {
  # End-to-end PPO throughput (the gpu preset, 25 iterations per run, from scratch): a same-run pair at each
  # world count, E2E_FLAG (default train.sync_free_collection: the sync-free rollout against rsl-rl's
  # per-step NaN check and episode bookkeeping) true, then false; E2E_ARGS are given to both runs, e.g.
  # E2E_FLAG=train.cuda_graph_update E2E_ARGS="--train.bf16 true". The training summary of each run gives
  # collection + update per iteration (medians after the first).
  local worlds flag=${E2E_FLAG:-train.sync_free_collection}
  if ! [[ $flag =~ ^train\.[a-z_]+$ ]]; then echo "e2e: E2E_FLAG '$flag' is not a train.<bool field>" >&2; return 2; fi
  {
  for worlds in ${E2E_WORLDS:-4096 8192}; do
    for value in true false; do
      echo "== $worlds worlds, $flag $value${E2E_ARGS:+, $E2E_ARGS}"
      "$PYTHON" -m fast_warp.train --preset gpu --env.num_worlds "$worlds" --max_iterations 25 \
        --"$flag" "$value" ${E2E_ARGS:-} --out "$RUNS/e2e" --name "e2e_${worlds}_${flag#train.}_$value" \
        --export_onnx false ${MOTIONS:+--env.motions corpus:g1moves_train --env.motion_root "$MOTIONS"}
    done
  done
  # then, that a rollout makes no CUDA sync before its last step (where pytest is installed); last, so
  # that the runs above have compiled and cached the kernels it needs (on a fresh machine that takes
  # minutes)
  if "$PYTHON" -c "import pytest" 2>/dev/null; then
    "$PYTHON" -m pytest -q -p no:cacheprovider tests/training/test_sync_free_collection.py -k cuda_sync \
      || echo "FAILED: the sync check above"
  fi
  } 2>&1 | tr '\r' '\n' | grep -v "^train: " | tee "$RESULTS/e2e.log"
}

train() {
  "$PYTHON" -m fast_warp.train --preset gpu --max_minutes "$TRAIN_MIN" --out "$RUNS" --name gpu_base \
    2>&1 | tr '\r' '\n' | grep -v "^train: " | tee "$RESULTS/train.log"
  ckpt=$(newest_checkpoint gpu_base)
  if [ -z "$ckpt" ]; then echo "train: the run left no checkpoint in $RUNS" >&2; return 1; fi
  run=$(dirname "$ckpt")
  "$PYTHON" -m fast_warp.training.checkpoint slim "$ckpt" "$RESULTS/base_gpu.pt"
  cp "$run"/events.out.tfevents.* "$RESULTS/train.tfevents"
  echo "$ckpt" > "$RUNS/base_checkpoint"
}

adapt() {
  # base: this machine's pretraining run if there is one, else the bundled base policy. Results made
  # while λ_k = 0.1 was the default (2026-12-25) resume only with ADAPT_ARGS="--coefficients retain".
  base=$(cat "$RUNS/base_checkpoint" 2>/dev/null || echo fast_warp/data/checkpoints/base.pt)
  dir="$RUNS/adapt_all"
  resume=false
  if [ -n "${ADAPT_FROM:-}" ]; then  # an earlier adapt's $RESULTS: resume its variants (results + curves)
    rm -rf "$dir"; mkdir -p "$dir"
    cp "$ADAPT_FROM/adapt.json" "$dir/results.json"
    if [ -f "$ADAPT_FROM/events.tar" ]; then tar xf "$ADAPT_FROM/events.tar" -C "$dir"; fi
    resume=true
  elif [ -n "${ADAPT_RESUME:-}" ]; then  # an earlier adapt on this machine: resume it in place
    resume=true
  else
    rm -rf "$dir"  # a fresh comparison: no stale rows from another base or another commit
  fi
  "$PYTHON" -m fast_warp.adapt --preset gpu --base "$base" --variant "$ADAPT_VARIANTS" --budget "$ADAPT_ITERS" \
    --resume "$resume" --out "$dir" ${ADAPT_ARGS:-} 2>&1 | tr '\r' '\n' | grep -v "^train: " | tee "$RESULTS/adapt.log"
  cp "$dir/comparison.md" "$RESULTS/adapt.md"
  cp "$dir/results.json" "$RESULTS/adapt.json"
  cp "$dir/radar.png" "$dir/curves_success.png" "$dir/pareto.png" "$RESULTS/" 2>/dev/null || true
  # every variant's training curves (tfevents), in one file: to resume from, or to plot elsewhere
  out_abs=$(cd "$RESULTS" && pwd)
  events=$(cd "$dir" && ls -d */events.out.tfevents.* 2>/dev/null || true)
  if [ -n "$events" ]; then (cd "$dir" && tar cf "$out_abs/events.tar" $events); fi
  if [ -f "$dir/fast_s0/adapted.pt" ]; then  # the FAST policy, fp16, for evaluation/export elsewhere
    "$PYTHON" -m fast_warp.training.checkpoint slim "$dir/fast_s0/adapted.pt" "$RESULTS/fast_adapted.pt"
  fi
  if [ -n "${ADAPT_VIDEO:-}" ] && [ -f "$dir/fast_s0/adapted.pt" ]; then
    "$PYTHON" -m fast_warp.eval --policy "$dir/fast_s0/adapted.pt" --name fast --motions bundled:lowq \
      --protocol train --out "$RUNS/eval_fast" --video "$RESULTS/fast_lowq.gif" > "$RESULTS/eval.log" 2>&1 \
      || echo "eval/video failed" >> "$RESULTS/eval.log"
  fi
}

pretrain() {
  # The general base: the gpu preset on $CORPUS for $TRAIN_MIN minutes. Continues exactly (weights, Adam,
  # normaliser, sampler statistics, iteration, LR) from this machine's last pretraining checkpoint; else
  # warm-starts from $PRETRAIN_FROM (a slim checkpoint: fresh Adam); else starts from scratch. Returns the
  # newest checkpoint slim (base_real.pt), its training log and TensorBoard curves. PRETRAIN_NAME keeps
  # other arms apart (each resumes its own run), e.g. Table 2's w.o. CoM arm, a second seed:
  #   PRETRAIN_NAME=base_nocom_s1 PRETRAIN_ARGS="--env.com_aware false --env.seed 1" ... pretrain
  # PRETRAIN_INIT warm-starts across observation layouts instead (train --init_from), e.g. the
  # robot-side policy from the full-layout base:
  #   PRETRAIN_NAME=base_robot PRETRAIN_INIT=base.pt PRETRAIN_ARGS="--env.actor_obs robot" ... pretrain
  corpus=${CORPUS:-corpus:g1moves_train}
  name=${PRETRAIN_NAME:-base_real}
  if [ -n "${PRETRAIN_FROM:-}" ] && [ -n "${PRETRAIN_INIT:-}" ]; then
    echo "pretrain: set PRETRAIN_FROM (same layout) or PRETRAIN_INIT (another layout), not both" >&2; return 2
  fi
  last=$(newest_checkpoint "$name")
  resume=()
  if [ -n "$last" ]; then resume=(--resume "$last")
  elif [ -n "${PRETRAIN_FROM:-}" ]; then resume=(--resume "$PRETRAIN_FROM")
  elif [ -n "${PRETRAIN_INIT:-}" ]; then resume=(--init_from "$PRETRAIN_INIT"); fi
  # a run stopped by SIGTERM/SIGINT exits 143/130 after writing its checkpoint: still slim and pack it
  local status=0
  "$PYTHON" -m fast_warp.train --preset gpu --env.motions "$corpus" --env.motion_root "${MOTIONS:?set MOTIONS}" \
    --max_minutes "$TRAIN_MIN" --out "$RUNS" --name "$name" "${resume[@]}" ${PRETRAIN_ARGS:-} 2>&1 \
    | tr '\r' '\n' | grep -v "^train: " | tee -a "$RESULTS/pretrain_$name.log" || status=$?
  case $status in 0|130|143) ;; *) return "$status" ;; esac
  ckpt=$(newest_checkpoint "$name")
  if [ -z "$ckpt" ]; then  # a run stopped before its first checkpoint keeps its status
    echo "pretrain: run $name left no checkpoint in $RUNS" >&2; [ "$status" -ne 0 ] && return "$status"; return 1
  fi
  "$PYTHON" -m fast_warp.training.checkpoint slim "$ckpt" "$RESULTS/$name.pt"
  out_abs=$(cd "$RESULTS" && pwd)
  (cd "$RUNS" && tar cf "$out_abs/pretrain_events_$name.tar" ${STAMP}_"$name"{,_[0-9]}/events.out.tfevents.* \
    ${STAMP}_"$name"{,_[0-9]}/train_log.txt 2>/dev/null) || true
  return "$status"
}

ablation() {
  # Table 2 (CoM-aware control) and the balance shape at equal budget: one pretraining run per arm and
  # seed, side by side on the GPU, each resuming its own run (PRETRAIN_NAME=abl_<arm>_s<seed>) from
  # scratch with the paper's configuration. ABL_ARMS (comma list): com (the CoM-aware default), nocom
  # (--env.com_aware false: no CoM rewards, no CoM observations, as the paper's variant), exp_shape
  # (--env.rewards.balance_shape exp: the paper's printed exponent with its sign fixed, against com's
  # squared excess); and, to compare curves against com's TF32 eager update, bf16
  # (--train.bf16 true), compiled (--train.torch_compile_mode default), bf16_compiled and bf16_graphed
  # (--train.bf16 true --train.cuda_graph_update true). Arms side by
  # side share the GPU, so compare them by iteration, not by speed. ABL_SEEDS: env seed K, torch seed
  # K + 1. ABL_ITERS stops every run at the same iteration (equal env steps); TRAIN_MIN stops each call.
  # Returns each run's slim checkpoint (abl_<arm>_s<seed>.pt: more than 7 runs return more than 8
  # files) and one archive of their curves and logs (ablation_logs.tar.xz); examples/eval_ablation.py
  # makes Table 2 from the checkpoints.
  local arm seed name last done_it out_abs i status failed=0
  local -a arms seeds extras iters pids=() names=()
  local -A seen=()
  if [ -z "${MOTIONS:-}" ]; then echo "ablation: set MOTIONS (the folder of the motion sources)" >&2; return 2; fi
  IFS=, read -ra arms <<< "${ABL_ARMS:-com,nocom}"
  IFS=, read -ra seeds <<< "${ABL_SEEDS:-0,1}"
  for arm in "${arms[@]}"; do  # every arm, seed and the budget checked before any run starts
    if [ -n "${seen[arm_$arm]:-}" ]; then echo "ablation: arm '$arm' given twice" >&2; return 2; fi
    seen[arm_$arm]=1
    case $arm in
      com) extras+=("") ;;
      nocom) extras+=("--env.com_aware false") ;;
      exp_shape) extras+=("--env.rewards.balance_shape exp") ;;
      bf16) extras+=("--train.bf16 true") ;;
      compiled) extras+=("--train.torch_compile_mode default") ;;
      bf16_compiled) extras+=("--train.bf16 true --train.torch_compile_mode default") ;;
      bf16_graphed) extras+=("--train.bf16 true --train.cuda_graph_update true") ;;
      *) echo "ablation: unknown arm '$arm' (com, nocom, exp_shape, bf16, compiled, bf16_compiled," \
           "bf16_graphed)" >&2
         return 2 ;;
    esac
  done
  for seed in "${seeds[@]}"; do  # decimal, no leading zero (bash would read 010 as octal)
    if ! [[ $seed =~ ^(0|[1-9][0-9]*)$ ]]; then echo "ablation: seed '$seed' is not a whole number" >&2; return 2; fi
    if [ -n "${seen[seed_$seed]:-}" ]; then echo "ablation: seed '$seed' given twice" >&2; return 2; fi
    seen[seed_$seed]=1
  done
  if [ -n "${ABL_ITERS:-}" ] && ! [[ $ABL_ITERS =~ ^[1-9][0-9]*$ ]]; then
    echo "ablation: ABL_ITERS '$ABL_ITERS' is not a whole number" >&2; return 2
  fi
  for i in "${!arms[@]}"; do
    for seed in "${seeds[@]}"; do
      name=abl_${arms[$i]}_s$seed
      iters=()
      if [ -n "${ABL_ITERS:-}" ]; then  # the iterations left to ABL_ITERS in all (model_N.pt: N + 1 done)
        last=$(newest_checkpoint "$name")
        done_it=0
        if [ -n "$last" ]; then last=${last##*model_}; done_it=$((${last%.pt} + 1)); fi
        if [ "$done_it" -ge "$ABL_ITERS" ]; then echo "ablation: $name has its $ABL_ITERS iterations"; continue; fi
        iters=(--max_iterations $((ABL_ITERS - done_it)))
      fi
      mkdir -p "$RESULTS/$name"
      (PRETRAIN_NAME=$name PRETRAIN_FROM="" PRETRAIN_INIT="" RESULTS=$RESULTS/$name \
        PRETRAIN_ARGS="${extras[$i]} --env.seed $seed --train.seed $((seed + 1)) ${iters[*]} ${ABL_ARGS:-}" \
        pretrain) >> "$RUNS/$name.out" 2>&1 &
      pids+=($!) names+=("$name")
    done
  done
  for i in "${!pids[@]}"; do  # 130/143: stopped by a signal after writing its checkpoint
    status=0; wait "${pids[$i]}" || status=$?
    case $status in 0) ;; 130|143) echo "ablation: ${names[$i]} was stopped ($status)" ;;
      *) echo "ablation: ${names[$i]} failed with status $status"; failed=1 ;; esac
  done
  for name in "${names[@]}"; do
    tail -n 3 "$RUNS/$name.out" | sed "s/^/[$name] /"
    mv "$RESULTS/$name/$name.pt" "$RESULTS/" 2>/dev/null || echo "ablation: $name wrote no checkpoint"
    rm -rf "${RESULTS:?}/$name"  # its per-run log and curves: in the archive below
  done
  out_abs=$(cd "$RESULTS" && pwd)
  (cd "$RUNS" && tar cJf "$out_abs/ablation_logs.tar.xz" *_abl_*/events.out.tfevents.* *_abl_*/train_log.txt \
    abl_*.out 2>/dev/null) || true
  return "$failed"
}

evalreal() {
  # One world per clip from frame 0, whole clips (and 10-s segments for the long ones), paper protocol.
  policy=${EVAL_POLICY:-$RESULTS/base_real.pt}
  for set in ${EVAL_SETS:-g1moves_bj g1moves_m asap_video twist2_walks}; do
    for seg in "" ${EVAL_SEGMENT_S-10}; do
      tag=$set${seg:+_seg$seg}
      # --repeats: EVAL_REPEATS perturbed copies of every clip beside the noise-free run (the spread)
      "$PYTHON" -m fast_warp.eval --policy "$policy" --name base --motions "corpus:$set" \
        --motion-root "${MOTIONS:?set MOTIONS}" --protocol base_comparison --out "$RUNS/eval_$tag" \
        --repeats "${EVAL_REPEATS:-5}" $([ -z "$seg" ] && echo --num_worlds 1024) \
        ${seg:+--segment-s $seg} > "$RUNS/eval_$tag.log" 2>&1 || echo "eval $tag failed" >> "$RUNS/eval_$tag.log"
    done
  done
  out_abs=$(cd "$RESULTS" && pwd)
  (cd "$RUNS" && tar cf "$out_abs/eval_real.tar" eval_*.log eval_*/results.json eval_*/per_motion.csv \
    eval_*/perturbed.json 2>/dev/null) || true
}

adaptreal() {
  # Adaptation on the real shifts: every target of $ADAPT_TARGETS (ASAP's video clips, performer M) from
  # the real-data base, retention on its train split. Resumes $RUNS/adapt_<target> in place, so variants
  # and seeds can be split over several runs (ADAPT_VARIANTS=fast,residual ADAPT_SEEDS=0,1,2 ...);
  # ADAPT_ARGS="--eval_interval 10" adds the target-success-per-iteration curve; "--eval_segment_s 10"
  # evaluates in 10-s pieces (the train split's longest clip otherwise sets every evaluation's length).
  # ADAPT_PROCS=N runs N processes side by side on the GPU, the seeds dealt out among them, each resuming
  # its own part folder ($RUNS/adapt_<target>.pK); the parts are then merged into $RUNS/adapt_<target>
  # (`fast_warp.adapt --merge`, which keeps the runs already there). Keep N the same across calls: a part
  # resumes only its own seeds. ADAPT_ARGS="--max_minutes M" stops each before a run it cannot finish.
  # ADAPT_SWEEP=FIELD=V1,V2 sweeps one coefficient (`fast_warp.adapt --sweep`) into its own folder,
  # $RUNS/adapt_<target>_sweep_<FIELD>, e.g. ADAPT_VARIANTS=fast ADAPT_SWEEP=kl_coef=1e-2,1e-1,1,10.
  # ADAPT_TAG=T keeps a comparison with other settings apart: $RUNS/adapt_<target>_T (results named so too),
  # e.g. ADAPT_TAG=paper ADAPT_VARIANTS=fast beside a folder made with ADAPT_ARGS="--coefficients retain".
  # Folders made while λ_k = 0.1 was the default (2026-12-25) resume only with
  # ADAPT_ARGS="--coefficients retain" (fast_warp.adapt names the coefficient that differs).
  if [ -n "${ADAPT_TAG:-}" ] && ! [[ $ADAPT_TAG =~ ^[A-Za-z0-9_.-]+$ ]]; then  # a folder-name part
    echo "adaptreal: ADAPT_TAG '$ADAPT_TAG' may hold only letters, digits, '_', '.' and '-'" >&2; return 2
  fi
  base=${ADAPT_BASE:-$(newest_checkpoint base_real)}
  base=${base:-$RESULTS/base_real.pt}
  IFS=, read -ra seeds <<< "${ADAPT_SEEDS:-0}"
  procs=${ADAPT_PROCS:-1}
  if [ "$procs" -gt "${#seeds[@]}" ]; then procs=${#seeds[@]}; fi
  for target in ${ADAPT_TARGETS:-asap_video g1moves_m}; do
    dir="$RUNS/adapt_$target${ADAPT_TAG:+_$ADAPT_TAG}"
    args=(--preset gpu --base "$base" --motions "corpus:$target" --source corpus:g1moves_bj
          --motion_root "${MOTIONS:?set MOTIONS}" --variant "$ADAPT_VARIANTS" --budget "$ADAPT_ITERS"
          --resume true)
    if [ -n "${ADAPT_SWEEP:-}" ]; then
      field=${ADAPT_SWEEP%%=*}
      case $field in kl) field=kl_coef ;; parseval) field=parseval_coef ;; esac  # the --sweep aliases
      dir="${dir}_sweep_$field"
      args+=(--sweep "$ADAPT_SWEEP")
    fi
    name=$(basename "$dir")
    if [ "$procs" -le 1 ]; then
      "$PYTHON" -m fast_warp.adapt "${args[@]}" --seeds "${ADAPT_SEEDS:-0}" --out "$dir" ${ADAPT_ARGS:-} 2>&1 \
        | tr '\r' '\n' | { grep -v "^train: " || true; } | tee -a "$RESULTS/adaptreal.log"
    else
      parts=() pids=()
      for k in $(seq 0 $((procs - 1))); do
        mine=()
        for i in "${!seeds[@]}"; do if [ $((i % procs)) -eq "$k" ]; then mine+=("${seeds[$i]}"); fi; done
        parts+=("$dir.p$k")
        "$PYTHON" -m fast_warp.adapt "${args[@]}" --seeds "$(IFS=,; echo "${mine[*]}")" --out "$dir.p$k" \
          ${ADAPT_ARGS:-} > "$dir.p$k.log" 2>&1 &
        pids+=($!)
      done
      for pid in "${pids[@]}"; do wait "$pid" || echo "a part of $target stopped with status $?"; done
      for k in "${!parts[@]}"; do
        tr '\r' '\n' < "${parts[$k]}.log" | { grep -v "^train: " || true; } | sed "s/^/[part $k] /" \
          >> "$RESULTS/adaptreal.log"
      done
      # the target's folder is a part too when it exists: an earlier merge (its runs are the parts' and
      # are kept once) or runs made without ADAPT_PROCS, which are kept
      if [ -f "$dir/results.json" ]; then parts=("$dir" "${parts[@]}"); fi
      "$PYTHON" -m fast_warp.adapt --merge "$(IFS=,; echo "${parts[*]}")" --out "$dir" 2>&1 \
        | tee -a "$RESULTS/adaptreal.log" || { echo "merging $target's parts failed"; continue; }
    fi
    cp "$dir/comparison.md" "$RESULTS/$name.md"
    cp "$dir/results.json" "$RESULTS/$name.json"
    if [ -n "${ADAPT_SWEEP:-}" ]; then cp "$dir/pareto.png" "$RESULTS/${name}_pareto.png" 2>/dev/null || true; fi
    # the evaluated target success per iteration (ADAPT_ARGS="--eval_interval 10") when there is one,
    # else the training run's success rate
    cp "$dir/curves_target_eval.png" "$RESULTS/curves_${name#adapt_}.png" 2>/dev/null \
      || cp "$dir/curves_success.png" "$RESULTS/curves_${name#adapt_}.png" 2>/dev/null || true
  done
}

export_rollouts() {
  # FAST on both sets under the paper's protocol, each rollout to USD (needs usd-core; where the GPU host
  # has none, run this stage on any machine with the results copied there: EXPORT_FROM=that folder)
  from=${EXPORT_FROM:-$RESULTS}
  if [ ! -f "$from/fast_adapted.pt" ]; then
    echo "export: no $from/fast_adapted.pt (run the adapt stage with fast among ADAPT_VARIANTS)" >&2; exit 2
  fi
  "$PYTHON" -c "import pxr" 2>/dev/null || { echo "export: needs usd-core (pip install usd-core)" >&2; exit 2; }
  for set in lowq stable; do
    "$PYTHON" -m fast_warp.eval --policy "$from/fast_adapted.pt" --name fast --motions "bundled:$set" \
      --protocol train --out "$RUNS/eval_fast_$set" --export-usd "$RESULTS/fast_$set.usdc" 2>&1 \
      | tee "$RESULTS/eval_fast_$set.log"
  done
}

case "${1:-all}" in
  bench) bench ;;
  e2e) e2e ;;
  train) train ;;
  adapt) adapt ;;
  export) export_rollouts ;;
  pretrain) pretrain ;;
  ablation) ablation ;;
  evalreal) evalreal ;;
  adaptreal) adaptreal ;;
  all) bench; train; adapt
    if "$PYTHON" -c "import pxr" 2>/dev/null; then export_rollouts
    else echo "export skipped: no usd-core here; run the export stage where it is (EXPORT_FROM=$RESULTS)"; fi ;;
  *) echo "usage: $0 bench|e2e|train|adapt|export|pretrain|evalreal|adaptreal|all" >&2; exit 2 ;;
esac
