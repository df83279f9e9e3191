#!/usr/bin/env bash
# One testbed experiment (docs/testbed.md): record demos, split, cache features, pretrain one backbone, and score
# the base policy on the VALIDATION seeds (evaluate.validation_seed_offset), never the evaluation seeds.
# Usage: scripts/testbed.sh [PROFILE] [BACKBONE]   (default: testbed mini-cogact); run it in a scratch copy.
set -euo pipefail
profile=${1:-testbed}; backbone=${2:-mini-cogact}
stage() { python -m tasks.cli run-stage "$@" --profile "$profile"; }
stage make_dataset --benchmark tabletop
stage split --benchmark tabletop
stage features --benchmark tabletop
stage pretrain --backbone "$backbone" --benchmark tabletop
stage evaluate --backbone "$backbone" --variant base --benchmark tabletop --source gt --seed 42 --seeds validation
