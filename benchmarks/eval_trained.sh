#!/usr/bin/env bash
# The issue-10 comparison on every real dataset in ../shared/data (not copied into the repo):
# VPP + the shipped weights (raft-stereo, weights="vpp-synth") beside the equal-budget designs,
# VPP + PSMNet with its KITTI 2015 weights, VPP + tuned SGM (alone and with fusion), nearest,
# linear and IP-Basic,
# at 5 % of the ground-truth pixels and at 500 hints (DDAD-like: 5 % of its LiDAR as hints).
#
#   bash benchmarks/eval_trained.sh [OUT]          (default OUT: eval_trained_out/)
#
# Optional (the design comparison of docs/training.md; checkpoints of `vpp4dc train` runs, which
# are not in the repository): DESIGN1=.../step_001250.pt DESIGN2=.../step_001250.pt
# DESIGN3=.../model.safetensors (PSMNet fine-tuned on procedural pairs).
# A rerun resumes: finished (method, frame) records are kept.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=../shared/data
OUT=${1:-eval_trained_out}
VPP4DC=${VPP4DC:-vpp4dc}
PSMNET=${PSMNET:-$DATA/../reference/psmnet/psmnet-kitti2015.tar}
[ -d "$DATA" ] || { echo "needs $DATA (the shared evaluation data), which is not here" >&2; exit 1; }
raft() {  # label weights [extra options]
  echo "{\"label\": \"$1\", \"kind\": \"vpp\", \"name\": \"raft-stereo\", \"pattern\": \"adaptive\", \"options\": {\"weights\": \"$2\", \"device\": \"cpu\"$3}}"
}
SMALL=', "config": "small", "context_variant": true, "normalize": true, "iters": 12'
METHODS=()
[ "${SHIPPED:-1}" = 1 ] && METHODS+=(--method "$(raft vpp-synth vpp-synth '')")   # SHIPPED=0: leave it out
[ -n "${DESIGN1:-}" ] && METHODS+=(--method "$(raft design1-scratch "$DESIGN1" "$SMALL")")
[ -n "${DESIGN2:-}" ] && METHODS+=(--method "$(raft design2-init-hints "$DESIGN2" "$SMALL, \"init_from_hints\": true")")
[ -n "${DESIGN3:-}" ] && METHODS+=(--method "{\"label\": \"design3-psmnet-ft\", \"kind\": \"vpp\", \"name\": \"psmnet\", \"pattern\": \"adaptive\", \"options\": {\"weights\": \"$DESIGN3\", \"device\": \"cpu\"}}")
[ -f "$PSMNET" ] && METHODS+=(--method "{\"label\": \"vpp-psmnet-kitti\", \"kind\": \"vpp\", \"name\": \"psmnet\", \"options\": {\"weights\": \"$PSMNET\", \"device\": \"cpu\"}}")
METHODS+=(--method vpp:sgm:random --method '{"label": "vpp-sgm-fusion", "matcher": "sgm", "fusion": {}}')
METHODS+=(--method nearest --method linear --method ip_basic)
for ds in kitti_dc nyu_v2 middlebury; do
  "$VPP4DC" eval "$DATA/$ds" --density 0.05 "${METHODS[@]}" --no-images -o "$OUT/$ds-5pct"
  "$VPP4DC" eval "$DATA/$ds" --hints 500 "${METHODS[@]}" --no-images -o "$OUT/$ds-500"
done
"$VPP4DC" eval "$DATA/ddad_like" "${METHODS[@]}" --no-images -o "$OUT/ddad_like-holdout5pct"
"$VPP4DC" eval "$DATA/ddad_like" --hints 500 "${METHODS[@]}" --no-images -o "$OUT/ddad_like-500"
