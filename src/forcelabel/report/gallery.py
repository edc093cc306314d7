"""Stage 6, the label report: the gallery (the appendix's Fig. 6), labelled samples
drawn with their contact forces.

Each panel draws, with matplotlib's 3D axes (software, headless):

- the hand's part hulls and the object's hulls as the sample's scene holds them
  (``scenes/<sample>/scene.xml``, compiled by MuJoCo: exactly the geometry that was
  simulated; a left hand's scene, simulated mirrored, mirrored back as its labels
  are), opaque and shaded, depth-sorted together, on a ground grid (a 1-2-5 step
  in cm, written in the legend) just under the lowest of them;
- the object at its pose *at the label frame* (the samples table's
  ``object_position``, ``object_quaternion``);
- every contact force of the hand on the object as an arrow from its contact point,
  coloured by finger, scaled per sample so that the largest is
  ``report.arrow_size_fraction`` of the object's size (:func:`arrow_scale`; the
  scale, cm per N, is written under the panel);
- gravity m g as a grey arrow at the object's centre of mass, at the same scale but
  at most ``report.gravity_max_fraction`` of the object's size (the panel says
  where it was shortened).

A panel is 800 x 800 px (``PANEL_IN`` at ``report.dpi`` 100); the 3-D page of the
sample (:mod:`forcelabel.report.interactive`) draws the same :class:`PanelScene`.

The view looks horizontally across the line from the hand to the object (the
camera at 20 degrees elevation), so that hand, object and the forces between them
are side by side. Where a sample's scene folder is missing (``shard.keep_scenes:
false``, or shards copied without their scenes) the panel draws the contacts and
forces without meshes, says so, and puts gravity at the contacts' centroid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.colors import LightSource, to_rgba
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from forcelabel.config import ReportSettings
from forcelabel.report.figures import (
    FINGER_COLOURS,
    GRAVITY_COLOUR,
    HAND_COLOUR,
    OBJECT_COLOUR,
    finger_of,
    new_figure,
    style,
)

ELEVATION_DEG = 20.0
PANEL_IN = (8.0, 8.0)  # 800 x 800 px at report.dpi 100
GROUND_COLOUR = "#b8b8b8"


@dataclass
class SceneGeometry:
    """A scene's triangles: the hand's in the world frame, the object's in its body
    frame (origin at its centre of mass), and the object's initial pose."""

    hand_tris: np.ndarray  # (F, 3, 3) m, world
    object_tris: np.ndarray  # (G, 3, 3) m, body frame
    body_pos: np.ndarray  # (3,) initial position of the centre of mass, world
    body_rot: np.ndarray  # (3, 3) initial orientation, body -> world
    object_com: np.ndarray  # (3,) the centre of mass in the object's own frame


def scene_xml(scenes_dir: str | Path, sample_id: str) -> Path:
    return Path(scenes_dir) / sample_id / "scene.xml"


def viewer_command(scenes_dir: str | Path, sample_id: str) -> str:
    """The command that opens a sample in MuJoCo's viewer at its label frame:
    ``forcelabel view SAMPLE``, with ``--results`` only where the scenes are not in
    the default results folder (and ``--scenes`` where their folder is not named
    scenes)."""
    from forcelabel.report.data import DEFAULT_RESULTS

    scenes_dir = Path(scenes_dir)
    if scenes_dir.name != "scenes":
        return f"forcelabel view {sample_id} --scenes {scenes_dir}"
    if scenes_dir.parent == Path(DEFAULT_RESULTS):
        return f"forcelabel view {sample_id}"
    return f"forcelabel view {sample_id} --results {scenes_dir.parent}"


