"""Stage 6, the label report: the gallery's interactive 3-D views, one small
self-contained HTML page per sample.

``gallery/<sample>.html`` draws the sample at its label frame, as the static panel
does (:mod:`forcelabel.report.gallery`): the hand's and the object's hulls (opaque,
flat-shaded), every contact force as an arrow from its contact point coloured by
finger, gravity m g at the object's centre of mass, a ground grid under it all and
the arrows' scale written on the page. Drag turns the view, the wheel zooms,
double-click resets.

It is drawn by a short script of its own on an HTML canvas (2-D context, painter's
order: no WebGL, no library, no network), so a page is tens to hundreds of kB and
opens from disk in any browser; a plotting library would add its 4.6 MB of
JavaScript to every page or need a file beside it. Coordinates are stored in
0.1 mm integers (plenty for a view). Once drawn, the script writes what it drew on
``<body>``: ``data-drawn="true"``, ``data-force-arrows`` (contact-force arrows),
``data-gravity-arrows`` (1), ``data-triangles``, so that a headless browser test
reads it back from the DOM.
"""

from __future__ import annotations

import html
import json

import numpy as np
from matplotlib.colors import to_hex

from forcelabel.report.figures import FINGER_COLOURS, GRAVITY_COLOUR, HAND_COLOUR, OBJECT_COLOUR, finger_of

#: Stored coordinates per metre (0.1 mm steps).
UNITS_PER_M = 10000


def mesh_arrays(tris: np.ndarray) -> dict:
    """Triangles (F, 3, 3) m as an indexed mesh in integer units of 0.1 mm:
    ``{"v": [x, y, z, ...], "f": [i, j, k, ...]}`` (shared corners merged)."""
    tris = np.asarray(tris, dtype=np.float64).reshape(-1, 3)
    if not len(tris):
        return {"v": [], "f": []}
    q = np.round(tris * UNITS_PER_M).astype(np.int64)
    verts, inverse = np.unique(q, axis=0, return_inverse=True)
    return {"v": verts.ravel().tolist(), "f": np.asarray(inverse).ravel().tolist()}


def _units(a) -> list[int]:
    return np.round(np.asarray(a, dtype=np.float64) * UNITS_PER_M).astype(np.int64).ravel().tolist()


def scene_data(
    hand_tris: np.ndarray,
    object_tris: np.ndarray,
    point_world: np.ndarray,
    arrow_world: np.ndarray,
    part_id: np.ndarray,
    force_n: np.ndarray,
    com: np.ndarray,
    gravity_arrow: np.ndarray,
    ground_z: float,
    grid_m: float,
) -> dict:
    """The page's data (plain JSON): meshes (world, m -> 0.1 mm units), one arrow per
    contact (tail ``point_world`` (n, 3) m, vector ``arrow_world`` (n, 3) m as drawn,
    ``force_n`` (n,) N its magnitude, coloured by the finger of ``part_id``), the
    gravity arrow (tail ``com`` (3,), vector ``gravity_arrow`` (3,) m), the ground's
    height (m) and its grid step (m)."""
    arrows = [
        {"p": _units(p), "d": _units(d), "c": FINGER_COLOURS[finger_of(int(k))], "n": round(float(f), 4)}
        for p, d, k, f in zip(np.reshape(point_world, (-1, 3)), np.reshape(arrow_world, (-1, 3)),
                              np.asarray(part_id).ravel(), np.asarray(force_n).ravel())
    ]
    return {
        "units_per_m": UNITS_PER_M,
        "hand": {**mesh_arrays(hand_tris), "c": to_hex(HAND_COLOUR)},
        "object": {**mesh_arrays(object_tris), "c": to_hex(OBJECT_COLOUR)},
        "arrows": arrows,
        "gravity": {"p": _units(com), "d": _units(gravity_arrow), "c": GRAVITY_COLOUR},
        "ground_z": int(round(ground_z * UNITS_PER_M)),
        "grid": int(round(grid_m * UNITS_PER_M)),
    }


