$schema: "https://json-schema.org/draft/2020-12/schema"
title: forcelabel sample manifest row
description: >
  One row of a sample manifest (TSV with a header row, or Parquet): one right or left
  hand in contact with one rigid object (docs/method.md 1). Relative paths are relative to
  the manifest's folder. Meshes are in metres, in any format trimesh reads; the hand
  mesh is in the world frame, the object mesh in the object's own frame, placed in the
  world by the pose (obj_x, obj_y, obj_z; obj_qw, obj_qx, obj_qy, obj_qz). The hand is
  given either as a mesh (hand_mesh and hand_labels) or by MANO parameters
  (mano_global_orient, mano_hand_pose, mano_transl; optionally mano_betas,
  mano_v_template, mano_model), posed with the user's own MANO model of its side when a
  stage needs it; a row gives one of the two. In a TSV file a list cell holds its numbers
  separated by spaces or commas. Checks that a schema cannot express (files, unit
  quaternion, finiteness, duplicate ids, a row giving both hands) are made by
  forcelabel.datasets.manifest. Extra columns are allowed and ignored.
type: object
properties:
  sample_id:
    type: string
    description: unique id of the sample, safe as a file name and as a command-line argument
    # letters, digits, '_', '.', '-'; not '.' or '..'; not starting with '-' (an option)
    pattern: "^(?!\\.{1,2}$)(?!-)[A-Za-z0-9_.-]+$"
  hand_mesh:
    type: string
    minLength: 1
    description: hand surface mesh (world frame, metres)
  hand_labels:
    type: string
    minLength: 1
    description: per-vertex part labels of the hand mesh, .npy int array (V,) or .txt one integer per line
  side:
    type: string
    enum: [right, left]
    description: which hand; a left hand is mirrored to a right one (x -> -x)
  object_id:
    type: string
    minLength: 1
    description: id of the object; the same id must always name the same mesh
  object_mesh:
    type: string
    minLength: 1
    description: object mesh in the object's own frame (metres)
  obj_x: {type: number, description: object position in the world frame (m)}
  obj_y: {type: number, description: object position in the world frame (m)}
  obj_z: {type: number, description: object position in the world frame (m)}
  obj_qw: {type: number, description: object orientation, unit quaternion (w first, as MuJoCo)}
  obj_qx: {type: number, description: object orientation, unit quaternion (w first, as MuJoCo)}
  obj_qy: {type: number, description: object orientation, unit quaternion (w first, as MuJoCo)}
  obj_qz: {type: number, description: object orientation, unit quaternion (w first, as MuJoCo)}
  mano_global_orient:
    type: array
    items: {type: number}
    minItems: 3
    maxItems: 3
    description: MANO global rotation, axis-angle (rad) about the wrist (world frame)
  mano_hand_pose:
    type: array
    items: {type: number}
    minItems: 45
    maxItems: 45
    description: >
      MANO joint rotations, 15 x 3 axis-angle (rad), the full pose with a flat mean
      (zero is the flat template hand: smplx's flat_hand_mean=True; GRAB's fullpose,
      HO-3D's handPose[3:])
  mano_transl:
    type: array
    items: {type: number}
    minItems: 3
    maxItems: 3
    description: MANO translation (m), added after the rotations
  mano_betas:
    type: array
    items: {type: number}
    minItems: 1
    maxItems: 10
    description: MANO shape coefficients (left hands get the known left shapedirs fix)
  mano_v_template:
    type: string
    minLength: 1
    description: the subject's own hand template (GRAB's vtemp), a mesh in MANO's topology (metres)
  mano_model:
    type: string
    minLength: 1
    description: >
      the folder holding the user's MANO_RIGHT.pkl and MANO_LEFT.pkl; default: the
      config's hand.mano_path
anyOf:
  - required: [hand_mesh, hand_labels]
  - required: [mano_global_orient, mano_hand_pose, mano_transl]
required:
  - sample_id
  - side
  - object_id
  - object_mesh
  - obj_x
  - obj_y
  - obj_z
  - obj_qw
  - obj_qx
  - obj_qy
  - obj_qz
additionalProperties: true
