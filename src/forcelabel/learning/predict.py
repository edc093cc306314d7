"""Inference: contact, part and force maps drawn for an object (the grasp optimiser's input).

``forcelabel predict --model DIR --object MESH --out DIR [--draws N]`` samples the
object's surface (``points.n_points`` points of the model's training settings, seeded),
places it in the world by ``--quaternion`` (w, x, y, z; default the identity: the
mesh's own frame is the world's, gravity (0, 0, -9.81) as always), and draws ``N``
sets of maps from the cVAE's prior, each stage fed by the one before
(:meth:`forcelabel.learning.model.cvae.ForceCVAE.sample`). Written to ``--out``:

- ``maps.parquet``: a row per draw (``draw``), the points and normals (object frame,
  m) and the maps: ``contact`` C_i, ``part`` h_i, ``force`` F_i (N, the expected
  force of the class probabilities, 0 where C_i <= C_th), ``force_class`` (argmax, 0
  where C_i <= C_th); the bin edges and the model in the metadata;
- ``draw-XX-contact.ply``, ``draw-XX-part.ply``, ``draw-XX-force.ply``: the same
  points coloured by each map (contact: white to red; part: a colour per part;
  force: log scale, dark to bright), every map also as a vertex property.

A left hand's maps: mirror the mesh (x -> -x) with ``--mirror``, as the labels of
left samples are (:mod:`forcelabel.learning.points`); the maps are then on the mirrored
object and its points are written mirrored back onto the original.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import torch

from forcelabel.learning.model.cvae import ForceCVAE, ModelSpec
from forcelabel.tables import write_table

N_PARTS = 16


def load_model(model_dir, device=None) -> tuple[ForceCVAE, dict]:
    """The trained model of ``model_dir`` (eval mode) and its checkpoint's metadata."""
    from forcelabel.learning.train import MODEL_FILE, MODEL_FORMAT, ModelFileError, default_device, load_weights

    device = torch.device(device) if device is not None else default_device()
    path = Path(model_dir) / MODEL_FILE
    ckpt = load_weights(path, map_location=device)  # weights only: a model from elsewhere runs no code
    if ckpt.get("format") != MODEL_FORMAT:
        raise ModelFileError(path, f"not a forcelabel model file (format {ckpt.get('format')!r}, not {MODEL_FORMAT!r})")
    spec = ModelSpec(**ckpt["spec"])
    model = ForceCVAE(spec, torch.tensor(ckpt["class_values"]))
    model.load_state_dict(ckpt["state_dict"])
    model.to(device).eval()
    meta = {k: v for k, v in ckpt.items() if k != "state_dict"}
    meta["device"] = device
    return model, meta


def model_frame(points, normals, com, rotation) -> tuple[np.ndarray, np.ndarray]:
    """Object-frame points and normals in the model frame: R (p - com), R n."""
    return (np.asarray(points) - com) @ rotation.T, np.asarray(normals) @ rotation.T