def load_geometry(scene_dir: str | Path) -> SceneGeometry | None:
    """The triangles of a scene folder, or None where it holds no scene."""
    import mujoco

    from forcelabel.labelling.scene import index_scene, load_model

    scene_dir = Path(scene_dir)
    if not (scene_dir / "scene.xml").is_file():
        return None
    model = load_model(scene_dir)
    index = index_scene(model)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    body_pos = data.xpos[index.object_body].copy()
    body_rot = data.xmat[index.object_body].reshape(3, 3).copy()
    hand, obj = [], []
    hand_geoms = set(index.hand_geoms.tolist())
    for g in range(model.ngeom):
        if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:
            continue
        m = model.geom_dataid[g]
        verts = model.mesh_vert[model.mesh_vertadr[m] : model.mesh_vertadr[m] + model.mesh_vertnum[m]]
        faces = model.mesh_face[model.mesh_faceadr[m] : model.mesh_faceadr[m] + model.mesh_facenum[m]]
        world = data.geom_xpos[g] + verts.astype(np.float64) @ data.geom_xmat[g].reshape(3, 3).T
        tris = world[faces]
        if g in hand_geoms:
            hand.append(tris)
        elif model.geom_bodyid[g] == index.object_body:
            obj.append((tris - body_pos) @ body_rot)
    empty = np.zeros((0, 3, 3))
    return SceneGeometry(
        hand_tris=np.concatenate(hand) if hand else empty,
        object_tris=np.concatenate(obj) if obj else empty,
        body_pos=body_pos,
        body_rot=body_rot,
        object_com=index.object_com.copy(),
    )


def mirrored(geometry: SceneGeometry) -> SceneGeometry:
    """The geometry of a mirrored simulation (a left hand's) in the frames the user gave."""
    from forcelabel.meshes import REFLECT

    m = np.diag(REFLECT)
    return SceneGeometry(
        hand_tris=geometry.hand_tris * REFLECT,
        object_tris=geometry.object_tris * REFLECT,
        body_pos=geometry.body_pos * REFLECT,
        body_rot=m @ geometry.body_rot @ m,
        object_com=geometry.object_com * REFLECT,
    )


def wrap_path(text: str, width: int) -> list[str]:
    """``text`` in lines of at most ``width`` characters, broken after a space or a
    slash where it can be (a path stays readable and copyable), else anywhere."""
    import re

    tokens = re.findall(r"[^ /]*[ /]|[^ /]+$", text)
    lines, line = [], ""
    for tok in tokens:
        while len(tok) > width:
            if line:
                lines.append(line)
                line = ""
            lines.append(tok[:width])
            tok = tok[width:]
        if len(line) + len(tok) > width:
            lines.append(line)
            line = ""
        line += tok
    if line:
        lines.append(line)
    return [ln.rstrip() for ln in lines] or [""]


def _shading(tris: np.ndarray) -> np.ndarray:
    """Lambert shading (0.45..1) of each triangle under one light from above-left;
    either side of a face is lit alike (hull faces are not all wound one way)."""
    normals = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)
    light = LightSource(azdeg=315, altdeg=55).direction
    return 0.45 + 0.55 * np.abs(normals @ light)


def arrow_segments(tails: np.ndarray, vectors: np.ndarray, view: np.ndarray) -> np.ndarray:
    """Line segments (3 per arrow: shaft and two barbs) of 3D arrows whose heads open
    in the plane facing the camera (``view``: unit vector towards it), so that no
    head collapses onto its shaft, whatever the arrow's direction (matplotlib's own
    3D quiver puts a vertical arrow's head in a fixed plane). Barbs are 15 degrees
    off the shaft, a quarter of its length, at most 12 mm."""
    segments = []
    c, s = math.cos(math.radians(15)), math.sin(math.radians(15))
    for tail, vec in zip(np.asarray(tails, dtype=np.float64), np.asarray(vectors, dtype=np.float64)):
        length = float(np.linalg.norm(vec))
        tip = tail + vec
        segments.append([tail, tip])
        if length <= 0:
            continue
        d = vec / length
        side = np.cross(d, view)
        if np.linalg.norm(side) < 1e-9:
            side = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
        side /= np.linalg.norm(side)
        head = min(0.25 * length, 0.012)
        segments.append([tip, tip - head * (c * d + s * side)])
        segments.append([tip, tip - head * (c * d - s * side)])
    return np.asarray(segments).reshape(-1, 2, 3)


def _arrows(ax, tails, vectors, view, colour, width: float, zorder: int) -> None:
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    segments = arrow_segments(tails, vectors, view)
    if len(segments):
        ax.add_collection3d(Line3DCollection(segments, colors=colour, linewidths=width, zorder=zorder,
                                             capstyle="round"))


