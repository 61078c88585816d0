#!/usr/bin/env bash
# Rebuild the shipped system models/fmb_hierarchy from scratch: the 301-demo training set,
# the goal-frame action VAE, the camera-free LDP, the keyframe policy, the spec and the
# export. Every step resumes when rerun. On a 2-core CPU machine: about 45 min of demo
# generation, then about 15 (VAE) + 30-80 (LDP) + 20-35 (keyframe) min of training.
set -euo pipefail
repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo_root"
bash scripts/setup.sh
py=.venv/bin/python
data="${FMB_DATA_DIR:-$HOME/.cache/fmb/data}/demos/train-rgbd-64"
runs="${FMB_RUNS:-runs/fmb_hierarchy}"
out="${1:-models/fmb_hierarchy}"

$py scripts/generate_demos.py --split train --num-episodes 301 --num-workers 2
$py scripts/train_vae.py cpu --data "$data/episodes" --vae.action-frame goal \
    --vae.train.epochs 25 --run.out "$runs/vae" --run.resume
# The shipped LDP was trained on the first 300 of the 301 demos.
mapfile -t ldp_demos < <(ls "$data"/episodes/ep_*.h5 | head -n 300)
$py scripts/train_ldp.py proprio --data "${ldp_demos[@]}" --vae "$runs/vae/last.pt" \
    --ldp.train.epochs 1000 --run.max-steps 4400 --run.out "$runs/ldp" --run.resume
resume=()
[ -f "$runs/keyframe/last.pt" ] && resume=(--resume "$runs/keyframe/last.pt")
$py -m scripts.train_keyframe --data "$data/episodes" --config cpu --epochs 20 \
    --out "$runs/keyframe" "${resume[@]}"
$py scripts/make_hierarchical.py --keyframe "$runs/keyframe/last.pt" \
    --low-level "$runs/ldp/last.pt" --goal-rotation canonical --latency-s 0.05 \
    --out "$runs/hierarchy.pt"
manifest=()
[ -f "$runs/manifest.json" ] && manifest=(--manifest "$runs/manifest.json")
$py scripts/export_policy.py --checkpoint "$runs/hierarchy.pt" --out "$out" "${manifest[@]}"
