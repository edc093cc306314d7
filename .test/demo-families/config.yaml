# The demo at a size to learn from: 360 grasps of 36 distinct objects, six shapes of
# each of the six families (README "Training"), for the held-out evaluation:
#
#   snakemake -j2 train --configfile .test/demo-families/config.yaml
#
# About 25 minutes on 2 cores: CoACD for 30 new objects, 360 samples, 30 epochs.
results: results/demo-families
demo:
  n_grasps: 360
  object_variants: 6
