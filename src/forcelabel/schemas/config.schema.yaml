$schema: "https://json-schema.org/draft/2020-12/schema"
description: >
  forcelabel's configuration. Every number of the method (docs/method.md) with its value as
  the default; config.yaml repeats them so that a user sees and edits every one.
type: object
additionalProperties: false

definitions:
  positive: {type: number, exclusiveMinimum: 0}
  nonneg: {type: number, minimum: 0}
  count: {type: integer, minimum: 1}
  length3:
    type: array
    items: {type: number, exclusiveMinimum: 0}
    minItems: 3
    maxItems: 3
  range_deg:
    type: array
    items: {type: number, minimum: -180, maximum: 180}
    minItems: 2
    maxItems: 2

properties:
  dataset:
    type: string
    default: demo
    description: >
      "demo" for the bundled demo dataset, else the path of a sample manifest, of a
      GRAB root or of an HO-3D root (imported first; hand.mano_path names MANO)
  results:
    type: string
    default: results
    description: output folder

  execution:
    type: object
    additionalProperties: false
    default: {}
    properties:
      jobs:
        type: string
        enum: [shard, sample]
        default: shard
        description: >
          shard: one job per shard runs every per-sample stage of its samples in one
          process (the fast way, any dataset size); sample: a Snakemake job per
          sample and stage (a log and benchmark per stage)
      idle_helper:
        type: boolean
        default: false
        description: >
          true: in a shard job, a helper thread of Linux's idle scheduling class makes the
          next sample's hand hulls and scene and labels the one before while a sweep runs
          (5-10 % less time where the job has its cores to itself; the same bytes). It
          takes only cores nothing else wants, so where other programs hold the cores it
          all but stops, and the job with it: leave it off on shared machines

  world:
    type: object
    additionalProperties: false
    default: {}
    properties:
      gravity_m_s2:
        type: array
        items: {type: number}
        minItems: 3
        maxItems: 3
        default: [0.0, 0.0, -9.81]

  hand:
    type: object
    additionalProperties: false
    default: {}
    properties:
      model: {type: string, enum: [procedural, mano], default: procedural}
      mano_path: {type: ["string", "null"], default: null}
      n_parts: {type: integer, const: 16, default: 16}
      procedural:
        type: object
        additionalProperties: false
        default: {}
        properties:
          palm_length_m: {$ref: "#/definitions/positive", default: 0.100}
          palm_width_m: {$ref: "#/definitions/positive", default: 0.085}
          palm_thickness_m: {$ref: "#/definitions/positive", default: 0.027}
          index_m: {$ref: "#/definitions/length3", default: [0.040, 0.022, 0.016]}
          middle_m: {$ref: "#/definitions/length3", default: [0.045, 0.026, 0.017]}
          ring_m: {$ref: "#/definitions/length3", default: [0.041, 0.026, 0.017]}
          pinky_m: {$ref: "#/definitions/length3", default: [0.033, 0.018, 0.016]}
          thumb_m: {$ref: "#/definitions/length3", default: [0.046, 0.032, 0.024]}
          finger_thickness_base_m: {$ref: "#/definitions/positive", default: 0.019}
          finger_thickness_tip_m: {$ref: "#/definitions/positive", default: 0.015}
          flexion_deg: {$ref: "#/definitions/range_deg", default: [0.0, 90.0]}
          abduction_deg: {$ref: "#/definitions/range_deg", default: [-15.0, 15.0]}
          thumb_base_deg: {$ref: "#/definitions/range_deg", default: [-30.0, 60.0]}

  decompose:
    type: object
    additionalProperties: false
    default: {}
    properties:
      hand:
        type: object
        additionalProperties: false
        default: {}
        properties:
          min_part_vertices: {type: integer, minimum: 4, default: 4}
      object:
        type: object
        additionalProperties: false
        default: {}
        properties:
          threshold: {type: number, exclusiveMinimum: 0, maximum: 1, default: 0.05}
          seed: {type: integer, minimum: 0, default: 0}
          max_convex_hull: {type: integer, minimum: -1, default: -1}
          preprocess_resolution:
            type: integer
            minimum: 5
            default: 50
            description: >
              CoACD's voxel resolution when it rebuilds a mesh's surface (CoACD aborts
              below 5; its authors advise 20-100)
          resolution: {$ref: "#/definitions/count", default: 2000}
          mcts_nodes: {$ref: "#/definitions/count", default: 20}
          mcts_iterations: {$ref: "#/definitions/count", default: 150}
          mcts_max_depth: {$ref: "#/definitions/count", default: 3}
          merge: {type: boolean, default: true}
          decimate: {type: boolean, default: false}
          max_ch_vertex: {type: integer, minimum: 4, default: 256}
          timeout_s:
            $ref: "#/definitions/positive"
            default: 600
            description: >
              CoACD's time limit, in CPU seconds of its process (user + system, all
              threads, from CoACD's start): a loaded machine does not shorten it.
              Fractions count (0.4). A change does not redo objects that succeeded.
          wall_timeout_s:
            type: ["number", "null"]
            exclusiveMinimum: 0
            default: 7200
            description: >
              a wall-clock backstop for a CoACD child that stalls (null: none)
          max_faces:
            $ref: "#/definitions/count"
            default: 200000
            description: >
              an object mesh of more faces is refused (its samples fail with the
              reason) before CoACD spends hours on it: simplify it first
          min_thickness_m:
            $ref: "#/definitions/positive"
            default: 1.0e-5
            description: >
              an object mesh whose extent along its thinnest principal axis is less
              is flat, of zero volume (a sheet, closed or not), and is refused (its
              samples fail with the reason, validate reports it): CoACD would give it
              a volume, and the scene a mass, it does not have. 10 um: above the
              rounding of a tilted sheet's vertices (float32 or 6 decimals: at most
              about 1 um), below any real object (paper: 100 um). A change does not
              redo objects that succeeded.
          cache:
            type: ["string", "null"]
            default: null
            description: >
              hull cache folder, shared between datasets; null: <results>/cache/coacd
          accuracy:
            type: object
            additionalProperties: false
            default: {}
            description: >
              the hulls' error against the mesh as lengths (forcelabel.labelling.hull_error:
              the mesh's surface buried in a hull, the hulls' surface standing off the mesh,
              the mesh's surface outside every hull). Where its largest is above max_error_m,
              CoACD runs again at each of finer_thresholds in turn until it is not; the
              first hulls within the bound are kept (else the most accurate), their error
              recorded in the hull file
            properties:
              max_error_m:
                type: ["number", "null"]
                exclusiveMinimum: 0
                default: 0.0015
                description: "the bound (m); null: CoACD once at threshold, its error only measured"
              finer_thresholds:
                type: array
                items: {type: number, exclusiveMinimum: 0, maximum: 1}
                default: [0.03, 0.02]
                description: "CoACD thresholds tried in this order after threshold (only those below it)"
              quantile:
                type: number
                exclusiveMinimum: 0
                maximum: 1
                default: 1.0
                description: >
                  each length is this quantile of its distances over the surface's area (1: the
                  largest); below 1, slivers a fingertip cannot reach (a scan's cracks, a crease
                  that no CoACD threshold follows) are left out
              n_points:
                $ref: "#/definitions/count"
                default: 10000
                description: "points drawn over the mesh's and over the hulls' surfaces to measure it"
      object_mass_kg: {$ref: "#/definitions/positive", default: 1.0}

  scene:
    type: object
    additionalProperties: false
    default: {}
    properties:
      timestep_s: {$ref: "#/definitions/positive", default: 0.001}
      duration_s: {$ref: "#/definitions/positive", default: 1.0}
      solimp:
        type: array
        minItems: 5
        maxItems: 5
        items: {type: number, minimum: 0}
        default: [0.7, 0.9, 0.006, 0.5, 2.0]
        description: d0, dwidth (each in [0, 1)), width (m), midpoint, power
      friction:
        type: array
        minItems: 3
        maxItems: 3
        items: {type: number, minimum: 0}
        default: [1.0, 0.5, 0.01]
      condim:
        type: integer
        enum: [1, 3, 4, 6]
        default: 3
        description: >
          MuJoCo's default (the appendix: "all other parameters are set to default");
          with 4 or 6 the contacts also carry torques, stored as torque_local
      margin_m:
        $ref: "#/definitions/nonneg"
        default: 0.003
        description: >
          a hand-object pair is a contact from this distance on (set on the hand geoms,
          so that MuJoCo's contact.includemargin is this value)
      solref_timeconst_s: {$ref: "#/definitions/positive", default: 0.02}
      max_hull_vertices:
        type: integer
        minimum: 4
        default: 1024
        description: >
          a hand or object hull of more vertices is reduced to this many (farthest-point
          sampled, re-hulled) before MuJoCo sees it (MuJoCo reads at most 200000 faces
          from an STL file, and a step's cost grows with the hulls' vertices)
      free_joint_damping:
        $ref: "#/definitions/nonneg"
        default: 1.0
        description: N s/m, the object's translation (a 1 kg object falls 3.61 m in 1 s)
      free_joint_angular_damping:
        $ref: "#/definitions/nonneg"
        default: 0.0
        description: >
          N m s/rad, the object's rotation; 1 is a MuJoCo free joint's damping="1" on
          all six DOFs, which holds objects against gravity's torque

  sweep:
    type: object
    additionalProperties: false
    default: {}
    properties:
      coarse:
        type: object
        additionalProperties: false
        default: {}
        properties:
          n: {type: integer, minimum: 2, default: 25}
          log_r_min: {type: number, default: -3.0}
          log_r_max: {type: number, default: 3.0}
      fine:
        type: object
        additionalProperties: false
        default: {}
        properties:
          n: {type: integer, minimum: 2, default: 20}
          low_end_factor: {$ref: "#/definitions/positive", default: 0.1}
          high_end_factor: {$ref: "#/definitions/positive", default: 1.2}
      backend:
        enum: [cpu, warp]
        default: cpu
        description: >
          cpu: every candidate on mujoco.batch (float64); warp: MuJoCo Warp searches (float32, many samples
          at once), the chosen r simulated again on the CPU for the label (pip install -r environment-warp.txt)
      warp:
        type: object
        additionalProperties: false
        default: {}
        description: how the warp backend runs; none of it changes a label
        properties:
          device:
            type: ["null", string]
            default: null
            description: a Warp device name (cuda:0, cpu); null, the GPU where Warp sees one, else the CPU
          tile_samples: {type: integer, minimum: 1, default: 64, description: samples side by side in one Warp model}
          tile_gap_m: {$ref: "#/definitions/positive", default: 0.5, description: free space between two tiles (m)}
          contacts_per_sample: {type: integer, minimum: 8, default: 128, description: contact room per sample and world}
          max_geom_pairs: {type: integer, minimum: 1, default: 50000000, description: "a tile holds fewer samples where its model's geoms would make more pairs than this (MuJoCo Warp lists every geom pair as it builds the model, about 150 bytes of host memory each)"}
          cpu_candidates: {type: integer, minimum: 1, default: 3, description: "Warp's best fine candidates simulated again on the CPU (float64); the least displaced of them makes the label"}

  label:
    type: object
    additionalProperties: false
    default: {}
    properties:
      d_th_m: {$ref: "#/definitions/positive", default: 0.05}
      weight_scale_m: {$ref: "#/definitions/positive", default: 0.05}

  sanity:
    type: object
    additionalProperties: false
    default: {}
    description: >
      label-sanity flags (samples table `flags`): a labelled sample whose start or
      forces say that its label is likely wrong is flagged, and training drops it
      (train.drop_flagged). A change re-flags the shards, it relabels nothing.
    properties:
      max_penetration_m:
        $ref: "#/definitions/positive"
        default: 0.01
        description: the deepest hand vertex inside the object mesh at the start (m)
      max_hull_penetration_m:
        $ref: "#/definitions/positive"
        default: 0.01
        description: the deepest overlap of hand and object hulls at the first frame (m), as simulated
      max_normal_force_ratio:
        $ref: "#/definitions/positive"
        default: 10.0
        description: the sum of the label's normal forces over the object's weight m |g|
      object_size_m:
        type: array
        minItems: 2
        maxItems: 2
        items: {$ref: "#/definitions/positive"}
        default: [0.005, 1.5]
        description: the object's largest extent (m) lies in this range (a mesh in mm is 1000x too big)
      hand_size_m:
        type: array
        minItems: 2
        maxItems: 2
        items: {$ref: "#/definitions/positive"}
        default: [0.05, 0.5]
        description: the hand's largest extent (m) lies in this range

  validate:
    type: object
    additionalProperties: false
    default: {}
    description: >
      `forcelabel validate`'s warnings (they fail nothing): an implausible scale, a hand
      that touches nothing
    properties:
      object_size_m:
        type: array
        minItems: 2
        maxItems: 2
        items: {$ref: "#/definitions/positive"}
        default: [0.01, 0.5]
        description: warn when the object's largest extent (m) lies outside this range (the millimetre mistake)
      hand_size_m:
        type: array
        minItems: 2
        maxItems: 2
        items: {$ref: "#/definitions/positive"}
        default: [0.01, 0.5]
        description: warn when the hand's largest extent (m) lies outside this range
      touch_margins:
        $ref: "#/definitions/positive"
        default: 3.0
        description: warn when the hand's least distance to the object is more than this many scene.margin_m
      touch_points:
        $ref: "#/definitions/count"
        default: 2000
        description: hand vertices (evenly strided) whose distance to the object is measured

  shard:
    type: object
    additionalProperties: false
    default: {}
    properties:
      samples_per_shard: {$ref: "#/definitions/count", default: 64}
      max_shards:
        type: [integer, "null"]
        minimum: 1
        default: 2000
        description: >
          at most this many shards: past max_shards x samples_per_shard samples each shard takes
          ceil(samples / max_shards), so that the DAG's jobs stop growing with the dataset (null: no limit)
      keep_scenes: {type: boolean, default: true}
      keep_intermediate: {type: boolean, default: false}

  report:
    type: object
    additionalProperties: false
    default: {}
    properties:
      gallery_size: {type: integer, minimum: 0, default: 8}
      sweep_samples: {type: integer, minimum: 0, default: 4}
      bin_width_cm: {$ref: "#/definitions/positive", default: 10.0}
      max_displacement_cm: {$ref: "#/definitions/positive", default: 400.0}
      arrow_size_fraction:
        $ref: "#/definitions/positive"
        default: 0.5
        description: >
          the gallery's force arrows (static panels and 3-D pages) are scaled per sample so that the
          largest contact force's arrow is this fraction of the object's size (its hulls' largest extent)
      gravity_max_fraction:
        $ref: "#/definitions/positive"
        default: 1.0
        description: >
          gravity's arrow, at the same scale, is shortened to at most this fraction of the object's
          size (the caption says so where it is)
      gallery_thumbnail_px: {type: integer, minimum: 100, default: 400, description: a panel's width in gallery.png}
      view_px: {type: integer, minimum: 200, default: 720, description: the 3-D page's canvas (px square)}
      view_distance_sizes:
        $ref: "#/definitions/positive"
        default: 4.0
        description: forcelabel view's camera distance from the object's centre of mass, in object sizes
      view_arrow_width_m: {$ref: "#/definitions/positive", default: 0.003, description: "forcelabel view's force arrows' width (m)"}
      view_object_alpha: {type: number, minimum: 0, maximum: 1, default: 0.45, description: "forcelabel view's object opacity"}
      view_arrow_rgba:
        type: array
        items: {type: number, minimum: 0, maximum: 1}
        minItems: 4
        maxItems: 4
        default: [0.9, 0.1, 0.1, 1.0]
        description: "forcelabel view's force arrows' colour (red, green, blue, alpha)"
      dpi: {type: integer, minimum: 50, maximum: 600, default: 100}

  points:
    type: object
    additionalProperties: false
    default: {}
    properties:
      n_points: {$ref: "#/definitions/count", default: 2048}
      normal_weight: {$ref: "#/definitions/nonneg", default: 0.1}
      contact_threshold: {type: number, minimum: 0, maximum: 1, default: 0.5}
      seed:
        type: integer
        minimum: 0
        default: 0
        description: surface sampling; sample s draws its points from (seed, sample_id)
      patch_radius_m:
        $ref: "#/definitions/positive"
        default: 0.01
        description: >
          a label whose affinity set is empty has its force spread over the contact
          points within this distance of it (m), on its side of the surface
      contact:
        type: object
        additionalProperties: false
        default: {}
        description: >
          the contact-map function, ContactGen's (ContactOpt's capsule, method 0): a
          capsule along the object point's outward normal from capsule_top_m (outside)
          to capsule_bottom_m (inside), radius capsule_radius_m;
          C = clip(radius / dist(q, axis), 0, 1), q the hand's nearest surface point
        properties:
          capsule_top_m: {type: number, default: 0.0005}
          capsule_bottom_m: {type: number, default: -0.0015}
          capsule_radius_m: {$ref: "#/definitions/positive", default: 0.003}
      hand_samples:
        $ref: "#/definitions/count"
        default: 50000
        description: hand surface samples for the nearest-point search
      exact_within_m:
        $ref: "#/definitions/nonneg"
        default: 0.01
        description: the nearest hand point is exact for object points nearer than this (m)

  train:
    type: object
    additionalProperties: false
    default: {}
    properties:
      epochs: {$ref: "#/definitions/count", default: 100}
      learning_rate: {$ref: "#/definitions/positive", default: 0.01}
      lr_schedule:
        enum: [cosine, constant]
        default: cosine
        description: >
          the learning rate over the run: cosine, from learning_rate down to
          lr_final_fraction of it at the last step; constant, learning_rate throughout
      lr_final_fraction:
        type: number
        minimum: 0
        maximum: 1
        default: 0.01
      batch_size: {$ref: "#/definitions/count", default: 64}
      w_rec: {$ref: "#/definitions/nonneg", default: 1.0}
      w_stability: {$ref: "#/definitions/nonneg", default: 2.0}
      friction_mu: {$ref: "#/definitions/nonneg", default: 1.0}
      friction_cone:
        enum: [box, disk]
        default: box
        description: >
          the stability loss's friction at a point: box, the appendix's
          mu F (gamma b + delta t) with gamma, delta in [-1, 1]; disk, gamma^2 + delta^2 <= 1
      force_classes:
        type: integer
        minimum: 3
        default: 16
        description: "s: class 0 (no force), s - 2 intervals, one class above"
      force_edges:
        enum: [fitted, fixed]
        default: fitted
        description: >
          the force classes' edges: fitted, geometric over [mu - k sigma, mu + k sigma]
          of log F on the training split's forces (k = force_edges_sigmas); fixed,
          geometric over force_fixed_edges_n
      force_edges_sigmas: {$ref: "#/definitions/positive", default: 3.0}
      force_fixed_edges_n:
        type: array
        minItems: 2
        maxItems: 2
        items: {$ref: "#/definitions/positive"}
        default: [0.002, 5.0]
        description: the first and last edge (N) of force_edges fixed
      seed: {type: integer, minimum: 0, default: 0, description: "weights, item order, augmentation, latent draws"}
      kl_min:
        $ref: "#/definitions/nonneg"
        default: 1.0e-7
        description: >
          the KL weight, ContactGen's: linear from kl_min to kl_max over all training
          steps; robust_kl: sqrt(1 + KL^2) - 1 per branch
      kl_max: {$ref: "#/definitions/nonneg", default: 0.05}
      robust_kl: {type: boolean, default: true}
      kl_floor_nats:
        $ref: "#/definitions/nonneg"
        default: 0.0
        description: >
          each cVAE's KL (nats, the batch mean) counts as at least this ("free bits"), so
          that the loss does not push a latent to carry nothing (posterior collapse); 0: off
      w_part:
        $ref: "#/definitions/nonneg"
        default: 0.5
        description: weight of the part term inside the reconstruction loss (ContactGen's)
      w_force: {$ref: "#/definitions/nonneg", default: 1.0, description: "weight of the force term inside the reconstruction loss"}
      w_part_force:
        $ref: "#/definitions/nonneg"
        default: 1.0
        description: >
          weight, inside the force term, of the part-force L1 loss: each hand part's
          force (the sum of its contact points' forces) against the labels', over the
          object's weight (forcelabel.learning.model.losses); 0: the class cross-entropy alone
      contact_weight:
        $ref: "#/definitions/nonneg"
        default: 5.0
        description: a point weighs 1 + contact_weight * C_i in the reconstruction terms (ContactGen's)
      stability_iterations:
        $ref: "#/definitions/count"
        default: 50
        description: iterations of the friction-cone solve of the stability loss
      test_fraction:
        type: number
        minimum: 0
        maximum: 1
        default: 0.2
        description: round(test_fraction * objects) objects held out (at least one each side), drawn with split_seed
      split_seed: {type: integer, minimum: 0, default: 0}
      test_objects:
        type: [array, "null"]
        items: {type: string}
        default: null
        description: the held-out object ids by name (instead of test_fraction)
      validation_fraction:
        type: number
        minimum: 0
        maximum: 0.5
        default: 0.0
        description: >
          of the training objects, round(validation_fraction * n) (at least one, if any and
          two or more are left to train on) kept out of training for the validation
          losses each epoch, which early stopping watches; drawn with split_seed; 0: none
      early_stopping_patience:
        type: [integer, "null"]
        minimum: 1
        default: null
        description: >
          stop after this many epochs without a validation loss below the best by
          early_stopping_min_delta, and keep the best epoch's weights (needs validation
          objects); null: every epoch, the last weights
      early_stopping_min_delta: {$ref: "#/definitions/nonneg", default: 0.0, description: "see early_stopping_patience"}
      rotation:
        type: string
        enum: [vertical, tilt, none]
        default: tilt
        description: >
          augmentation: vertical, a random turn about the gravity axis, uniform in
          [-rotation_deg, rotation_deg] (gravity stays -z); tilt (the method's authors'),
          that turn and a tilt uniform in [0, tilt_deg] about a random horizontal axis,
          gravity turned with the object (docs/method.md 8)
      rotation_deg: {type: number, minimum: 0, maximum: 180, default: 180.0}
      tilt_deg:
        {type: number, minimum: 0, maximum: 180, default: 45.0,
         description: "the largest tilt (degrees) of rotation tilt (the authors' 45; 180 turns the items uniformly over all rotations)"}
      grad_clip: {$ref: "#/definitions/positive", default: 10.0, description: "gradient norm clip"}
      weight_decay:
        $ref: "#/definitions/nonneg"
        default: 5.0e-4
        description: Adam's L2 penalty (ContactGen's reg_coef)
      eval_draws: {$ref: "#/definitions/count", default: 5, description: "latent draws per held-out sample in the evaluation"}
      drop_flagged:
        type: boolean
        default: true
        description: >
          leave out the samples whose labels the sanity checks flagged (samples table
          `flagged`, sanity:) from training and evaluation
      model:
        type: object
        additionalProperties: false
        default: {}
        properties:
          hidden: {$ref: "#/definitions/count", default: 32, description: "channels of the point features (ContactGen: 64)"}
          latent: {$ref: "#/definitions/count", default: 16, description: "latent size of each cVAE (ContactGen: 16)"}
          neurons: {$ref: "#/definitions/count", default: 128, description: "width of the latent heads (ContactGen: 256)"}
          sa_points:
            type: array
            items: {$ref: "#/definitions/count"}
            minItems: 1
            default: [512, 128]
            description: points kept by each set-abstraction level (farthest-point sampling)
          sa_radius_m:
            type: array
            items: {$ref: "#/definitions/positive"}
            minItems: 1
            default: [0.02, 0.04]
            description: ball-grouping radius of each level (m)
          sa_neighbours:
            type: array
            items: {$ref: "#/definitions/count"}
            minItems: 1
            default: [32, 32]
            description: neighbours grouped per point at each level

  evaluate:
    type: object
    additionalProperties: false
    default: {}
    description: how `forcelabel evaluate` judges a trained model on its held-out objects (docs/method.md 8)
    properties:
      targets:
        type: object
        additionalProperties: false
        default: {}
        description: >
          what a model that learns reaches beyond the trivial answers (eval.json "targets",
          each met or not, said in words)
        properties:
          contact_error_below_zero_map:
            {type: number, minimum: 0, maximum: 1, default: 0.3,
             description: "contact-map error at least this share below the all-zero map's"}
          part_accuracy_above_majority:
            {type: number, minimum: 0, maximum: 1, default: 0.25,
             description: "part accuracy on contact points at least this much (a share of points) above the majority part's"}
          part_force_error_below_average:
            {type: number, minimum: 0, maximum: 1, default: 0.15,
             description: "part-force error at least this share below the average predictor's, and below no force's"}
      reference_grasps:
        {$ref: "#/definitions/count", default: 32,
         description: "each held-out sample's contact map is also compared with at most this many other grasps of its object (eval.json contact_mae_object_*: what the labels allow)"}
      tilt_deg:
        {type: number, minimum: 0, maximum: 180, default: 0.0,
         description: "held-out samples also judged turned as a whole, gravity with them, by a vertical turn and a tilt up to this (degrees; eval.json tilted); 0 - not"}
      collapse_nats:
        {type: number, minimum: 0, default: 0.5,
         description: "a latent whose mean KL to the prior on the held-out samples is under this many nats is said to have collapsed (eval.json collapsed)"}
  metrics:
    type: object
    additionalProperties: false
    default: {}
    description: the field's grasp metrics (forcelabel.scoring), scored per grasp
    properties:
      sd:
        type: object
        additionalProperties: false
        default: {}
        description: >
          simulation displacement by the field's protocol (ObMan / GraspTTA's simulate.py,
          the authors' variant): PyBullet, the hand a static triangle mesh, the object its
          convex hulls
        properties:
          object_mass_kg: {$ref: "#/definitions/positive", default: 1.0}
          lateral_friction: {$ref: "#/definitions/nonneg", default: 3.0, description: "hand and object"}
          hand_restitution: {$ref: "#/definitions/nonneg", default: 0.0}
          object_restitution: {$ref: "#/definitions/nonneg", default: 0.5}
          timestep_s: {$ref: "#/definitions/positive", default: 0.004166666666666667, description: "1/240 s"}
          steps: {$ref: "#/definitions/count", default: 35}
          gravity_m_s2:
            type: array
            items: {type: number}
            minItems: 3
            maxItems: 3
            default: [0.0, 0.0, -9.8]
          stable_cm: {$ref: "#/definitions/positive", default: 2.0, description: "the share of grasps under this SD"}
      low_pd_cm:
        $ref: "#/definitions/positive"
        default: 0.5
        description: SD is also given over the grasps whose PD is under this (cm), so that sets compare at low penetration
      iv_voxel_m:
        $ref: "#/definitions/positive"
        default: 0.005
        description: the voxel protocol's pitch (the object's surface voxels inside the hand)
      iv_voxel_max_extent_m:
        $ref: "#/definitions/positive"
        default: 1.5
        description: no voxel IV of an object wider than this (m; a mesh in millimetres would take trimesh about a minute and 3.5 GB to voxelise), noted in its row
      contact_distance_m:
        $ref: "#/definitions/nonneg"
        default: 0.005
        description: CR, a grasp touches when a hand vertex is this near the object's surface, or inside it
      diversity:
        type: object
        additionalProperties: false
        default: {}
        properties:
          clusters: {$ref: "#/definitions/count", default: 20}
          seed: {type: integer, minimum: 0, default: 0}
      published_sd_cm:
        type: object
        default:
          GrabNet (GRAB): [1.02, 2.07]
          ContactGen (GRAB): [2.32, 3.47]
          the paper (GRAB): [0.61, 1.37]
        additionalProperties:
          type: array
          items: {type: number}
          minItems: 2
          maxItems: 2
        description: published SD, mean and std (cm), printed beside ours

  optimise:
    type: object
    additionalProperties: false
    default: {}
    properties:
      n_keypoints: {$ref: "#/definitions/count", default: 5}
      init_iterations: {type: integer, minimum: 0, default: 200}
      init_learning_rate: {$ref: "#/definitions/positive", default: 0.05}
      iterations: {type: integer, minimum: 0, default: 1000}
      learning_rate: {$ref: "#/definitions/positive", default: 0.005}
      w_c: {$ref: "#/definitions/nonneg", default: 0.1}
      w_pene: {$ref: "#/definitions/nonneg", default: 0.5}
      w_pene_sweep:
        type: array
        items: {$ref: "#/definitions/nonneg"}
        uniqueItems: true
        default: []
        description: each method optimised again at each of these penetration weights (results/optimise/w_pene/<w>/), drawn as SD against PD and IV in the optimisation report ([] - none)
      w_pene_hand:
        $ref: "#/definitions/nonneg"
        default: 0.1
        description: ours, beside the method's terms - hand vertices under the object's surface (by the nearest object point's normal), which the object-points term cannot see when a part is wholly inside (0 - the method's terms alone)
      nearest_every:
        type: integer
        minimum: 1
        default: 10
        description: the hand-vertex term's nearest object points are found again every this many Adam steps
      nearest_margin_m:
        $ref: "#/definitions/positive"
        default: 0.01
        description: the hand-vertex term reads the vertices this near the object's points when their nearest points are found
      w_kp: {$ref: "#/definitions/nonneg", default: 0.2}
      w_reg: {$ref: "#/definitions/nonneg", default: 0.01}
      target_offset_m:
        $ref: "#/definitions/nonneg"
        default: 0.005
        description: a keypoint's target lies this far outside the object's surface, against its force
      penetration_tolerance_m:
        $ref: "#/definitions/nonneg"
        default: 0.001
        description: the penetration loss counts object points deeper than this inside the hand
      cluster_distance_m:
        $ref: "#/definitions/positive"
        default: 0.02
        description: a part's contact points form one cluster when linked within this normal-fixed distance
      penetration_pairs:
        enum: [least, every]
        default: least
        description: the penetration term per object point at its deepest part (least), or summed over every (point, part) pair (every - the method's authors')
      cluster_linkage:
        enum: [single, average]
        default: single
        description: the clustering's linkage (the method's authors' code - average, cut at 8 cm)
      cluster_min_points:
        type: integer
        minimum: 0
        default: 0
        description: a part with fewer contact points than this is one cluster, not clustered (the authors' - 10)
      keypoint_contact_threshold:
        type: ["number", "null"]
        exclusiveMinimum: 0
        maximum: 1
        default: null
        description: the keypoints' contact set C_i above this (null - the model's points.contact_threshold; the authors' 0.11)
      contact_term:
        enum: [contact, force]
        default: contact
        description: the contact term's per-point weight for force_aware - C_i (the paper's), or C_i F_i over the grasp's mean contact-point force (force; the baseline keeps C_i)
      keypoint_weights:
        enum: [force, uniform]
        default: force
        description: each chosen part's keypoint weight - its share of the chosen parts' force, or 1 each with the palm at palm_weight (the authors'), normalised to sum 1
      palm_weight:
        $ref: "#/definitions/nonneg"
        default: 0.4
        description: the palm's keypoint weight beside 1 for each finger part (keypoint_weights uniform)
      rotations: {$ref: "#/definitions/count", default: 5, description: "random rotations of each test object, gravity staying -z"}
      max_tilt_deg:
        type: ["number", "null"]
        minimum: 0
        maximum: 180
        default: null
        description: >
          null: the rotations uniform over all rotations (the field's protocol); a number:
          a turn about the vertical and a tilt of at most this from upright, the poses a
          model trained on upright or tilted objects (demo.tilt_deg) saw
      draws: {$ref: "#/definitions/count", default: 4, description: "latent draws per rotation"}
      batch_size: {$ref: "#/definitions/count", default: 20, description: "grasps optimised together"}
      seed: {type: integer, minimum: 0, default: 0, description: "the rotations, the surface points, the draws"}
      objects:
        type: [array, "null"]
        items: {type: string}
        default: null
        description: "the dataset's object ids to optimise for; null, the training split's held-out objects"
      meshes:
        type: array
        items: {type: string}
        default: []
        description: more objects by mesh path (its own frame, metres; the file's stem is its id)

  import:
    type: object
    additionalProperties: false
    default: {}
    description: the dataset importers (forcelabel import grab | ho3d; docs/datasets.md)
    properties:
      grab:
        type: object
        additionalProperties: false
        default: {}
        properties:
          frame_stride:
            type: integer
            minimum: 1
            default: 10
            description: every n-th single-hand frame of a sequence is kept (the appendix's 10)
          keep_body_contact:
            type: boolean
            default: false
            description: >
              keep single-hand frames in which another body part touches the object
              too (false: only the hand holds it, as the simulation assumes)
          gravity:
            type: array
            items: {type: number}
            minItems: 3
            maxItems: 3
            default: [0.0, 0.0, -1.0]
            description: gravity's direction in GRAB's world (z up), turned onto -z
          splits:
            type: array
            items: {type: string, enum: [train, val, test]}
            minItems: 1
            uniqueItems: true
            default: [train, val, test]
            description: the GRAB splits (by object) to import
      ho3d:
        type: object
        additionalProperties: false
        default: {}
        properties:
          frame_stride:
            type: integer
            minimum: 1
            default: 1
            description: every n-th frame of a sequence is kept
          gravity_camera:
            type: array
            items: {type: number}
            minItems: 3
            maxItems: 3
            default: [0.0, -1.0, 0.0]
            description: >
              gravity's direction in HO-3D's OpenGL camera frame (x right, y up, -z
              forward; default the camera's down), turned onto -z
          subsets:
            type: array
            items: {type: string, enum: [train, evaluation]}
            minItems: 1
            uniqueItems: true
            default: [train]
            description: HO-3D's subsets to read (evaluation frames carry no hand pose)
          ycb_path:
            type: ["string", "null"]
            default: null
            description: the YCB models folder (models/<name>/textured_simple.obj), for dataset = an HO-3D root
      oakink:
        type: object
        additionalProperties: false
        default: {}
        properties:
          gravity:
            type: array
            items: {type: number}
            minItems: 3
            maxItems: 3
            default: [0.0, 0.0, -1.0]
            description: gravity's direction in OakInk-Shape's canonical object frame (OakInk states none), turned onto -z
          virtual:
            type: boolean
            default: false
            description: also the grasps transferred to OakInk's virtual objects
          gravity_world:
            type: array
            items: {type: number}
            minItems: 3
            maxItems: 3
            default: [0.0, 0.0, -1.0]
            description: gravity's direction in OakInk-Image's capture world (OakInk states none), turned onto -z
          image_split:
            enum: [split0, split1, split2, split0_ho]
            default: split0
            description: the toolkit's OakInk-Image split whose seq_train and seq_test the rows carry (SP0 views, SP1 subjects, SP2 objects)
      arctic:
        type: object
        additionalProperties: false
        default: {}
        properties:
          frame_stride:
            type: integer
            minimum: 1
            default: 10
            description: every n-th frame of a sequence is read
          trim_frames:
            type: integer
            minimum: 0
            default: 10
            description: the first and last this many frames of a sequence are left out (as the toolkit's images)
          contact_distance_m:
            $ref: "#/definitions/positive"
            default: 0.005
            description: a hand touches the object when a vertex lies this near its surface; a frame is kept where exactly one does
          angle_step_deg:
            $ref: "#/definitions/nonneg"
            default: 1.0
            description: the articulation angle is rounded to this, so that frames share the frozen meshes (0 - exact)
          gravity:
            type: array
            items: {type: number}
            minItems: 3
            maxItems: 3
            default: [0.0, 0.0, -1.0]
            description: gravity's direction in ARCTIC's motion-capture world (ARCTIC states none; its viewer treats z as up)
          protocol:
            type: string
            default: p1
            description: the splits_json/protocol_<p>.json whose train, val and test the rows carry (train without it)
      dexycb:
        type: object
        additionalProperties: false
        default: {}
        properties:
          frames:
            enum: [grasp, all]
            default: grasp
            description: each sequence's grasp frame (its last frame whose index is a multiple of 4, the toolkit's grasp target), or every frame_stride-th frame
          frame_stride:
            type: integer
            minimum: 1
            default: 1
            description: with frames all, every n-th frame of a sequence is kept
          split:
            enum: [s0, s1, s3]
            default: s0
            description: the toolkit's setup whose train, val and test the rows carry (s0 seen subjects, s1 unseen subjects, s3 unseen grasped objects)
          gravity_from_apriltag:
            type: boolean
            default: true
            description: gravity from the extrinsics' AprilTag lying on the table (its -z), else gravity_camera
          gravity_camera:
            type: array
            items: {type: number}
            minItems: 3
            maxItems: 3
            default: [0.0, 1.0, 0.0]
            description: gravity's direction in the master camera's frame (x right, y down, z forward) when not from the AprilTag

  demo:
    type: object
    additionalProperties: false
    default: {}
    properties:
      seed: {type: integer, minimum: 0, default: 0}
      n_grasps: {type: integer, minimum: 1, default: 48}
      squeeze_m:
        type: array
        minItems: 2
        maxItems: 2
        items: {type: number, minimum: 0, maximum: 0.006}
        default: [0.004, 0.005]
        description: >
          range of the soft tissue's press-in depth (m): each touching finger segment (and
          a power grasp's palm) is pressed in by its own depth drawn from it, at most the
          contact softness (scene.solimp's width, 6 mm)
      standoff_m: {$ref: "#/definitions/nonneg", default: 0.01}
      tilt_deg:
        type: number
        minimum: 0
        maximum: 180
        default: 0
        description: >
          each object tilted from upright by an angle drawn up to this (degrees) about a
          random horizontal axis, after its random turn about the vertical (gravity stays -z)
      object_variants:
        type: integer
        minimum: 1
        default: 1
        description: >
          shapes per object family (mug, bottle, can, box, ball, bowl): 1 gives the six
          canonical objects; v gives 6 v distinct objects, each variant's dimensions
          scaled by factors drawn from variant_scale (docs/training.md)
      variant_scale:
        type: array
        minItems: 2
        maxItems: 2
        items: {type: number, exclusiveMinimum: 0}
        default: [0.8, 1.25]
      objects:
        type: [array, "null"]
        minItems: 1
        uniqueItems: true
        items: {type: string}
        default: null
        description: >
          only these objects' grasps are planned (ids such as mug, ball_v04), each grasp
          and sample id the same as in the whole set of n_grasps; null: every object's.
          For example a set's held-out objects alone, for the oracle (bench/oracle.py)
      train_epochs:
        type: [integer, "null"]
        minimum: 1
        default: 30
        description: >
          epochs of `snakemake train` on the built-in demo (dataset "demo"), so that a
          fresh clone trains in minutes; null: train.epochs

  plan:
    type: object
    additionalProperties: false
    default: {}
    description: >
      `forcelabel plan`: grasps of the user's own meshes, planned as the demo's are on a
      signed distance grid of each mesh (docs/datasets.md)
    properties:
      per_object: {$ref: "#/definitions/count", default: 12, description: grasps per mesh}
      squeeze_m:
        type: array
        minItems: 2
        maxItems: 2
        items: {type: number, minimum: 0, maximum: 0.006}
        default: [0.004, 0.005]
        description: >
          range of the soft tissue's press-in depth (m): each touching finger segment (and
          a power grasp's palm) is pressed in by its own depth drawn from it, at most the
          contact softness (scene.solimp's width, 6 mm)
      standoff_m: {$ref: "#/definitions/nonneg", default: 0.01, description: the open hand's gap to the surface before the fingers close (m)}
      offset_m: {$ref: "#/definitions/nonneg", default: 0.05, description: the object's centre moved up to this far from the origin in x and y (m)}
      sdf:
        type: object
        additionalProperties: false
        default: {}
        description: the signed distance grid (forcelabel.datasets.sdf)
        properties:
          spacing_m: {$ref: "#/definitions/positive", default: 0.001, description: grid step (m)}
          padding_m: {$ref: "#/definitions/nonneg", default: 0.02, description: the grid reaches this far beyond the mesh's bounds (m)}
          band_m: {$ref: "#/definitions/nonneg", default: 0.004, description: exact distance within this of the surface (m)}
          max_nodes: {type: integer, minimum: 1000, default: 4000000, description: a bigger grid is coarsened until it has at most this many nodes}

  resources:
    type: object
    additionalProperties: false
    default: {}
    description: >
      What each rule's job asks a scheduler for (docs/scaling.md; forcelabel.resources):
      its threads, and the peak memory (mem_mb, MB) and wall seconds (s) of one job as the
      rules' benchmarks measured them, plus what grows with the job's work, all times margin
    properties:
      margin: {type: number, minimum: 1, default: 2.0, description: measured memory and time are multiplied by this}
      min_runtime_min: {$ref: "#/definitions/count", default: 5, description: the least time a job asks for (minutes)}
      threads: {$ref: "#/definitions/count", default: 2, description: threads of sweep, label_shard, train_model, evaluate_model, grasp_metrics, optimise_object and optimise_metrics}
      train_gpus: {type: integer, minimum: 0, default: 0, description: GPUs the train_model job asks for (0 none)}
      sweep_gpus: {type: integer, minimum: 0, default: 1, description: "with sweep.backend: warp, GPUs each sweep or label_shard job asks for (the cpu backend: none)"}
      import_dataset:
        type: object
        additionalProperties: false
        default: {}
        description: a GRAB or HO-3D import, one job for the dataset (a bound; its frames are unknown before it runs)
        properties:
          mem_mb: {$ref: "#/definitions/positive", default: 2000}
          s: {$ref: "#/definitions/nonneg", default: 3600.0}
      demo:
        type: object
        additionalProperties: false
        default: {}
        properties:
          mem_mb: {$ref: "#/definitions/positive", default: 1000}
          s: {$ref: "#/definitions/nonneg", default: 5.0}
          cpu_s_per_sample: {$ref: "#/definitions/nonneg", default: 3.0, description: CPU seconds per demo grasp planned, shared by the threads}
      prepare_manifest:
        type: object
        additionalProperties: false
        default: {}
        properties:
          mem_mb: {$ref: "#/definitions/positive", default: 150}
          s: {$ref: "#/definitions/nonneg", default: 2.0}
          s_per_sample: {$ref: "#/definitions/nonneg", default: 0.0005, description: per sample of the dataset}
      decompose_object:
        type: object
        additionalProperties: false
        default: {}
        description: one CoACD run; the time asked adds decompose.object.timeout_s (its limit) once, beyond the margin
        properties:
          mem_mb: {$ref: "#/definitions/positive", default: 300}
          s: {$ref: "#/definitions/nonneg", default: 20.0}
      decompose_hand:
        type: object
        additionalProperties: false
        default: {}
        properties:
          mem_mb: {$ref: "#/definitions/positive", default: 250}
          s: {$ref: "#/definitions/nonneg", default: 3.0}
      scene:
        type: object
        additionalProperties: false
        default: {}
        properties:
          mem_mb: {$ref: "#/definitions/positive", default: 250}
          s: {$ref: "#/definitions/nonneg", default: 3.0}
      sweep:
        type: object
        additionalProperties: false
        default: {}
        properties:
          mem_mb: {$ref: "#/definitions/positive", default: 250}
          s: {$ref: "#/definitions/nonneg", default: 2.5}
          cpu_s_per_kstep:
            $ref: "#/definitions/nonneg"
            default: 0.036
            description: CPU seconds per 1000 simulated steps of one candidate (the sweep runs (coarse.n + fine.n) duration_s / timestep_s), shared by the threads
      label:
        type: object
        additionalProperties: false
        default: {}
        properties:
          mem_mb: {$ref: "#/definitions/positive", default: 200}
          s: {$ref: "#/definitions/nonneg", default: 2.0}
      shard:
        type: object
        additionalProperties: false
        default: {}
        properties:
          mem_mb: {$ref: "#/definitions/positive", default: 150}
          s: {$ref: "#/definitions/nonneg", default: 2.0}
          s_per_sample: {$ref: "#/definitions/nonneg", default: 0.02, description: per sample of the shard}
      label_shard:
        type: object
        additionalProperties: false
        default: {}
        properties:
          mem_mb: {$ref: "#/definitions/positive", default: 350}
          s: {$ref: "#/definitions/nonneg", default: 3.0}
          s_per_sample: {$ref: "#/definitions/nonneg", default: 0.55, description: per sample of the shard, besides its sweep}
          cpu_s_per_kstep: {$ref: "#/definitions/nonneg", default: 0.036, description: per 1000 simulated steps of each sample's sweep (as sweep's)}
      summary:
        type: object
        additionalProperties: false
        default: {}
        properties:
          mem_mb: {$ref: "#/definitions/positive", default: 150}
          mb_per_sample: {$ref: "#/definitions/nonneg", default: 0.012, description: per sample of the dataset}
          s: {$ref: "#/definitions/nonneg", default: 3.0}
          s_per_sample: {$ref: "#/definitions/nonneg", default: 0.0002, description: per sample of the dataset}
      report:
        type: object
        additionalProperties: false
        default: {}
        properties:
          mem_mb: {$ref: "#/definitions/positive", default: 500}
          mb_per_sample: {$ref: "#/definitions/nonneg", default: 0.028, description: per sample of the dataset}
          s: {$ref: "#/definitions/nonneg", default: 10.0}
          s_per_sample: {$ref: "#/definitions/nonneg", default: 0.004, description: per sample of the dataset}
      points:
        type: object
        additionalProperties: false
        default: {}
        properties:
          mem_mb: {$ref: "#/definitions/positive", default: 600}
          s: {$ref: "#/definitions/nonneg", default: 3.0}
          s_per_kpoint: {$ref: "#/definitions/nonneg", default: 0.7, description: per 1000 points (points.n_points) of each sample of the shard}
      train_model:
        type: object
        additionalProperties: false
        default: {}
        properties:
          mem_mb: {$ref: "#/definitions/positive", default: 500}
          mb_per_batch_kpoint: {$ref: "#/definitions/nonneg", default: 35.0, description: per 1000 points of each sample of a batch (train.batch_size)}
          s: {$ref: "#/definitions/nonneg", default: 10.0}
          cpu_s_per_kpoint_epoch: {$ref: "#/definitions/nonneg", default: 0.13, description: CPU seconds per epoch and 1000 points of each sample of the dataset}
      evaluate_model:
        type: object
        additionalProperties: false
        default: {}
        properties:
          mem_mb: {$ref: "#/definitions/positive", default: 500}
          mb_per_batch_kpoint: {$ref: "#/definitions/nonneg", default: 2.0, description: per 1000 points of each sample of a batch}
          s: {$ref: "#/definitions/nonneg", default: 5.0}
          cpu_s_per_kpoint_draw: {$ref: "#/definitions/nonneg", default: 0.05, description: CPU seconds per latent draw (train.eval_draws) and 1000 points of each sample of the dataset}
      model_report:
        type: object
        additionalProperties: false
        default: {}
        properties:
          mem_mb: {$ref: "#/definitions/positive", default: 700}
          s: {$ref: "#/definitions/nonneg", default: 15.0}
      grasp_metrics:
        type: object
        additionalProperties: false
        default: {}
        properties:
          mem_mb: {$ref: "#/definitions/positive", default: 550}
          s: {$ref: "#/definitions/nonneg", default: 2.0}
          cpu_s_per_sample: {$ref: "#/definitions/nonneg", default: 1.36, description: CPU seconds per grasp of the shard (SD, PD, CR, both IVs), shared by the threads}
      grasp_metrics_summary:
        type: object
        additionalProperties: false
        default: {}
        properties:
          mem_mb: {$ref: "#/definitions/positive", default: 200}
          mb_per_sample: {$ref: "#/definitions/nonneg", default: 0.01, description: per sample of the dataset}
          s: {$ref: "#/definitions/nonneg", default: 2.0}
          s_per_sample: {$ref: "#/definitions/nonneg", default: 0.001, description: per sample of the dataset}
      optimise_object:
        type: object
        additionalProperties: false
        default: {}
        description: both methods' grasps of one object (optimise.rotations x optimise.draws each), optimised and labelled
        properties:
          mem_mb: {$ref: "#/definitions/positive", default: 520}
          mb_per_batch_grasp: {$ref: "#/definitions/nonneg", default: 7.0, description: per grasp of a batch (optimise.batch_size)}
          s: {$ref: "#/definitions/nonneg", default: 10.0}
          cpu_s_per_batch_kiteration: {$ref: "#/definitions/nonneg", default: 112.0, description: CPU seconds per batch (of optimise.batch_size grasps) and 1000 optimisation steps (optimise.init_iterations + iterations), whatever its grasps}
          cpu_s_per_grasp_kiteration: {$ref: "#/definitions/nonneg", default: 6.25, description: CPU seconds per grasp of a batch and 1000 optimisation steps}
          cpu_s_per_kstep: {$ref: "#/definitions/nonneg", default: 0.036, description: per 1000 simulated steps of each grasp's labelling sweep (as sweep's)}
      optimise_metrics:
        type: object
        additionalProperties: false
        default: {}
        properties:
          mem_mb: {$ref: "#/definitions/positive", default: 550}
          s: {$ref: "#/definitions/nonneg", default: 2.0}
          cpu_s_per_sample: {$ref: "#/definitions/nonneg", default: 1.36, description: CPU seconds per grasp of the object and method (as grasp_metrics')}
      optimise_summary:
        type: object
        additionalProperties: false
        default: {}
        properties:
          mem_mb: {$ref: "#/definitions/positive", default: 200}
          s: {$ref: "#/definitions/nonneg", default: 2.5}
          s_per_sample: {$ref: "#/definitions/nonneg", default: 0.001, description: per generated grasp of the method}
      optimise_report:
        type: object
        additionalProperties: false
        default: {}
        properties:
          mem_mb: {$ref: "#/definitions/positive", default: 300}
          mb_per_sample: {$ref: "#/definitions/nonneg", default: 0.028, description: per generated grasp (as report's)}
          s: {$ref: "#/definitions/nonneg", default: 5.0}
          s_per_sample: {$ref: "#/definitions/nonneg", default: 0.004, description: per generated grasp (as report's)}
