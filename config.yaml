# forcelabel configuration. Every number of the method (docs/method.md) lives here, with the
# method's value as its default; workflow/schemas/config.schema.yaml validates this file
# (types, ranges, defaults) before any job starts. Units are in the key names.

# Where the samples come from: "demo" builds the bundled demo dataset (results/demo/)
# as the first step; any other value is the path of a sample manifest (TSV or Parquet,
# see docs/input.md), or of a GRAB or HO-3D root, imported first (see "import").
dataset: demo

# Where everything is written.
results: results

# How the work is cut into Snakemake jobs: "shard" (one job per shard of
# shard.samples_per_shard samples runs every per-sample stage of its samples in one
# process: no process start per stage, a small DAG; docs/scaling.md) or
# "sample" (a job per sample and stage, each with its own log and benchmark: the
# finest view, slower by a process start per stage). Both give the same bytes.
execution:
  jobs: shard
  idle_helper: false  # true (Linux): a shard job's other stages run beside its sweeps on a thread of the idle class; only where the job has its cores to itself

# The world (docs/method.md 1).
world:
  gravity_m_s2: [0.0, 0.0, -9.81]

# The hand (docs/method.md 1, 10).
hand:
  model: procedural          # procedural (built in, licence-free) | mano
  mano_path: null            # folder with the user's own MANO_RIGHT.pkl / MANO_LEFT.pkl
  n_parts: 16
  # The built-in procedural hand: adult proportions (docs/method.md 10), metres.
  procedural:
    palm_length_m: 0.100
    palm_width_m: 0.085
    palm_thickness_m: 0.027
    # proximal, middle, distal phalanx lengths
    index_m: [0.040, 0.022, 0.016]
    middle_m: [0.045, 0.026, 0.017]
    ring_m: [0.041, 0.026, 0.017]
    pinky_m: [0.033, 0.018, 0.016]
    # metacarpal, proximal, distal
    thumb_m: [0.046, 0.032, 0.024]
    finger_thickness_base_m: 0.019
    finger_thickness_tip_m: 0.015
    # joint limits, degrees
    flexion_deg: [0.0, 90.0]
    abduction_deg: [-15.0, 15.0]
    thumb_base_deg: [-30.0, 60.0]

# Convex decomposition (docs/method.md 2).
decompose:
  hand:
    min_part_vertices: 4     # a part with fewer vertices has no hull: reported
  object:
    threshold: 0.05          # CoACD concavity threshold
    seed: 0
    max_convex_hull: -1      # -1: no limit
    preprocess_resolution: 50     # CoACD's surface rebuild (open meshes); at least 5
    resolution: 2000
    mcts_nodes: 20
    mcts_iterations: 150
    mcts_max_depth: 3
    merge: true
    decimate: false
    max_ch_vertex: 256
    timeout_s: 600           # CoACD's time limit, CPU seconds of its process (load-independent)
    wall_timeout_s: 7200     # and a wall-clock backstop (null: none)
    max_faces: 200000        # larger object meshes are refused (simplify them first)
    min_thickness_m: 1.0e-5  # a flatter object mesh (along its thinnest axis) has no volume: refused
    cache: null              # hulls by mesh content; null: <results>/cache/coacd. Share one between datasets
    accuracy:                # the hulls' error against the mesh, a length (docs/method.md 2)
      max_error_m: 0.0015    # (solimp width - margin) / 2: a contact at the margin then lies within half the width of the mesh; above it, CoACD runs again at the finer thresholds (null: once)
      finer_thresholds: [0.03, 0.02]
      quantile: 1.0          # of the distances over the surfaces (1: the largest; lower leaves slivers out)
      n_points: 10000        # drawn over the mesh's and over the hulls' surfaces
  object_mass_kg: 1.0        # uniform density over the hulls