@dataclass(frozen=True)
class ArrowScale:
    """How a sample's forces are drawn (the static panel and the 3-D page alike).

    m_per_n: arrow length per newton (m/N), so that the largest contact force's
    arrow is ``report.arrow_size_fraction`` of the object's size; gravity_m: the
    gravity arrow's vector (3,) m, at the same scale but at most
    ``report.gravity_max_fraction`` of the object's size (``gravity_shortened``
    where that cut it); largest_n: the largest contact force (N); size_m: the
    object's size (the largest extent of its hulls, m).
    """

    m_per_n: float
    gravity_m: np.ndarray
    gravity_shortened: bool
    largest_n: float
    size_m: float

    def text(self, weight_n: float) -> str:
        """The scale in words, for a caption."""
        if self.largest_n <= 0:
            return (f"No contact forces; gravity ({weight_n:.3g} N) drawn "
                    f"{100 * np.linalg.norm(self.gravity_m):.3g} cm long ({100 * self.m_per_n:.3g} cm per N).")
        out = (f"Arrows {100 * self.m_per_n:.3g} cm per N: the largest contact force, {self.largest_n:.3g} N, "
               f"is {100 * self.largest_n * self.m_per_n:.3g} cm long.")
        if self.gravity_shortened:
            out += (f" Gravity ({weight_n:.3g} N) shortened to {100 * np.linalg.norm(self.gravity_m):.3g} cm "
                    f"(to scale: {100 * weight_n * self.m_per_n:.3g} cm).")
        return out


def arrow_scale(force_world: np.ndarray, weight_n: np.ndarray, size_m: float, report: ReportSettings) -> ArrowScale:
    """The arrows' scale of one sample (see :class:`ArrowScale`): ``force_world``
    (n, 3) N the contact forces, ``weight_n`` (3,) N gravity m g, ``size_m`` the
    object's size (m); ``report.arrow_size_fraction`` and ``report.gravity_max_fraction``
    the arrows' lengths. With no contact force the scale is gravity's."""
    force_world = np.asarray(force_world, dtype=np.float64).reshape(-1, 3)
    weight = np.asarray(weight_n, dtype=np.float64)
    largest = float(np.linalg.norm(force_world, axis=1).max(initial=0.0))
    reference = largest if largest > 0 else float(np.linalg.norm(weight))
    m_per_n = float(report.arrow_size_fraction) * size_m / reference if reference > 0 else 0.0
    gravity = weight * m_per_n
    cap = float(report.gravity_max_fraction) * size_m
    length = float(np.linalg.norm(gravity))
    shortened = length > cap
    if shortened:
        gravity = gravity * (cap / length)
    return ArrowScale(m_per_n, gravity, bool(shortened), largest, float(size_m))


def nice_step(span_m: float, squares: int = 6) -> float:
    """A 1-2-5 grid step (m) of about ``span_m / squares``."""
    raw = max(span_m / squares, 1e-4)
    exp = math.floor(math.log10(raw))
    for m in (1.0, 2.0, 5.0, 10.0):
        if m * 10**exp >= raw:
            return m * 10**exp
    return 10.0 ** (exp + 1)


@dataclass
class PanelScene:
    """One sample's drawing in the world frame at its label frame (m, N): hand and
    object triangles (F, 3, 3), the contacts' points (n, 3), forces (n, 3) and parts
    (n,), the arrows' scale, the gravity arrow's tail ``com`` (3,), the ground's
    height and grid step (m), and a note where the scene was not found."""

    hand_tris: np.ndarray
    object_tris: np.ndarray
    point_world: np.ndarray
    force_world: np.ndarray
    part_id: np.ndarray
    scale: ArrowScale
    com: np.ndarray
    ground_z: float
    grid_m: float
    note: str = ""


