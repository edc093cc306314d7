"""forcelabel: label hand-object grasps with contact forces by physics simulation.

The pipeline's stages, in order, each a module with a pure core and its file I/O at
the edge:

- :mod:`forcelabel.hand`       the hand models (procedural, MANO) and their kinematics
- :mod:`forcelabel.manifest`   the sample manifest: reading and validation
- :mod:`forcelabel.demo`       the built-in demo dataset
- :mod:`forcelabel.decompose`  convex decomposition of hand parts and objects (CoACD)
- :mod:`forcelabel.scene`      one MJCF scene per sample, built with ``MjSpec``
- :mod:`forcelabel.sweep`      the coarse/fine damping-ratio sweep, run in parallel
- :mod:`forcelabel.select`     the label frame and the contact labels
- :mod:`forcelabel.shard`      Parquet label shards and the run summary
"""

__version__ = "0.1.0"
