# CI's small dataset: two object meshes (a can and a box) and three grasps of each
# (power, precision, weak), with a reduced sweep so that a real run takes a minute.
# Paths are relative to the repository root (where snakemake runs).
dataset: .test/two-meshes/data/manifest.tsv
# a job per sample and stage, so that CI's dry-run and the workflow tests see every
# stage's rule; the tests run the default shard jobs on it too
execution:
  jobs: sample
results: .test/two-meshes/results
scene:
  duration_s: 0.3
sweep:
  coarse: {n: 5, log_r_min: -3.0, log_r_max: 3.0}
  fine: {n: 4, low_end_factor: 0.1, high_end_factor: 1.2}
shard:
  samples_per_shard: 4