# The MuJoCo scene (docs/method.md 3).
scene:
  timestep_s: 0.001
  duration_s: 1.0
  solimp: [0.7, 0.9, 0.006, 0.5, 2.0]   # d0, dwidth, width (m), midpoint, power
  margin_m: 0.003                       # on the hand geoms: MuJoCo adds the two geoms' margins
  friction: [1.0, 0.5, 0.01]            # tangential, torsional, rolling
  condim: 3                             # MuJoCo's default; 4 or 6 add contact torques (stored)
  solref_timeconst_s: 0.02
  free_joint_damping: 1.0               # N s/m on the object's translation (its free fall: 3.61 m in 1 s)
  free_joint_angular_damping: 0.0       # N m s/rad on its rotation (1 would hold objects against gravity's torque)
  max_hull_vertices: 1024               # larger hand or object hulls are reduced before MuJoCo sees them

# The damping-ratio sweep (docs/method.md 4).
sweep:
  coarse:
    n: 25
    log_r_min: -3.0
    log_r_max: 3.0
  fine:
    n: 20
    low_end_factor: 0.1      # r'_min = 0.1 r_i0 when i0 is the first coarse value
    high_end_factor: 1.2     # r'_max = 1.2 r_i0 when i0 is the last coarse value
  backend: cpu               # cpu: mujoco.batch, float64; warp: MuJoCo Warp searches many samples at once
                             # (float32), each chosen r simulated again on the CPU for its label (docs/scaling.md)
  warp:                      # how the warp backend runs (none of it changes a label)
    device: null             # a Warp device ("cuda:0", "cpu"); null: the GPU where Warp sees one, else the CPU
    tile_samples: 64         # K samples' scenes side by side in one Warp model
    tile_gap_m: 0.5          # free space between two tiles
    contacts_per_sample: 128 # contact room per sample and world (more raises, naming this key)
    max_geom_pairs: 50000000 # fewer samples in a tile whose geoms would make more pairs (MuJoCo Warp lists
                             # every pair as it builds the model: about 150 bytes of memory each)
    cpu_candidates: 3        # Warp's best fine candidates simulated again on the CPU; the least displaced labels

# The label (docs/method.md 5).
label:
  d_th_m: 0.05               # displacement threshold for the label frame and 'stable'
  weight_scale_m: 0.05       # weight = min(1, weight_scale_m / displacement)

# Label-sanity flags (samples table `flags`): a labelled sample whose start or forces
# say its label is likely wrong is flagged, and training drops it (train.drop_flagged).
# Changing a threshold re-flags the shards; it relabels nothing.
sanity:
  max_penetration_m: 0.01        # deepest hand vertex inside the object mesh at the start
  max_hull_penetration_m: 0.01   # deepest hand-object hull overlap at the first frame (as simulated)
  max_normal_force_ratio: 10.0   # sum of the label's normal forces over m |g|
  object_size_m: [0.005, 1.5]    # the object's largest extent (a mesh in mm is 1000x too big)
  hand_size_m: [0.05, 0.5]       # the hand's largest extent

# `forcelabel validate`'s warnings (they fail nothing).
validate:
  object_size_m: [0.01, 0.5]     # warn outside: the object's largest extent (a mesh in mm is 1000x too big)
  hand_size_m: [0.01, 0.5]       # warn outside: the hand's largest extent
  touch_margins: 3.0             # warn when the hand's least distance to the object exceeds this many scene.margin_m
  touch_points: 2000             # hand vertices whose distance is measured

# Parquet label shards.
shard:
  samples_per_shard: 64
  max_shards: 2000           # past 2000 x 64 samples shards grow instead (a dry-run of 10^6 samples stays quick)
  keep_scenes: true          # keep results/scenes/{sample}/ (MJCF + meshes) for the viewer
  keep_intermediate: false   # keep hulls, trajectories and per-sample labels

# The label report (results/report/, docs/method.md 6).
report:
  gallery_size: 8            # samples in the gallery, half of them unstable (Fig. 6)
  sweep_samples: 4           # samples whose damping-ratio sweep is drawn
  bin_width_cm: 10.0         # displacement histogram (Fig. 5): bin width ...
  max_displacement_cm: 400.0 # ... and last edge; larger values count in the last bin
  arrow_size_fraction: 0.5   # gallery arrows, per sample: the largest contact force is this part of the object's size
  gravity_max_fraction: 1.0  # gravity's arrow at that scale, shortened to at most this part of the object's size
  gallery_thumbnail_px: 400  # a panel's width in gallery.png (each panel's own PNG is 800 px)
  view_px: 720               # the 3-D pages' canvas, px square
  view_distance_sizes: 4.0   # forcelabel view: the camera this many object sizes from its centre of mass
  view_arrow_width_m: 0.003  # forcelabel view: the force arrows' width (MuJoCo's own: 9 mm on the demo)
  view_object_alpha: 0.45    # forcelabel view: the object see-through, the arrows into it visible
  view_arrow_rgba: [0.9, 0.1, 0.1, 1.0]   # forcelabel view: the force arrows' colour (MuJoCo's own is pale cyan)
  dpi: 100

