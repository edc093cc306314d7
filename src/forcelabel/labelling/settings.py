"""What a label depends on: its settings, and the content of its inputs.

A label file records :func:`label_inputs`: the content keys of the hand mesh and its
part labels, the object's key (its mesh's content), the sample's side and pose, and
:func:`settings_key` of the config that made it. A shard job skips a sample whose
label file records the same (:mod:`forcelabel.labelling.label_shard`): a sample
whose hand mesh, labels, object, pose or settings changed is labelled again, and
only it; the per-sample rules rerun on the same changes by their inputs and params.
"""

from __future__ import annotations

import hashlib
import json

#: The config sections a label depends on (through any stage).
LABEL_SECTIONS = ("world", "hand", "decompose", "scene", "sweep", "label")
#: Settings that change how a stage runs, not what it writes.
OPERATIONAL = {
    ("decompose", "object", "timeout_s"),
    ("decompose", "object", "wall_timeout_s"),
    ("decompose", "object", "max_faces"),
    ("decompose", "object", "cache"),
}


def label_settings(config: dict) -> dict:
    """The settings a label depends on: :data:`LABEL_SECTIONS` less time limits, size
    limits and caches (:data:`OPERATIONAL`: they decide whether CoACD may run, not
    what it makes)."""
    sections = json.loads(json.dumps({s: config[s] for s in LABEL_SECTIONS}))
    for path in OPERATIONAL:
        node = sections
        for key in path[:-1]:
            node = node[key]
        node.pop(path[-1], None)
    return sections


def settings_key(config: dict) -> str:
    """A short hash of :func:`label_settings`."""
    blob = json.dumps(label_settings(config), sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def file_key(path) -> str:
    """The content key of a file (sha256, 16 hex digits); ``missing`` if it cannot be read."""
    from forcelabel.meshes import object_key

    try:
        return object_key(path)
    except OSError:
        return "missing"


def label_inputs(sample, object_key: str, config: dict) -> str:
    """What the label of ``sample`` (a manifest Sample) is made from, as sorted JSON:
    the content keys of its hand mesh and labels, its object's key, side and pose
    (exact), and the label settings' key."""
    return json.dumps(
        {
            "hand_mesh": file_key(sample.hand_mesh),
            "hand_labels": file_key(sample.hand_labels),
            "object": object_key,
            "side": sample.side,
            "position": [float(v) for v in sample.position],
            "quaternion": [float(v) for v in sample.quaternion],
            "settings": settings_key(config),
        },
        sort_keys=True,
    )
