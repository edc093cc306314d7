"""Stage 0, the dataset: where the samples come from (docs/datasets.md, docs/input.md).

- :mod:`~forcelabel.datasets.manifest`: the sample manifest (TSV or Parquet), read and
  validated, every problem listed;
- :mod:`~forcelabel.datasets.prepare`: rule ``prepare_manifest``, the prepared manifest
  (objects keyed by their mesh content), what every later stage reads;
- :mod:`~forcelabel.datasets.demo`: rule ``demo``, the built-in demo dataset (procedural
  hand, six object families, planned grasps);
- :mod:`~forcelabel.datasets.plan`: ``forcelabel plan``, grasps of the user's own
  meshes by the demo's planner, on the signed distance grid of
  :mod:`~forcelabel.datasets.sdf`;
- :mod:`~forcelabel.datasets.grab`, :mod:`~forcelabel.datasets.ho3d`: rule
  ``import_dataset`` (``forcelabel import``), a GRAB or HO-3D download as a manifest
  of MANO hands, with what they share in :mod:`~forcelabel.datasets.importing`;
  :mod:`~forcelabel.datasets.kind` tells the workflow which kind of dataset
  ``dataset:`` names.
"""
