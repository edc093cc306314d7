"""The settings a label depends on, and their key.

A label file records :func:`settings_key` of the config that made it, so that a shard
job skips the samples labelled alike (:mod:`forcelabel.labelling.label_shard`) and the
per-sample rules rerun when a setting that changes the label changes.
"""

from __future__ import annotations

import hashlib
import json

#: The config sections a label depends on (through any stage).
LABEL_SECTIONS = ("world", "hand", "decompose", "scene", "sweep", "label")
#: Settings that change how a stage runs, not what it writes.
OPERATIONAL = {("decompose", "object", "timeout_s"), ("decompose", "object", "cache")}


def label_settings(config: dict) -> dict:
    """The settings a label depends on: :data:`LABEL_SECTIONS` less time limits and caches."""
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
