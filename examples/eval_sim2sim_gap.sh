#!/usr/bin/env bash
# Sim2sim gap table (docs/deploy.md): a checkpoint exported to ONNX, then MuJoCo-Warp vs plain CPU MuJoCo
# at 200 Hz and 1 kHz under each condition on the bundled clips (and the held-out real set if MOTIONS is set).
# A full-layout policy (the shipped base) runs its CPU rows in the labelled privileged mode.
# Usage: [MOTIONS=DIR] examples/eval_sim2sim_gap.sh [CKPT] [OUT_DIR]
set -euo pipefail
CKPT=${1:-fast_warp/data/checkpoints/base.pt}
OUT_DIR=${2:-logs/sim2sim_gap}
mkdir -p "$OUT_DIR"
python -m fast_warp.export onnx "$CKPT" --out "$OUT_DIR/policy.onnx"
PRIV=$(python -c "import sys; from fast_warp.training.onnx_export import read_metadata as r
print('--privileged' if r(sys.argv[1]).get('actor_obs') == 'full' else '')" "$OUT_DIR/policy.onnx")
python -m fast_warp.eval.gap --policy "$OUT_DIR/policy.onnx" $PRIV --motions bundled:stable --out "$OUT_DIR/stable"
if [ -n "${MOTIONS:-}" ]; then
  python -m fast_warp.eval.gap --policy "$OUT_DIR/policy.onnx" $PRIV --motions corpus:g1moves_m \
    --motion-root "$MOTIONS" --out "$OUT_DIR/g1moves_m"
fi