def predict_maps(
    model: ForceCVAE,
    meta: dict,
    points: np.ndarray,
    normals: np.ndarray,
    com: np.ndarray,
    rotation: np.ndarray | None = None,
    draws: int = 5,
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """``draws`` maps of an object's points (object frame; pure apart from the model).

    Returns contact (D, N), part (D, N), force (D, N) N, force_class (D, N).
    """
    rotation = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
    device = meta["device"]
    xyz, nrm = model_frame(points, normals, com, rotation)
    gravity = np.asarray(meta["gravity_m_s2"], dtype=np.float64)  # world = model frame's
    c_th = float(meta["points"]["contact_threshold"])
    gen = torch.Generator(device=device).manual_seed(int(seed))
    out = {"contact": [], "part": [], "force": [], "force_class": []}
    x = torch.as_tensor(xyz, dtype=torch.float32, device=device)[None]
    n = torch.as_tensor(nrm, dtype=torch.float32, device=device)[None]
    g = torch.as_tensor(gravity, dtype=torch.float32, device=device)[None]
    for _ in range(draws):
        res = model.sample(x, n, g, generator=gen)
        contact = res["contact"][0].cpu().numpy()
        mask = contact > c_th
        out["contact"].append(contact)
        out["part"].append(res["part"][0].cpu().numpy())
        out["force"].append(np.where(mask, res["force"][0].cpu().numpy(), 0.0))
        out["force_class"].append(np.where(mask, res["force_class"][0].cpu().numpy(), 0))
    return {k: np.stack(v) for k, v in out.items()}


# ---------------------------------------------------------------------------- output


def _colours_contact(c: np.ndarray) -> np.ndarray:
    c = np.clip(c, 0, 1)[:, None]
    return (255 * ((1 - c) * np.array([1.0, 1.0, 1.0]) + c * np.array([0.85, 0.05, 0.05]))).astype(np.uint8)


def _colours_part(p: np.ndarray) -> np.ndarray:
    import matplotlib

    cmap = matplotlib.colormaps["tab20"]
    return (255 * np.array([cmap(int(k) % 20)[:3] for k in p])).astype(np.uint8)


def _colours_force(f: np.ndarray, edges: np.ndarray) -> np.ndarray:
    import matplotlib

    cmap = matplotlib.colormaps["inferno"]
    lo, hi = np.log(edges[0]), np.log(edges[-1])
    t = np.clip((np.log(np.maximum(f, edges[0])) - lo) / (hi - lo), 0, 1)
    rgb = np.array([cmap(0.15 + 0.85 * v)[:3] for v in t])
    rgb[f <= 0] = 0.8  # no force: grey
    return (255 * rgb).astype(np.uint8)


def write_ply(path, points, normals, colours, props: dict[str, np.ndarray]) -> None:
    """A binary little-endian PLY point cloud: xyz, normals, RGB and float/int props."""
    from forcelabel.files import write_bytes_atomic

    n = len(points)
    fields = [("x", "f4"), ("y", "f4"), ("z", "f4"), ("nx", "f4"), ("ny", "f4"), ("nz", "f4"),
              ("red", "u1"), ("green", "u1"), ("blue", "u1")]
    ply_type = {"f4": "float", "u1": "uchar", "i4": "int"}
    for name, arr in props.items():
        fields.append((name, "i4" if np.issubdtype(np.asarray(arr).dtype, np.integer) else "f4"))
    data = np.zeros(n, dtype=[(k, "<" + t) for k, t in fields])
    for k, col in zip(("x", "y", "z"), np.asarray(points).T):
        data[k] = col
    for k, col in zip(("nx", "ny", "nz"), np.asarray(normals).T):
        data[k] = col
    for k, col in zip(("red", "green", "blue"), np.asarray(colours).T):
        data[k] = col
    for name, arr in props.items():
        data[name] = arr
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {n}"]
    header += [f"property {ply_type[t]} {k}" for k, t in fields]
    header += ["end_header"]
    write_bytes_atomic(path, ("\n".join(header) + "\n").encode() + data.tobytes())


def maps_table(points, normals, maps: dict, meta: dict) -> pa.Table:
    from forcelabel.learning.points import _VEC3

    d, n = maps["contact"].shape

    def vec_list(a):
        flat = pa.array(np.tile(np.asarray(a, np.float32).reshape(-1), d), pa.float32())
        inner = pa.FixedSizeListArray.from_arrays(flat, 3)
        return pa.ListArray.from_arrays(pa.array(np.arange(d + 1, dtype=np.int32) * n), inner, type=pa.list_(_VEC3))

    def lst(a, t):
        return pa.ListArray.from_arrays(pa.array(np.arange(d + 1, dtype=np.int32) * n), pa.array(a.reshape(-1), t))

    table = pa.table(
        {
            "draw": pa.array(np.arange(d, dtype=np.int32)),
            "points": vec_list(points),
            "normals": vec_list(normals),
            "contact": lst(maps["contact"].astype(np.float32), pa.float32()),
            "part": lst(maps["part"].astype(np.int8), pa.int8()),
            "force": lst(maps["force"].astype(np.float64), pa.float64()),
            "force_class": lst(maps["force_class"].astype(np.int8), pa.int8()),
        }
    )
    md = {
        "forcelabel.table": "predicted_maps",
        "forcelabel.force_bin_edges": json.dumps(list(meta["force_bin_edges"])),
        "forcelabel.points": json.dumps(meta["points"], sort_keys=True),
    }
    return table.replace_schema_metadata({k.encode(): v.encode() for k, v in md.items()})


def run_predict(model_dir, mesh, out_dir, draws: int = 5, seed: int = 0, quaternion=None, mirror: bool = False,
                device=None) -> list[Path]:
    """Edge: sample the maps of mesh ``mesh`` and write them to ``out_dir``; the files.
    ``device``: a torch device name (None: the GPU when torch sees one)."""
    from forcelabel.learning.points import sample_surface
    from forcelabel.meshes import centre_of_mass, mirror_left, quat_to_matrix, read_checked_mesh

    model, meta = load_model(model_dir, device)
    vertices, faces = read_checked_mesh(mesh)
    if mirror:
        vertices, faces = mirror_left(vertices, faces)
    points, normals = sample_surface(vertices, faces, int(meta["points"]["n_points"]), int(seed))
    com = centre_of_mass(vertices, faces)
    rotation = None if quaternion is None else quat_to_matrix(np.asarray(quaternion, dtype=np.float64))
    maps = predict_maps(model, meta, points, normals, com, rotation, draws, seed)
    if mirror:  # back onto the original object
        points, normals = points * [-1, 1, 1], normals * [-1, 1, 1]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    write_table(out_dir / "maps.parquet", maps_table(points, normals, maps, meta))
    written.append(out_dir / "maps.parquet")
    edges = np.asarray(meta["force_bin_edges"])
    for k in range(draws):
        props = {"contact": maps["contact"][k], "part": maps["part"][k].astype(np.int32),
                 "force": maps["force"][k], "force_class": maps["force_class"][k].astype(np.int32)}
        colours = {
            "contact": _colours_contact(maps["contact"][k]),
            "part": _colours_part(maps["part"][k]),
            "force": _colours_force(maps["force"][k], edges),
        }
        for name, rgb in colours.items():
            path = out_dir / f"draw-{k:02d}-{name}.ply"
            write_ply(path, points, normals, rgb, props)
            written.append(path)
    return written
