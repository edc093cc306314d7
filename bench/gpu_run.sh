#!/usr/bin/env bash
# The warp backend's GPU figures in one run (docs/performance.md, "The warp backend"), on a
# machine with a GPU and the payload of bench/gpu_pack.sh:
#
#   bash bench/gpu_run.sh PAYLOAD OUT [K ...]
#
# PAYLOAD: gpu_pack.sh's pieces joined (cat payload.* > PAYLOAD). OUT: a folder for the
# figures, one file a step, each written as it goes, so a step cut short keeps the ones
# before. K (default 16 64 256 1024): the tile sizes timed; K = 1 024 goes last, with
# sweep.warp.max_geom_pairs raised to let it be one model (about 100 GB of host memory to
# build, docs/performance.md), so that running out of memory there costs only it.
# The steps: the GPU's name and memory; samples a second for each K against
# mujoco.batch on 2 CPU threads (100 steps a candidate, both sides); the search's agreement
# with the CPU backend's labels on AGREEMENT_SAMPLES (default 48) samples in tiles of 16.
set -uo pipefail
cd "$(dirname "$0")/.."
payload=${1:?usage: bash bench/gpu_run.sh PAYLOAD OUT [K ...]}
out=${2:?usage: bash bench/gpu_run.sh PAYLOAD OUT [K ...]}
shift 2
sizes=("$@")
[ ${#sizes[@]} -gt 0 ] || sizes=(16 64 256 1024)
mkdir -p "$out"
root=$(mktemp -d)
python3 -c "import sys, tarfile; tarfile.open(sys.argv[1], 'r:xz').extractall(sys.argv[2], filter='data')" \
    "$payload" "$root" || { echo "gpu_run: cannot unpack $payload" >&2; exit 2; }
export PYTHONPATH="$root/site:$PWD/src" PYTHONUNBUFFERED=1
bench() { python3 bench/warp_sweep.py "$root/results" "$@"; }

{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv || echo "no nvidia-smi"
  python3 -c "import mujoco, mujoco_warp, warp; warp.init(); print('MuJoCo', mujoco.__version__, '; Warp', warp.__version__, '; devices', [str(d) for d in warp.get_devices()])"
} 2>&1 | tee "$out/gpu.txt"

small=() large=()
for k in "${sizes[@]}"; do if [ "$k" -le 256 ]; then small+=("$k"); else large+=("$k"); fi; done
if [ ${#small[@]} -gt 0 ]; then
    bench --no-agreement --speed-tiles "$(IFS=,; echo "${small[*]}")" --speed-steps 100 2>&1 | tee "$out/speed.txt"
fi
bench --samples "${AGREEMENT_SAMPLES:-48}" --tile 16 --speed-tiles '' 2>&1 | tee "$out/agreement.txt"
for k in "${large[@]}"; do
    sed -E 's/^( *max_geom_pairs:) *[0-9]+/\1 2000000000/' config.yaml > "$root/config-k$k.yaml"
    bench --config "$root/config-k$k.yaml" --no-agreement --speed-tiles "$k" --speed-steps 100 2>&1 \
        | tee "$out/speed-k$k.txt"
done
