"""Phase 2, labelling: each grasp's contact forces, by physics simulation.

The stages, in the order a sample passes them (a pure core with its file I/O at the
edge; ``forcelabel <stage>`` runs each, the rules call those; numbers and names as
in docs/development.md):

1. decompose: :mod:`~forcelabel.labelling.decompose_object` (the object's CoACD
   hulls, once per distinct object, cached; CoACD's arguments and its child process
   in :mod:`~forcelabel.labelling.coacd_run`) and
   :mod:`~forcelabel.labelling.decompose_hand` (the hand's 16 part hulls); the hull
   type and geometry in :mod:`~forcelabel.labelling.hulls`, the hull file in
   :mod:`~forcelabel.labelling.hull_file`;
2. scene: :mod:`~forcelabel.labelling.scene`, one MuJoCo scene (MJCF) per sample;
3. sweep: :mod:`~forcelabel.labelling.sweep`, the coarse/fine damping-ratio sweep;
4. label: :mod:`~forcelabel.labelling.label`, the label frame, its contact labels,
   and the scene for the viewer that replays them;
5. shard: :mod:`~forcelabel.labelling.shard`, the Parquet label shards
   (:mod:`~forcelabel.labelling.label_shard`: stages 1-5 for a shard's samples in
   one process, the default execution); :mod:`~forcelabel.labelling.summary`, the
   run's summary.

Beside them: :mod:`~forcelabel.labelling.paths` (each sample's files under the
results folder), :mod:`~forcelabel.labelling.settings` (what a label depends on),
:mod:`~forcelabel.labelling.sanity` (the label-sanity measures and flags) and
:mod:`~forcelabel.labelling.retry` (forget failed samples so that a rerun redoes
them).
"""
