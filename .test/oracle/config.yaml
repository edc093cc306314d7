# The oracle benchmark's grasps (bench/oracle.py, docs/generation.md): the larger set's
# (.test/demo-large) twelve held-out objects and their 420 grasps alone, each grasp, sample
# id and label the same as in the whole set, so that the oracle runs in minutes without the
# whole set's labels:
#
#   snakemake -j2 all all_points --configfile .test/oracle/config.yaml   # label, score, the maps
#   python bench/oracle.py --results results/oracle --config .test/oracle/config.yaml
#
# The twelve are the larger set's held-out draw (train.test_fraction 0.2, split_seed 0 over
# its 60 objects); train.test_objects names them here, as there are no others to draw from.
results: results/oracle
demo:
  n_grasps: 2100
  object_variants: 10
  tilt_deg: 60
  objects: &held_out [ball_v02, ball_v04, ball_v08, bottle, bottle_v06, bowl, bowl_v07, box_v04, can_v02,
                      mug_v01, mug_v02, mug_v07]
train:
  test_objects: *held_out
