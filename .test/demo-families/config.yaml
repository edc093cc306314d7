# The demo at a size to learn from: 360 grasps of 36 distinct objects, six shapes of
# each of the six families (docs/training.md), for the held-out evaluation:
#
#   snakemake -j2 train --configfile .test/demo-families/config.yaml
#
# 31 minutes on 2 cores from a fresh clone: 13 to label (CoACD for 30 new objects,
# 360 samples, their maps), 17 to train (30 epochs of 35 s) and evaluate.
results: results/demo-families
demo:
  n_grasps: 360
  object_variants: 6