# Per-point training maps (docs/method.md 7).
points:
  n_points: 2048
  normal_weight: 0.1         # w of the normal-fixed distance
  contact_threshold: 0.5     # C_th
  seed: 0                    # surface points of sample s drawn from (seed, sample_id)
  patch_radius_m: 0.01       # an empty affinity set's force spread over the contact points this near
  # the contact-map function, ContactGen's capsule: along the object point's outward
  # normal from top (outside) to bottom (inside); C = clip(radius / distance, 0, 1)
  contact: {capsule_top_m: 0.0005, capsule_bottom_m: -0.0015, capsule_radius_m: 0.003}
  hand_samples: 50000        # hand surface samples for the nearest-point search
  exact_within_m: 0.01       # nearest hand point exact for object points this near

# Training the cVAE (docs/method.md 8).
train:
  epochs: 100
  learning_rate: 0.01
  lr_schedule: cosine        # from learning_rate down to lr_final_fraction of it at the end
  lr_final_fraction: 0.01    # (constant: learning_rate throughout)
  batch_size: 64
  w_rec: 1.0
  w_stability: 2.0
  friction_mu: 1.0
  friction_cone: box         # the appendix's: mu F (gamma b + delta t), gamma, delta in [-1, 1] (disk: a circle)
  force_classes: 16          # s: class 0 (no force), s - 2 geometric intervals, one class above
  force_edges: fitted        # fitted to the training split's forces: log F ~ N(mu, sigma) over
  force_edges_sigmas: 3.0    #   [mu - 3 sigma, mu + 3 sigma]; fixed: force_fixed_edges_n
  force_fixed_edges_n: [0.002, 5.0]
  seed: 0
  kl_min: 1.0e-7             # KL weight linear from kl_min to kl_max over the steps
  kl_max: 0.05               # (ContactGen's annealing); robust KL sqrt(1 + KL^2) - 1
  robust_kl: true
  kl_floor_nats: 0.0         # each cVAE's KL counts as at least this (free bits; 0: off)
  w_part: 0.5                # part and force terms inside the reconstruction loss
  w_force: 1.0
  w_part_force: 1.0          # inside the force term: L1 of each part's summed force / m|g|
  contact_weight: 5.0        # a point weighs 1 + contact_weight * C_i (ContactGen's)
  stability_iterations: 50   # friction-cone solve of the stability loss
  test_fraction: 0.2         # objects held out (split by object id, split_seed)
  split_seed: 0
  test_objects: null         # or the held-out object ids by name
  validation_fraction: 0.0   # of the training objects, kept out for the validation losses (0: none)
  early_stopping_patience: null  # epochs without a better validation loss before stopping; best weights kept
  early_stopping_min_delta: 0.0  # (null: every epoch, the last weights)
  rotation: tilt             # augmentation: a turn about gravity and a tilt, gravity turned with it (the authors'); "vertical": the turn alone; "none": off
  rotation_deg: 180.0        # the turn's largest angle either way
  tilt_deg: 45.0             # the tilt's largest angle (the authors' 45)
  grad_clip: 10.0
  weight_decay: 5.0e-4       # Adam's L2 penalty (ContactGen's reg_coef)
  eval_draws: 5              # latent draws per held-out sample in the evaluation
  drop_flagged: true         # leave the samples the sanity checks flagged out of training
  model:
    hidden: 32               # point feature channels (ContactGen: 64)
    latent: 16               # latent size of each cVAE (ContactGen: 16)
    neurons: 128             # width of the latent heads (ContactGen: 256)
    sa_points: [512, 128]    # PointNet++ set abstraction: points kept per level,
    sa_radius_m: [0.02, 0.04]  # ball radius (m) and
    sa_neighbours: [32, 32]  # neighbours grouped per point

