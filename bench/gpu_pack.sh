#!/usr/bin/env bash
# Pack what bench/gpu_run.sh needs on a GPU machine that can reach no package index:
# MuJoCo, MuJoCo Warp and Warp installed for that machine's Python, and a labelled run's
# scenes and samples tables (the CPU backend's, for the agreement).
#
#   bash bench/gpu_pack.sh RESULTS [OUTDIR] [PYTHON_VERSION]
#
# RESULTS: a labelled run's folder (`snakemake -j2` makes the demo's in results/).
# OUTDIR (default .gpu): gets payload.aa, payload.ab, ...: one xz-compressed tar cut in
# equal pieces of at most 56 MiB, to carry one at a time where a transfer is limited
# (Warp's library alone is 104 MB compressed; the whole about 116 MB, two pieces).
# PYTHON_VERSION (default 3.12): the GPU machine's. The versions are environment.txt's
# and environment-warp.txt's pins; the packages that machine has already (numpy, scipy,
# pyarrow, pyyaml, attrs, absl-py, etils) are left out. There:
#   cat payload.* > one file, then bash bench/gpu_run.sh that_file OUT
set -euo pipefail
cd "$(dirname "$0")/.."
results=${1:?usage: bash bench/gpu_pack.sh RESULTS [OUTDIR] [PYTHON_VERSION]}
out=${2:-.gpu}
py=${3:-3.12}
[ -d "$results/scenes" ] && [ -d "$results/labels/samples" ] \
    || { echo "gpu_pack: $results holds no labelled run (scenes/ and labels/samples/)" >&2; exit 2; }

pin() {  # the pinned "name==version" of $1 in the environment files
    grep -hiE "^$1==" environment.txt environment-warp.txt | head -1 | grep . \
        || { echo "gpu_pack: $1 is not pinned in environment*.txt" >&2; exit 2; }
}
# jsonschema's own needs, which the environment files leave to pip: as installed here
mapfile -t extra < <(python -c "import importlib.metadata as m
for n in ('jsonschema-specifications', 'referencing', 'rpds-py'): print(f'{n}=={m.version(n)}')")

build=$(mktemp -d)
trap 'rm -rf "$build"' EXIT
mkdir -p "$build/payload/results/labels" "$out"
python -m pip install -q --no-deps --no-compile --only-binary=:all: --target "$build/payload/site" \
    --python-version "$py" --implementation cp --platform manylinux_2_28_x86_64 \
    --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 \
    "$(pin mujoco)" "$(pin mujoco-core)" "$(pin mujoco-warp)" "$(pin warp-lang)" "$(pin trimesh)" \
    "$(pin jsonschema)" "$(pin tqdm)" "${extra[@]}"
rm -rf "$build/payload/site/warp/examples" "$build/payload/site/bin"
cp -r "$results/labels/samples" "$build/payload/results/labels/"
cp -r "$results/scenes" "$build/payload/results/"  # its meshes: hard links in results, files here
rm -f "$out"/payload.*
tar -C "$build/payload" -cf - site results | xz -T0 -6 > "$build/payload.tar.xz"
size=$(stat -c %s "$build/payload.tar.xz")
piece=$((56 << 20))  # 56 MiB: a piece and this repository's files together under a 64 MiB transfer
split -n $(((size + piece - 1) / piece)) "$build/payload.tar.xz" "$out/payload."
ls -l "$out"/payload.*
