"""forcelabel: label hand-object grasps with contact forces by physics simulation.

The code is laid out by the data's way through the project, a package per phase;
no module imports one of a later phase (tested):

- shared plumbing: :mod:`forcelabel.config` (the validated configuration),
  :mod:`forcelabel.files` (atomic writes, ``.npz``, locks),
  :mod:`forcelabel.failures` (per-sample failure records), :mod:`forcelabel.tables`
  (Parquet tables), :mod:`forcelabel.meshes` (mesh reading, checks, mirroring),
  :mod:`forcelabel.cliargs`;
- :mod:`forcelabel.hand`: the hand models (procedural, MANO) and their kinematics;
- :mod:`forcelabel.datasets`: the manifest, its preparation, the demo dataset;
- :mod:`forcelabel.labelling`: decomposition, scene, sweep, label, shards;
- :mod:`forcelabel.learning`: per-point maps, the training dataset, the model,
  training, evaluation, prediction;
- :mod:`forcelabel.generation`: grasps generated from the predicted maps;
- :mod:`forcelabel.scoring`: the field's grasp metrics;
- :mod:`forcelabel.report`: the report of a run;
- :mod:`forcelabel.cli`: the ``forcelabel`` command, assembled from each phase's
  ``cli`` module; :mod:`forcelabel.api`: the Python API, :func:`label_sample`
  (``forcelabel.label_sample``, imported when first used).
"""

from forcelabel.version import __version__

__all__ = ["Label", "__version__", "label_sample"]


def __getattr__(name: str):
    """``forcelabel.label_sample`` and ``forcelabel.Label`` (:mod:`forcelabel.api`),
    imported on first use so that ``import forcelabel`` stays light."""
    if name in ("label_sample", "Label"):
        from forcelabel import api

        return getattr(api, name)
    raise AttributeError(f"module 'forcelabel' has no attribute {name!r}")
