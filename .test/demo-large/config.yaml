# A training set that can teach (docs/training.md): 2 100 grasps of 60 distinct objects,
# ten shapes of each of the six families, each object turned about the vertical and
# tilted up to 60 degrees from upright (gravity stays -z), all three grasp kinds:
#
#   snakemake -j2 --configfile .test/demo-large/config.yaml         # label
#   snakemake -j2 train --configfile .test/demo-large/config.yaml   # and train
#
# Its labelling time on 2 cores is in docs/performance.md ("The larger training set").
results: results/demo-large
demo:
  n_grasps: 2100
  object_variants: 10
  tilt_deg: 60
train:
  validation_fraction: 0.1     # 5 of the 48 training objects (12 are held out), for the validation loss
  early_stopping_patience: 10  # epochs without a better validation loss; the best epoch's weights are kept
