"""Phase 1, datasets: where the samples come from.

- :mod:`~forcelabel.datasets.manifest`: the sample manifest (TSV or Parquet), read and
  validated, every problem listed;
- :mod:`~forcelabel.datasets.prepare`: stage 0, the prepared manifest (objects keyed by
  their mesh content), what every later stage reads;
- :mod:`~forcelabel.datasets.demo`: the built-in demo dataset (procedural hand, six
  object families, planned grasps).
"""