# How `snakemake train` judges the model on the held-out objects (docs/method.md 8).
evaluate:
  targets:                             # eval.json "targets", each met or not
    contact_error_below_zero_map: 0.3    # contact-map error at least 30 % below the all-zero map's
    part_accuracy_above_majority: 0.25   # part accuracy 25 points above the majority part's
    part_force_error_below_average: 0.15 # part-force error 15 % below the average predictor's, and below no force's
  reference_grasps: 32                 # each held-out map also against up to 32 other grasps of its object (what the labels allow)
  tilt_deg: 0.0                        # also judge the held-out samples turned whole, gravity with them, tilted up to this
  collapse_nats: 0.5                   # a latent whose held-out KL is under this is said to have collapsed (eval.json "collapsed")

# The field's grasp metrics (docs/method.md 9), of the dataset's grasps and of generated ones.
metrics:
  sd:                        # simulation displacement, the field's protocol (PyBullet)
    object_mass_kg: 1.0
    lateral_friction: 3.0    # hand and object
    hand_restitution: 0.0
    object_restitution: 0.5
    timestep_s: 0.004166666666666667   # 1/240 s
    steps: 35
    gravity_m_s2: [0.0, 0.0, -9.8]
    stable_cm: 2.0           # the share of grasps under this displacement
  low_pd_cm: 0.5             # SD also over the grasps whose PD is under this (sets compared at low penetration)
  iv_voxel_m: 0.005          # IV's voxel protocol: the object's surface voxels inside the hand
  iv_voxel_max_extent_m: 1.5 # no voxel IV of a wider object (a mesh in mm: about a minute and 3.5 GB)
  contact_distance_m: 0.005  # CR: a hand vertex this near the object's surface, or inside it
  diversity: {clusters: 20, seed: 0}   # k-means of the 21 hand joints, whitened
  published_sd_cm:           # mean, std: printed beside ours
    GrabNet (GRAB): [1.02, 2.07]
    ContactGen (GRAB): [2.32, 3.47]
    the paper (GRAB): [0.61, 1.37]

# Optimising a hand pose to predicted maps (docs/method.md 8b): `snakemake -j2 optimise`.
optimise:
  n_keypoints: 5
  init_iterations: 200
  init_learning_rate: 0.05
  iterations: 1000
  learning_rate: 0.005
  w_c: 0.1
  w_pene: 0.5
  w_pene_sweep: []           # each method again at each of these penetration weights: SD against PD and IV (e.g. [0.5, 1, 3, 10])
  w_pene_hand: 0.1           # ours: hand vertices under the object's surface (0: the method's terms alone; chosen by the oracle)
  nearest_every: 10          # ... each vertex's nearest object point found again every this many steps,
  nearest_margin_m: 0.01     # ... for the vertices then this near the object
  w_kp: 0.2
  w_reg: 0.01
  target_offset_m: 0.005     # a keypoint's target: this far outside the surface, against its force
  penetration_tolerance_m: 0.001   # object points deeper than this inside the hand are penalised
  penetration_pairs: least   # ... at the part they are deepest in (every: each (point, part) pair, the authors')
  cluster_distance_m: 0.02   # a part's contact points linked within this (normal-fixed) are one cluster
  cluster_linkage: single    # ... by single linkage (average: the method's authors' code, cut at 8 cm)
  cluster_min_points: 0      # ... a part with fewer contact points is one cluster (the authors': 10)
  keypoint_contact_threshold: null   # the keypoints' contact set C_i above this (null: points.contact_threshold; the authors': 0.11)
  contact_term: contact      # force_aware's contact term weighs C_i (contact), or C_i F_i / mean F (force: the force map counts there too)
  keypoint_weights: force    # a chosen part's weight: its force share (force), or 1 each, the palm palm_weight (uniform: the authors')
  palm_weight: 0.4
  rotations: 5               # random rotations of each test object (gravity stays -z) ...
  max_tilt_deg: null         # ... uniform (null), or turned and tilted at most this from upright
  draws: 4                   # ... and latent draws of each: 20 grasps an object and method
  batch_size: 20             # grasps optimised together (the paper's batches of 20)
  seed: 0
  objects: null              # dataset object ids (null: the training split's held-out objects)
  meshes: []                 # more objects by mesh path (own frame, m; the stem is the id)

