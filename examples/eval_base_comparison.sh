#!/usr/bin/env bash
# Table 1 shape: ours vs TWIST2 on the same clips (TWIST2's walking clips, converted), base_comparison protocol.
# Usage: examples/eval_base_comparison.sh CKPT_OR_ONNX [MOTION_DIR] [OUT_DIR]
set -euo pipefail
POLICY=${1:?checkpoint or ONNX of our base policy}
MOTIONS=${2:-../shared/external/twist2/motions}
OUT_DIR=${3:-logs/eval/base_comparison}
python -m fast_warp.eval --policy "$POLICY" --name ours --motions "$MOTIONS" --protocol base_comparison --out "$OUT_DIR/ours"
python -m fast_warp.eval --policy twist2 --motions "$MOTIONS" --protocol base_comparison --out "$OUT_DIR/twist2"
python - "$OUT_DIR" <<'PY'
import sys
from pathlib import Path
from fast_warp.eval.report import load_results, write_report
out = Path(sys.argv[1])
print(write_report(load_results(out / "ours/results.json") + load_results(out / "twist2/results.json"), out))
PY