SCRIPT = r"""
(function () {
  var D = JSON.parse(document.getElementById('scene-data').textContent);
  var cv = document.getElementById('view'), ctx = cv.getContext('2d');
  var U = D.units_per_m;
  function pts(a) { var o = []; for (var i = 0; i < a.length; i += 3) o.push([a[i] / U, a[i + 1] / U, a[i + 2] / U]); return o; }
  function hex(c) { return [parseInt(c.substr(1, 2), 16), parseInt(c.substr(3, 2), 16), parseInt(c.substr(5, 2), 16)]; }
  var meshes = [D.hand, D.object].map(function (m) { return {v: pts(m.v), f: m.f, c: hex(m.c)}; });
  var all = [];
  meshes.forEach(function (m) { all = all.concat(m.v); });
  D.arrows.forEach(function (a) { var p = pts(a.p)[0], d = pts(a.d)[0]; all.push(p, [p[0] + d[0], p[1] + d[1], p[2] + d[2]]); });
  var gp = pts(D.gravity.p)[0], gd = pts(D.gravity.d)[0];
  all.push(gp, [gp[0] + gd[0], gp[1] + gd[1], gp[2] + gd[2]]);
  var lo = [1e9, 1e9, 1e9], hi = [-1e9, -1e9, -1e9];
  all.forEach(function (p) { for (var k = 0; k < 3; k++) { lo[k] = Math.min(lo[k], p[k]); hi[k] = Math.max(hi[k], p[k]); } });
  var gz = D.ground_z / U, step = D.grid / U;
  lo[2] = Math.min(lo[2], gz);
  var centre = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2];
  var radius = 0.5 * Math.sqrt(Math.pow(hi[0] - lo[0], 2) + Math.pow(hi[1] - lo[1], 2) + Math.pow(hi[2] - lo[2], 2)) || 0.1;
  var yaw0 = -0.6, pitch0 = 0.35, yaw = yaw0, pitch = pitch0, zoom = 1;
  var light = [-0.4, -0.5, 0.77];
  function basis() {
    var cy = Math.cos(yaw), sy = Math.sin(yaw), cp = Math.cos(pitch), sp = Math.sin(pitch);
    var right = [cy, sy, 0], toward = [sy * cp, -cy * cp, sp];
    var up = [-sy * sp, cy * sp, cp];
    return {r: right, u: up, t: toward};
  }
  function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
  function sub(a, b) { return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]; }
  function cross(a, b) { return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]; }
  function draw() {
    var W = cv.width, H = cv.height, B = basis(), s = zoom * 0.46 * Math.min(W, H) / radius;
    function proj(p) { var q = sub(p, centre); return [W / 2 + s * dot(q, B.r), H / 2 - s * dot(q, B.u), dot(q, B.t)]; }
    ctx.fillStyle = '#ffffff'; ctx.fillRect(0, 0, W, H);
    // the ground: a grid at ground_z, step D.grid
    var n = Math.ceil(1.3 * radius / step), gx = Math.round(centre[0] / step) * step, gy = Math.round(centre[1] / step) * step;
    ctx.strokeStyle = '#d0d0d0'; ctx.lineWidth = 1; ctx.beginPath();
    for (var i = -n; i <= n; i++) {
      var a = proj([gx + i * step, gy - n * step, gz]), b = proj([gx + i * step, gy + n * step, gz]);
      ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0], b[1]);
      a = proj([gx - n * step, gy + i * step, gz]); b = proj([gx + n * step, gy + i * step, gz]);
      ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0], b[1]);
    }
    ctx.stroke();
    // the hulls, opaque, far to near
    var tris = [];
    meshes.forEach(function (m) {
      var P = m.v.map(proj);
      for (var i = 0; i < m.f.length; i += 3) {
        var a = m.v[m.f[i]], b = m.v[m.f[i + 1]], c = m.v[m.f[i + 2]];
        var nrm = cross(sub(b, a), sub(c, a)), len = Math.sqrt(dot(nrm, nrm)) || 1;
        var shade = 0.45 + 0.55 * Math.abs(dot(nrm, light)) / len;
        var pa = P[m.f[i]], pb = P[m.f[i + 1]], pc = P[m.f[i + 2]];
        tris.push([(pa[2] + pb[2] + pc[2]) / 3, pa, pb, pc, m.c, shade]);
      }
    });
    tris.sort(function (x, y) { return x[0] - y[0]; });
    tris.forEach(function (t) {
      var col = 'rgb(' + Math.round(t[4][0] * t[5]) + ',' + Math.round(t[4][1] * t[5]) + ',' + Math.round(t[4][2] * t[5]) + ')';
      ctx.fillStyle = col; ctx.strokeStyle = col; ctx.lineWidth = 0.6;
      ctx.beginPath(); ctx.moveTo(t[1][0], t[1][1]); ctx.lineTo(t[2][0], t[2][1]); ctx.lineTo(t[3][0], t[3][1]);
      ctx.closePath(); ctx.fill(); ctx.stroke();
    });
    // the arrows, on top
    function arrow(p, d, colour, width) {
      var a = proj(p), b = proj([p[0] + d[0], p[1] + d[1], p[2] + d[2]]);
      var dx = b[0] - a[0], dy = b[1] - a[1], l = Math.sqrt(dx * dx + dy * dy);
      ctx.strokeStyle = colour; ctx.fillStyle = colour; ctx.lineWidth = width; ctx.lineCap = 'round';
      ctx.beginPath(); ctx.arc(a[0], a[1], width, 0, 2 * Math.PI); ctx.fill();
      if (l < 0.5) return;
      var h = Math.min(0.3 * l, 4 * width + 6), ux = dx / l, uy = dy / l;
      ctx.beginPath(); ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0] - 0.8 * h * ux, b[1] - 0.8 * h * uy); ctx.stroke();
      ctx.beginPath(); ctx.moveTo(b[0], b[1]);
      ctx.lineTo(b[0] - h * ux + 0.45 * h * uy, b[1] - h * uy - 0.45 * h * ux);
      ctx.lineTo(b[0] - h * ux - 0.45 * h * uy, b[1] - h * uy + 0.45 * h * ux); ctx.closePath(); ctx.fill();
    }
    var drawn = 0;
    D.arrows.forEach(function (x) { arrow(pts(x.p)[0], pts(x.d)[0], x.c, 2); drawn++; });
    arrow(gp, gd, D.gravity.c, 3.5);
    var body = document.body;
    body.setAttribute('data-force-arrows', String(drawn));
    body.setAttribute('data-gravity-arrows', '1');
    body.setAttribute('data-triangles', String(tris.length));
    body.setAttribute('data-drawn', 'true');
  }
  var drag = null;
  cv.addEventListener('mousedown', function (e) { drag = [e.clientX, e.clientY, yaw, pitch]; });
  window.addEventListener('mouseup', function () { drag = null; });
  window.addEventListener('mousemove', function (e) {
    if (!drag) return;
    yaw = drag[2] - 0.01 * (e.clientX - drag[0]);
    pitch = Math.max(-1.5, Math.min(1.5, drag[3] + 0.01 * (e.clientY - drag[1])));
    draw();
  });
  cv.addEventListener('wheel', function (e) { e.preventDefault(); zoom *= Math.exp(-0.001 * e.deltaY); draw(); }, {passive: false});
  cv.addEventListener('dblclick', function () { yaw = yaw0; pitch = pitch0; zoom = 1; draw(); });
  draw();
})();
"""

CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 1em; color: #222; }
canvas { border: 1px solid #ddd; cursor: grab; max-width: 100%; }
.legend span { display: inline-block; margin-right: 1em; } .legend i { display: inline-block; width: 1.6em;
  height: 0.35em; vertical-align: middle; margin-right: 0.3em; }
code { background: #f4f4f4; padding: 0.05em 0.3em; white-space: nowrap; }
.muted { color: #666; font-size: 0.9em; }
"""


def page(sample_id: str, heading: str, data: dict, scale_text: str, command: str, size_px: int) -> str:
    """The sample's page (HTML text): ``data`` from :func:`scene_data`, ``scale_text``
    the arrows' scale in words, ``command`` the viewer command, a ``size_px`` canvas."""
    esc = lambda s: html.escape(str(s), quote=True)  # noqa: E731
    fingers = sorted({a["c"] for a in data["arrows"]})
    names = {c: f for f, c in FINGER_COLOURS.items()}
    legend = "".join(f'<span><i style="background:{c}"></i>{esc(names[c])}</span>' for c in fingers)
    legend += f'<span><i style="background:{GRAVITY_COLOUR}"></i>gravity m g</span>'
    payload = json.dumps(data, separators=(",", ":"), sort_keys=True).replace("</", "<\\/")
    return "\n".join([
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{esc(sample_id)}: forcelabel 3-D view</title>",
        f"<style>{CSS}</style></head>",
        f'<body data-sample="{esc(sample_id)}" data-drawn="false">',
        f"<h2>{esc(sample_id)}</h2>",
        f"<p>{esc(heading)}</p>",
        f'<canvas id="view" width="{size_px}" height="{size_px}"></canvas>',
        f'<p class="legend">{legend}</p>',
        f'<p id="scale">{esc(scale_text)} Ground grid: {data["grid"] / data["units_per_m"] * 100:g} cm squares.</p>',
        '<p class="muted">Drag to turn, wheel to zoom, double-click to reset. '
        f'In MuJoCo: <code>{esc(command)}</code></p>',
        f'<script type="application/json" id="scene-data">{payload}</script>',
        f"<script>{SCRIPT}</script>",
        "</body></html>",
    ]) + "\n"