# The dataset importers (docs/datasets.md): forcelabel import
# grab | ho3d | dexycb | oakink | arctic, or dataset: such a root (hand.mano_path: your MANO folder).
import:
  grab:
    frame_stride: 10         # every 10th single-hand frame of a sequence (the appendix's)
    keep_body_contact: false # drop frames where another body part touches the object too
    gravity: [0.0, 0.0, -1.0]  # GRAB's world is z up
    splits: [train, val, test] # GRAB's split by object (test: mug, wineglass, camera, ...)
  ho3d:
    frame_stride: 1
    gravity_camera: [0.0, -1.0, 0.0]  # in HO-3D's OpenGL camera frame (y up): the camera's down
    subsets: [train]         # evaluation frames carry no hand pose
    ycb_path: null           # YCB models folder (models/<name>/textured_simple.obj)
  oakink:                    # OakInk-Image's frames and OakInk-Shape's grasps
    gravity: [0.0, 0.0, -1.0]  # OakInk-Shape: gravity in the object's canonical frame (none stated)
    virtual: false           # also the grasps transferred to its virtual objects
    gravity_world: [0.0, 0.0, -1.0]  # OakInk-Image's frames: gravity in its capture world (none stated)
    image_split: split0      # the toolkit's OakInk-Image split files the rows' splits follow
  arctic:                    # ARCTIC's single-hand frames, each object frozen at its articulation
    frame_stride: 10
    trim_frames: 10          # the first and last frames left out (as the toolkit's images)
    contact_distance_m: 0.005  # a hand touches within this; kept where exactly one hand does
    angle_step_deg: 1.0      # articulation rounded to this, so frames share frozen meshes
    gravity: [0.0, 0.0, -1.0]  # in the motion-capture world (ARCTIC states none: z taken as up)
    protocol: p1             # the splits_json/protocol_<p>.json of the rows' splits
  dexycb:
    frames: grasp            # each sequence's grasp frame (its last frame index divisible by 4), or all
    frame_stride: 1          # with frames: all, every n-th frame
    split: s0                # the toolkit's setup: s0 seen subjects, s1 unseen subjects, s3 unseen objects
    gravity_from_apriltag: true        # gravity: -z of the AprilTag on the table (else gravity_camera)
    gravity_camera: [0.0, 1.0, 0.0]    # in the master camera's frame (y down)

# The built-in demo dataset (docs/method.md 10).
demo:
  seed: 0
  n_grasps: 48
  squeeze_m: [0.004, 0.005]  # soft tissue: each touching segment pressed in by a depth drawn from this
  standoff_m: 0.01           # palm placed this far from the surface along the approach
  tilt_deg: 0                # objects tilted from upright by up to this (degrees; 0: only turned about the vertical)
  object_variants: 1         # shapes per object family: 1, the six objects; v, 6 v objects
  variant_scale: [0.8, 1.25] # a variant's dimensions scaled by factors drawn from this
  objects: null              # only these objects' grasps (ids: mug, ball_v04, ...), each as in the whole set; null: all
  train_epochs: 30           # `snakemake train` on the demo trains this many (null: train.epochs)

# `forcelabel plan`: grasps of your own object meshes (docs/datasets.md),
# planned as the demo's are, on a signed distance grid of each mesh.
plan:
  per_object: 12             # grasps per mesh (--per-object)
  squeeze_m: [0.004, 0.005]  # soft tissue: each touching segment pressed in by a depth drawn from this
  standoff_m: 0.01           # palm placed this far from the surface along the approach
  offset_m: 0.05             # the object's centre moved up to this far from the origin in x and y
  sdf:
    spacing_m: 0.001         # grid step of the signed distance
    padding_m: 0.02          # the grid reaches this far beyond the mesh's bounds
    band_m: 0.004            # exact distance within this of the surface
    max_nodes: 4000000       # a bigger grid is coarsened until it has at most this many nodes

