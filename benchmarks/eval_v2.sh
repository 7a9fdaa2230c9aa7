#!/usr/bin/env bash
# The issue-18 comparison on every real dataset in ../shared/data (not copied into the repo):
# VPP + vpp-synth v2 (a `vpp4dc train --config fast` checkpoint, V2=...) beside v1 (the shipped
# weights, weights="vpp-synth"), VPP + SGM (alone and with fusion), nearest, linear and IP-Basic,
# at 5 %, 1 % and 500 hints (DDAD-like: that share / count of its LiDAR as hints, the rest the
# ground truth). Hints are sampled with seed 0, identical for every method.
#
#   V2=RUN/checkpoints/step_NNNNNN.pt bash benchmarks/eval_v2.sh [OUT]   (default OUT: eval_v2_out/)
#
# V1=0 leaves v1 out (it is ~10x slower); V2_CONFIG (default fast-residual) is the run's --config;
# V2_ITERS (default 6) sets v2's refinement iterations;
# V2_INIT (default nearest) its initial interpolation; V2_EXTRA more matcher options as JSON members
# (e.g. ', "max_correction": 0.5'). A rerun resumes: finished records are kept
# when everything that determined them is unchanged.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=../shared/data
OUT=${1:-eval_v2_out}
VPP4DC=${VPP4DC:-vpp4dc}
[ -d "$DATA" ] || { echo "needs $DATA (the shared evaluation data), which is not here" >&2; exit 1; }
[ -n "${V2:-}" ] || { echo "set V2 to a checkpoint of the v2 run (step_*.pt or model.safetensors)" >&2; exit 1; }
V2_OPTS=", \"config\": \"${V2_CONFIG:-fast-residual}\", \"context_variant\": true, \"normalize\": true, \"init_from_hints\": true, \"init\": \"${V2_INIT:-nearest}\", \"iters\": ${V2_ITERS:-6}${V2_EXTRA:-}"
raft() {  # label weights [extra options]
  echo "{\"label\": \"$1\", \"kind\": \"vpp\", \"name\": \"raft-stereo\", \"pattern\": \"adaptive\", \"options\": {\"weights\": \"$2\", \"device\": \"cpu\"$3}}"
}
METHODS=(--method "$(raft vpp-synth-v2 "$V2" "$V2_OPTS")")
[ "${V1:-1}" = 1 ] && METHODS+=(--method "$(raft vpp-synth-v1 vpp-synth '')")
METHODS+=(--method vpp:sgm:random --method '{"label": "vpp-sgm-fusion", "matcher": "sgm", "fusion": {}}')
METHODS+=(--method nearest --method linear --method ip_basic)
for ds in kitti_dc nyu_v2 middlebury ddad_like; do
  "$VPP4DC" eval "$DATA/$ds" --density 0.05 "${METHODS[@]}" --no-images -o "$OUT/$ds-5pct"
  "$VPP4DC" eval "$DATA/$ds" --density 0.01 "${METHODS[@]}" --no-images -o "$OUT/$ds-1pct"
  "$VPP4DC" eval "$DATA/$ds" --hints 500 "${METHODS[@]}" --no-images -o "$OUT/$ds-500"
done
