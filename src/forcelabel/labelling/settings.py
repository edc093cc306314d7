"""What a label depends on (stages 1-4, checked by the shard job of stage 5): its
settings, and the content of its inputs.

A label file records :func:`label_inputs`: the content keys of the hand mesh and its
part labels (or of a MANO hand: its parameters, and the keys of its template and
MANO model files), the object's key (its mesh's content) and the digest of its hulls'
geometry, the sample's side and pose, and :func:`settings_key` of the config that
made it. A shard job skips a sample whose label file records the same
(:mod:`forcelabel.labelling.label_shard`): a sample whose hand mesh, labels, MANO
parameters, object, object hulls, pose or settings changed is labelled again, and
only it; the per-sample rules rerun on the same changes by their inputs and params.
The object's CoACD settings (``decompose.object``) reach a label only through its
hulls, so they count by the hulls they make: a finer accuracy bound relabels the
samples of the objects whose hulls it changes, not every sample.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os

from forcelabel.config import Settings
from forcelabel.labelling.coacd_run import OPERATIONAL_KEYS

#: The config sections a label depends on (through any stage).
LABEL_SECTIONS = ("world", "hand", "decompose", "scene", "sweep", "label")
#: Settings that change how a stage runs, not what it writes: CoACD's time limits,
#: size limits and cache folder (:data:`forcelabel.labelling.coacd_run.OPERATIONAL_KEYS`).
#: So are the sweep's backend and its device, tile size and capacities: a label is the
#: CPU's for the chosen r on either backend, and labels made already stay. And so is
#: ``shard.max_shards``: the shards it makes are their jobs' row keys' business.
OPERATIONAL = (*(("decompose", "object", key) for key in OPERATIONAL_KEYS), ("sweep", "backend"), ("sweep", "warp"),
               ("shard", "max_shards"))


def operational_removed(sections: dict) -> dict:
    """``sections`` (plain data, as ``Settings.as_dict`` gives them) less the
    :data:`OPERATIONAL` keys of the sections they hold, in place: what a rule passes
    as its params, so that changing one reruns nothing (the rules pass them on as
    resources)."""
    for path in OPERATIONAL:
        node = sections
        for key in path[:-1]:
            node = node.get(key) if isinstance(node, dict) else None
        if isinstance(node, dict):
            node.pop(path[-1], None)
    return sections


def label_settings(settings: Settings) -> dict:
    """The settings a label depends on, as plain data (``settings.as_dict``, the values
    and types of the config file): :data:`LABEL_SECTIONS` less time limits, size
    limits and caches (:data:`OPERATIONAL`: they decide whether CoACD may run, not
    what it makes)."""
    return operational_removed(settings.as_dict(*LABEL_SECTIONS))


def settings_key(settings: Settings) -> str:
    """A short hash (16 hex digits) of :func:`label_settings` as sorted JSON, less
    ``decompose.object`` (a label has it through the object's hulls: :func:`label_inputs`)."""
    sections = label_settings(settings)
    sections["decompose"].pop("object", None)
    blob = json.dumps(sections, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def file_key(path) -> str:
    """The content key of a file (sha256, 16 hex digits); ``missing`` if it cannot be
    read (or is None). Each file is hashed once per process while its size and
    modification time stay (a shard job keys one MANO model for all its samples)."""
    if path is None:
        return "missing"
    try:
        st = os.stat(path)
        return _file_key(os.fspath(path), st.st_mtime_ns, st.st_size)
    except OSError:
        return "missing"


@functools.lru_cache(maxsize=256)
def _file_key(path: str, mtime_ns: int, size: int) -> str:
    from forcelabel.meshes import object_key

    return object_key(path)


def label_inputs(sample, object_key: str, object_hulls, settings: Settings) -> str:
    """What the label of ``sample`` (a manifest Sample) is made from, as sorted JSON:
    the content keys of its hand mesh and labels, or for a hand given by MANO
    parameters (``sample.mano``) those parameters (exact) and the content keys of its
    template and MANO model files (the row's, or ``settings.hand.mano_path``); its
    object's key, the geometry digest of its hull file ``object_hulls``
    (:func:`forcelabel.labelling.hull_file.geometry_key`), side and pose (exact), and
    the label settings' key (:func:`settings_key` of ``settings``)."""
    from forcelabel.labelling.hull_file import geometry_key

    inputs = {
        "object": object_key,
        "object_hulls": geometry_key(object_hulls),
        "side": sample.side,
        "position": [float(v) for v in sample.position],
        "quaternion": [float(v) for v in sample.quaternion],
        "settings": settings_key(settings),
    }
    mano = getattr(sample, "mano", None)
    if mano is None:
        inputs.update(hand_mesh=file_key(sample.hand_mesh), hand_labels=file_key(sample.hand_labels))
    else:
        inputs["mano"] = {
            "global_orient": _numbers(mano.global_orient),
            "hand_pose": _numbers(mano.hand_pose),
            "transl": _numbers(mano.transl),
            "betas": _numbers(mano.betas),
            "v_template": None if mano.v_template is None else file_key(mano.v_template),
            "model": [file_key(f) for f in sample.hand_inputs(settings.hand.mano_path)
                      if f != mano.v_template],
        }
    return json.dumps(inputs, sort_keys=True)


def _numbers(values) -> list[float] | None:
    return None if values is None else [float(v) for v in values]
