"""forcelabel: label hand-object grasps with contact forces by physics simulation.

The code is laid out by the data's way through the project, a package per phase;
no module imports one of a later phase (tested):

- shared plumbing: :mod:`forcelabel.config` (the validated configuration),
  :mod:`forcelabel.io` (atomic writes, failure records), :mod:`forcelabel.meshes`
  (mesh reading, checks, mirroring), :mod:`forcelabel.cliargs`;
- :mod:`forcelabel.hand`: the hand models (procedural, MANO) and their kinematics;
- :mod:`forcelabel.datasets`: the manifest, its preparation, the demo dataset;
- :mod:`forcelabel.labelling`: decomposition, scene, sweep, label, shards;
- :mod:`forcelabel.learning`: per-point maps, the training dataset, the model,
  training, evaluation, prediction;
- :mod:`forcelabel.generation`: grasps generated from the predicted maps;
- :mod:`forcelabel.scoring`: the field's grasp metrics;
- :mod:`forcelabel.report`: the report of a run;
- :mod:`forcelabel.cli`: the ``forcelabel`` command, assembled from each phase's
  ``cli`` module.
"""

__version__ = "0.1.0"
