#!/usr/bin/env bash
# The issue-3 comparison on every real dataset in ../shared/data (not copied into the repo):
# VPP + SGM (tuned defaults, the old reference-like 17x17 block, with fusion), VPP + BM,
# nearest, linear and IP-Basic, at 5 % of the ground-truth pixels and at 500 hints.
#   bash benchmarks/eval_shared.sh [OUT]      (default OUT: eval_shared_out/)
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=../shared/data
OUT=${1:-eval_shared_out}
VPP4DC=${VPP4DC:-vpp4dc}
[ -d "$DATA" ] || { echo "needs $DATA (the shared evaluation data), which is not here" >&2; exit 1; }
METHODS=(
  --method vpp:sgm:random
  --method '{"label": "vpp-sgm-ref17", "matcher": "sgm", "options": {"block_size": 17, "p1": 6936, "p2": 27744}}'
  --method '{"label": "vpp-sgm-fusion", "matcher": "sgm", "fusion": {}}'
  --method vpp:bm:random
  --method nearest --method linear --method ip_basic
)
for ds in kitti_dc nyu_v2 middlebury; do
  "$VPP4DC" eval "$DATA/$ds" --density 0.05 "${METHODS[@]}" -o "$OUT/$ds-5pct"
  "$VPP4DC" eval "$DATA/$ds" --hints 500 "${METHODS[@]}" -o "$OUT/$ds-500"
done
# DDAD-like: real LiDAR; 5 % of the projected points are hints, the rest ground truth
"$VPP4DC" eval "$DATA/ddad_like" "${METHODS[@]}" -o "$OUT/ddad_like-holdout5pct"