def panel_scene(
    geometry: SceneGeometry | None,
    pose: tuple[np.ndarray, np.ndarray] | None,
    point_world: np.ndarray,
    force_world: np.ndarray,
    part_id: np.ndarray,
    weight_n: np.ndarray,
    report: ReportSettings,
) -> PanelScene:
    """What a sample's panel and 3-D page draw (pure). ``pose``: the object's
    orientation (3, 3) and centre of mass (3,) m at the label frame; forces in N,
    points in m; the arrows scaled by ``report`` (:func:`arrow_scale`). Without a
    scene the object's size is the contacts' extent (10 cm where they are fewer
    than two) and gravity sits at their centroid."""
    point_world = np.asarray(point_world, dtype=np.float64).reshape(-1, 3)
    force_world = np.asarray(force_world, dtype=np.float64).reshape(-1, 3)
    part_id = np.asarray(part_id, dtype=np.int64)
    note = ""
    if geometry is not None:
        rot, com = pose if pose is not None else (geometry.body_rot, geometry.body_pos)
        obj_tris = geometry.object_tris @ rot.T + com
        hand_tris = geometry.hand_tris
    else:
        obj_tris = hand_tris = np.zeros((0, 3, 3))
        com = point_world.mean(axis=0) if len(point_world) else np.zeros(3)
        note = "no scene found: meshes not drawn; gravity at the contacts' centroid"
    sized = obj_tris.reshape(-1, 3) if obj_tris.size else point_world
    size = float((sized.max(axis=0) - sized.min(axis=0)).max()) if len(sized) > 1 else 0.0
    size = size if size > 0 else 0.1
    scale = arrow_scale(force_world, weight_n, size, report)
    cloud = [a.reshape(-1, 3) for a in (hand_tris, obj_tris, point_world) if a.size]
    cloud = np.concatenate(cloud + [com[None], (com + scale.gravity_m)[None]])
    span = float((cloud.max(axis=0) - cloud.min(axis=0))[:2].max())
    grid = nice_step(max(span, size))
    ground_z = float(cloud[:, 2].min()) - 0.25 * grid
    return PanelScene(hand_tris, obj_tris, point_world, force_world, part_id, scale, np.asarray(com, dtype=np.float64),
                      ground_z, grid, note)


def sample_panel(scene: PanelScene, weight_n: float, title: str, subtitle: str) -> Figure:
    """One gallery panel of ``scene`` (see the module docstring): opaque shaded hulls on
    a ground grid, the contact forces and gravity as arrows at ``scene.scale``, a
    scale bar, and the scale in words under it."""
    s = scene
    tips = s.point_world + s.force_world * s.scale.m_per_n
    cloud = [a.reshape(-1, 3) for a in (s.hand_tris, s.object_tris, s.point_world, tips) if a.size]
    cloud += [s.com[None], (s.com + s.scale.gravity_m)[None]]
    cloud = np.concatenate(cloud)
    lo, hi = cloud.min(axis=0), cloud.max(axis=0)
    lo[2] = min(lo[2], s.ground_z)
    centre = (lo + hi) / 2
    half = max(float((hi - lo).max()) / 2 * 1.02, 0.02)

    hand_centre = s.hand_tris.reshape(-1, 3).mean(axis=0) if s.hand_tris.size else centre
    towards = s.com - hand_centre
    azim = math.degrees(math.atan2(towards[1], towards[0])) + 90.0 if np.hypot(*towards[:2]) > 1e-6 else -60.0

    el, az = math.radians(ELEVATION_DEG), math.radians(azim)
    view = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    with style():
        fig = new_figure(*PANEL_IN)
        ax = fig.add_axes((0.0, 0.1, 1.0, 0.8), projection="3d", computed_zorder=False)
        from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

        # the ground: a grid of grid_m squares under everything, and a scale bar on it
        g = s.grid_m
        n = int(math.ceil(half / g)) + 1
        gx, gy = round(centre[0] / g) * g, round(centre[1] / g) * g
        lines = []
        for i in range(-n, n + 1):
            lines.append([[gx + i * g, gy - n * g, s.ground_z], [gx + i * g, gy + n * g, s.ground_z]])
            lines.append([[gx - n * g, gy + i * g, s.ground_z], [gx + n * g, gy + i * g, s.ground_z]])
        ax.add_collection3d(Line3DCollection(lines, colors=GROUND_COLOUR, linewidths=0.6, zorder=0))
        if s.hand_tris.size or s.object_tris.size:
            tris = np.concatenate([s.hand_tris, s.object_tris])
            colours = np.array([to_rgba(HAND_COLOUR)] * len(s.hand_tris)
                               + [to_rgba(OBJECT_COLOUR)] * len(s.object_tris))
            colours[:, :3] *= _shading(tris)[:, None]
            mesh = Poly3DCollection(tris, facecolors=colours, edgecolors=colours, linewidths=0.2, zorder=1)
            ax.add_collection3d(mesh)
        fingers = []
        for finger, colour in FINGER_COLOURS.items():
            sel = np.array([finger_of(p) == finger for p in s.part_id], dtype=bool)
            if not sel.any():
                continue
            fingers.append(finger)
            pw, fw = s.point_world[sel], s.force_world[sel] * s.scale.m_per_n
            ax.scatter(pw[:, 0], pw[:, 1], pw[:, 2], color=colour, s=9, depthshade=False, zorder=3)
            _arrows(ax, pw, fw, view, colour, 2.0, 4)
        _arrows(ax, s.com[None], s.scale.gravity_m[None], view, GRAVITY_COLOUR, 3.5, 5)
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_zlim(centre[2] - half, centre[2] + half)
        ax.set_box_aspect((1, 1, 1), zoom=1.25)
        ax.view_init(elev=ELEVATION_DEG, azim=azim)
        ax.set_axis_off()
        handles = [Line2D([], [], color=FINGER_COLOURS[f], lw=2.5, label=f) for f in fingers]
        handles.append(Line2D([], [], color=GRAVITY_COLOUR, lw=3.5, label="gravity m g"))
        handles.append(Line2D([], [], color=GROUND_COLOUR, lw=1.5, label=f"ground grid: {100 * g:g} cm squares"))
        fig.legend(handles=handles, loc="lower right", bbox_to_anchor=(0.995, 0.1), fontsize=10, frameon=False,
                   handlelength=1.4, borderaxespad=0.2)
        fig.text(0.5, 0.985, title, ha="center", va="top", fontsize=15, weight="bold")
        fig.text(0.5, 0.945, subtitle, ha="center", va="top", fontsize=12)
        foot = wrap_path(s.scale.text(weight_n), 92) + (wrap_path(s.note, 92) if s.note else [])
        fig.text(0.015, 0.012, "\n".join(foot), ha="left", va="bottom", fontsize=10.5)
    return fig


