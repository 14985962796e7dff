#!/usr/bin/env bash
# Table 2 shape: CoM-aware vs not, on high-dynamic clips, com_ablation protocol (E_mpd, Slip, Succ).
# Usage: examples/eval_com_ablation.sh CKPT_WITH_COM CKPT_WITHOUT_COM [MOTIONS] [OUT_DIR]
set -euo pipefail
WITH=${1:?policy trained with CoM-aware terms}
WITHOUT=${2:?policy trained with com_aware=False}
MOTIONS=${3:-bundled:stable}
OUT_DIR=${4:-logs/eval/com_ablation}
python -m fast_warp.eval --policy "$WITH" --name "FAST" --motions "$MOTIONS" --protocol com_ablation --out "$OUT_DIR/with"
python -m fast_warp.eval --policy "$WITHOUT" --name "FAST w.o. CoM" --no-com-aware --motions "$MOTIONS" \
    --protocol com_ablation --out "$OUT_DIR/without"
python - "$OUT_DIR" <<'PY'
import sys
from pathlib import Path
from fast_warp.eval.report import load_results, write_report
out = Path(sys.argv[1])
rs = load_results(out / "without/results.json") + load_results(out / "with/results.json")
print(write_report(rs, out, metrics=("mpd", "slip")))
PY