# What each rule's job asks a scheduler for (docs/scaling.md): its threads, and
# the peak memory (mem_mb, MB) and wall seconds (s) of one job as the rules'
# benchmarks (results/benchmarks/) measured them on a 2-core x86_64 machine, plus
# what grows with the job's work (forcelabel.resources says which work), all times
# margin. A SLURM job over its memory or time is killed (and resumes when rerun):
# raise margin for slower nodes.
resources:
  margin: 2.0                # measured memory and time are multiplied by this
  min_runtime_min: 5         # the least time a job asks for, minutes
  threads: 2                 # threads of demo, sweep, label_shard, train_model, evaluate_model, grasp_metrics, optimise_object, optimise_metrics
  train_gpus: 0              # GPUs the train_model job asks for (0: none)
  sweep_gpus: 1              # with sweep.backend: warp, GPUs each sweep or label_shard job asks for (cpu: none)
  # a GRAB or HO-3D import reads every sequence once: about 0.1 CPU s a kept frame (bench/import_speed.py),
  # so an hour bounds GRAB's full release at its stride of 10; its frames are unknown before it runs
  import_dataset: {mem_mb: 2000, s: 3600.0}
  demo: {mem_mb: 1000, s: 5.0, cpu_s_per_sample: 3.0}   # CPU seconds per grasp planned; 2 worker processes
  prepare_manifest: {mem_mb: 150, s: 2.0, s_per_sample: 0.0005}
  decompose_object: {mem_mb: 300, s: 20.0}   # CoACD; the job adds decompose.object.timeout_s
  decompose_hand: {mem_mb: 250, s: 3.0}
  scene: {mem_mb: 250, s: 3.0}
  # CPU seconds per 1000 simulated steps: a sweep runs (coarse.n + fine.n) duration_s / timestep_s
  sweep: {mem_mb: 250, s: 2.5, cpu_s_per_kstep: 0.036}
  label: {mem_mb: 200, s: 2.0}
  shard: {mem_mb: 150, s: 2.0, s_per_sample: 0.02}   # per sample of the shard
  label_shard: {mem_mb: 350, s: 3.0, s_per_sample: 0.55, cpu_s_per_kstep: 0.036}
  summary: {mem_mb: 150, mb_per_sample: 0.012, s: 3.0, s_per_sample: 0.0002}   # per sample of the dataset
  report: {mem_mb: 500, mb_per_sample: 0.028, s: 10.0, s_per_sample: 0.004}   # 800 px panels and 3-D pages: 494 MB on the demo
  points: {mem_mb: 600, s: 3.0, s_per_kpoint: 0.7}   # per 1000 points of each sample
  train_model: {mem_mb: 500, mb_per_batch_kpoint: 35.0, s: 10.0, cpu_s_per_kpoint_epoch: 0.13}
  evaluate_model: {mem_mb: 500, mb_per_batch_kpoint: 2.0, s: 5.0, cpu_s_per_kpoint_draw: 0.05}
  model_report: {mem_mb: 700, s: 15.0}   # the model, four held-out samples' maps, two figures
  # CPU seconds per grasp (bench/grasp_metrics.py: SD, PD and CR, both IVs on one core)
  grasp_metrics: {mem_mb: 550, s: 2.0, cpu_s_per_sample: 1.36}   # per grasp of the shard
  grasp_metrics_summary: {mem_mb: 200, mb_per_sample: 0.01, s: 2.0, s_per_sample: 0.001}
  # an object's grasps by both methods: CPU seconds per 1000 optimisation steps (init_iterations + iterations)
  # of a batch and of each grasp in it (bench/optimise.py: batches of 2 and 20), then each grasp's labelling sweep
  optimise_object: {mem_mb: 520, mb_per_batch_grasp: 7.0, s: 10.0, cpu_s_per_batch_kiteration: 112.0, cpu_s_per_grasp_kiteration: 6.25, cpu_s_per_kstep: 0.036}
  optimise_metrics: {mem_mb: 550, s: 2.0, cpu_s_per_sample: 1.36}   # per grasp of the object and method
  optimise_summary: {mem_mb: 200, s: 2.5, s_per_sample: 0.001}   # per generated grasp of the method
  optimise_report: {mem_mb: 300, mb_per_sample: 0.028, s: 5.0, s_per_sample: 0.004}
