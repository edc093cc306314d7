"""Where the labelling stages put a sample's files, relative to the results folder.

One table for everything that names them: the rules (``workflow/rules/common.smk``
builds their inputs and outputs from it), the shard job
(:mod:`forcelabel.labelling.label_shard`), ``forcelabel retry`` and the benchmarks.
A template's wildcards are ``{sample}`` (the sample id) and ``{key}`` (the object's
content key), as Snakemake writes them.
"""

from __future__ import annotations

from pathlib import Path

#: The intermediate files' folder (temporary unless ``shard.keep_intermediate``).
WORK = "work"

#: Each per-sample output by name: stage 1's hulls, stage 2's scene, stage 3's sweep,
#: stage 4's label file and the scene users open in the viewer.
SAMPLE_FILES = {
    "object_hulls": f"{WORK}/object_hulls/{{key}}.npz",
    "hand_hulls": f"{WORK}/hand_hulls/{{sample}}.npz",
    "work_scene": f"{WORK}/scenes/{{sample}}",
    "sweep": f"{WORK}/sweep/{{sample}}.npz",
    "labels": f"{WORK}/labels/{{sample}}.npz",
    "scene": "scenes/{sample}",
}

#: The stage (its rule's name) that writes each of them, in pipeline order.
STAGE_OF = {
    "object_hulls": "decompose_object",
    "hand_hulls": "decompose_hand",
    "work_scene": "scene",
    "sweep": "sweep",
    "labels": "label",
    "scene": "label",
}


def sample_paths(results: str | Path, sample_id: str, object_key: str) -> dict[str, Path]:
    """The per-sample files of sample ``sample_id`` (its object's content key
    ``object_key``) under the results folder ``results``, by name (:data:`SAMPLE_FILES`)."""
    return {
        name: Path(results) / template.format(sample=sample_id, key=object_key)
        for name, template in SAMPLE_FILES.items()
    }
