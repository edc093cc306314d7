"""Phase 2, labelling: each grasp's contact forces, by physics simulation.

The stages, in the order a sample passes them (one module each, a pure core with its
file I/O at the edge; ``forcelabel <stage>`` runs each, the rules call those):

1. :mod:`~forcelabel.labelling.decompose`: the hand's 16 part hulls, the object's
   CoACD hulls (once per distinct object, cached);
2. :mod:`~forcelabel.labelling.scene`: one MuJoCo scene (MJCF) per sample;
3. :mod:`~forcelabel.labelling.sweep`: the coarse/fine damping-ratio sweep;
4. :mod:`~forcelabel.labelling.label`: the label frame, its contact labels, and the
   scene for the viewer that replays them;
5. :mod:`~forcelabel.labelling.shard`: the Parquet label shards;
   :mod:`~forcelabel.labelling.summary`: the run's summary.

Beside them: :mod:`~forcelabel.labelling.label_shard` (stages 1-5 for a shard's
samples in one process, the default execution), :mod:`~forcelabel.labelling.settings`
(the settings a label depends on) and :mod:`~forcelabel.labelling.retry` (forget
failed samples so that a rerun redoes them).
"""