def thumbnail(img: np.ndarray, width_px: int) -> np.ndarray:
    """``img`` (h, w, 4 uint8) resized to ``width_px`` wide (Lanczos), for the tiled gallery."""
    from PIL import Image

    if img.shape[1] <= width_px:
        return img
    height = int(round(img.shape[0] * width_px / img.shape[1]))
    return np.asarray(Image.fromarray(img).resize((width_px, height), Image.LANCZOS))


def tile(
    stable: list[np.ndarray],
    unstable: list[np.ndarray],
    stable_heading: str,
    unstable_heading: str,
    columns: int = 4,
    dpi: int = 100,
) -> Figure:
    """The gallery: panel images (h, w, 4 uint8, all one size) in a grid, the stable
    samples above, the unstable apart below, each group under its heading."""
    panels = stable + unstable
    ph, pw = (panels[0].shape[:2]) if panels else (int(PANEL_IN[1] * dpi), int(PANEL_IN[0] * dpi))
    heading = int(0.45 * dpi)
    cols = max(1, min(columns, max(len(stable), len(unstable), 1)))
    rows_s = max(1, -(-len(stable) // cols))
    rows_u = max(1, -(-len(unstable) // cols))
    width, height = cols * pw, 2 * heading + (rows_s + rows_u) * ph
    with style():
        fig = new_figure(width / dpi, height / dpi, dpi=dpi)
        y = height
        for group, text, rows in ((stable, stable_heading, rows_s), (unstable, unstable_heading, rows_u)):
            fig.text(8 / width, (y - heading / 2) / height, text, ha="left", va="center", fontsize=11, weight="bold")
            y -= heading
            if not group:
                fig.text(0.5, (y - ph / 2) / height, "none", ha="center", va="center", fontsize=10, color="#777777")
            for k, img in enumerate(group):
                r, c = divmod(k, cols)
                fig.figimage(img, xo=c * pw, yo=y - (r + 1) * ph, origin="upper")
            y -= rows * ph
    return fig
