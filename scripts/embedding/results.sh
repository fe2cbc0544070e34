#!/usr/bin/env bash
# Everything docs/RESULTS.md section 14 shows, from the shipped data: the shipped weights, the
# few-shot tables without leakage, the picture and the cost. Run from the repository root.
set -euo pipefail
PY=${PY:-.venv/bin/python}
OUT=${OUT:-docs/results/embedding}
mkdir -p "$OUT"
step() { echo "== $* ($(date -u +%T))"; }
if [[ "${SKIP_TRAIN:-0}" != 1 ]]; then
  step train hand-v1
  /usr/bin/time -v "$PY" -m hagil_service.learning.embedding.train --out hagil_service/learning/embedding/weights/hand-v1.npz \
    2> "$OUT/train_time.txt" | tail -3
fi
# The learners (HagilNet, iCaRL on the embedding) cost a few CPU-seconds a cell: on the leave-classes-out
# protocol only; across data sets the nearest-mean methods (a fraction of a second).
LCO=ncm-raw,ncm-raw-canonical,hagilnet,emb-simpleshot,emb-frozen-icarl,emb-init-icarl
NCM=ncm-raw,ncm-raw-canonical,emb-simpleshot
step lco; "$PY" -m hagil_service.learning.embedding.evaluate --protocol lco --methods "$LCO" --json "$OUT/lco.json" > /dev/null
for p in cross-massey cross-boris cross-kazuhito; do
  step "$p"; "$PY" -m hagil_service.learning.embedding.evaluate --protocol "$p" --methods "$NCM" --json "$OUT/$p.json" > /dev/null
done
step picture; "$PY" -m hagil_service.learning.embedding.picture --out docs/embedding_heldout_pca.png
step "lco, the other loss"; "$PY" -m hagil_service.learning.embedding.evaluate --protocol lco --methods emb-simpleshot \
  --loss supcon --json "$OUT/lco_supcon.json" > /dev/null
step table; "$PY" -m hagil_service.learning.embedding.table "$OUT"/*.json > "$OUT/tables.md"
step done
