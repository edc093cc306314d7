#!/usr/bin/env bash
# The warp backend's GPU figures in one run (docs/performance.md, "The warp backend"), on a
# machine with a GPU and the payload of bench/gpu_pack.sh:
#
#   [SPEED_K=16,64,256] [LARGE_K=1024] [AGREEMENT_SAMPLES=48] bash bench/gpu_run.sh PAYLOAD OUT
#
# PAYLOAD: gpu_pack.sh's pieces joined (cat payload.* > PAYLOAD). OUT: a folder for the
# figures, one file a step, each written as it goes, so a step cut short keeps the ones
# before. The steps: the GPU's name and memory; samples a second for each K of SPEED_K
# (default 16,64,256) against mujoco.batch on 2 CPU threads (100 steps a candidate, both
# sides); the search's agreement with the CPU backend's labels on AGREEMENT_SAMPLES
# (default 48) samples in tiles of 16; last, each K of LARGE_K (default 1024) with
# sweep.warp.max_geom_pairs raised to let it be one model (K = 1 024: about 100 GB of host
# memory to build, docs/performance.md), so that running out of memory costs only that.
set -uo pipefail
cd "$(dirname "$0")/.."
payload=${1:?usage: bash bench/gpu_run.sh PAYLOAD OUT}
out=${2:?usage: bash bench/gpu_run.sh PAYLOAD OUT}
mkdir -p "$out"
root=$(mktemp -d)
python3 -c "import sys, tarfile; tarfile.open(sys.argv[1], 'r:xz').extractall(sys.argv[2], filter='data')" \
    "$payload" "$root" || { echo "gpu_run: cannot unpack $payload" >&2; exit 2; }
export PYTHONPATH="$root/site:$PWD/src" PYTHONUNBUFFERED=1
bench() { python3 bench/warp_sweep.py "$root/results" "$@"; }

{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv || echo "no nvidia-smi"
  python3 -c "import mujoco, mujoco_warp, warp; warp.init(); print('MuJoCo', mujoco.__version__, '; Warp', warp.__version__, '; devices', [str(d) for d in warp.get_devices()])"
} 2>&1 | tee "$out/gpu.txt"

bench --no-agreement --speed-tiles "${SPEED_K:-16,64,256}" --speed-steps 100 2>&1 | tee "$out/speed.txt"
bench --samples "${AGREEMENT_SAMPLES:-48}" --tile 16 --speed-tiles '' 2>&1 | tee "$out/agreement.txt"
bench --no-agreement --speed-tiles "${LARGE_K:-1024}" --speed-steps 100 --max-geom-pairs 2000000000 2>&1 \
    | tee "$out/speed-large.txt"
