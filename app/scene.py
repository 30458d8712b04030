"""The viser drawing of one live session: wall, palm, true position, particle clouds, estimates.

The wall face is the origin and the contact normal is the scene's X axis (Z is up). Two scales:
the *approach* view draws a position ``x`` (m) at ``X = (x − x_w) · 1000`` (one scene unit per
millimetre: the whole approach is in view and millimetre motion is a visible distance); the
*wall ×10* view magnifies X ten times (``X = (x − x_w) · 10⁴``, one unit per 0.1 mm) and shows
the last 6 mm before the wall, where the filters' particles decide about contact. Y and Z are
not magnified, so lanes, heights and the camera framing are the same in both.

Each running (filter, model) pair gets its own *lane*, a strip at its own Y, so the clouds of
several filters never overlap. In its lane a particle is a point at its position X, lifted by
its weight (``Z = 0.3 + 6 · w / max w`` mm: the cloud reads as a weighted histogram) and shaded
from pale (low weight) to the filter's colour (``csfilter.style.COLORS``, as in the charts and
figures). A particle in contact with the wall gets an amber diamond just above it. The estimate is a bar at the weighted mean with a translucent ±σ band. The palm is a
translucent block whose front face is the true position, marked by a thin plate across all
lanes.

With the wall estimated (the map), each lane also shows that filter's wall posterior: a stack
of thin walls in the lane's colour, one per bin of the weighted histogram of its particles'
walls, the more opaque the more of the weight the bin holds (relative to the heaviest bin; an
empty bin is not drawn), over a translucent band from the 5 % to the 95 % quantile (the 90 %
interval). The true wall is then drawn apart, as a thin brown sheet across every lane labelled
"true wall" (the filters' walls would hide inside the block); a recorded log has no true wall,
and the scene is then centred on the wall prior's centre. At most :data:`MAX_SHOWN` particles per filter are drawn (a fixed random subset: after
resampling the particles are exchangeable, so a fixed subset of indices is a fair sample); the
charts use them all.

:func:`layout` and :func:`cloud_arrays` are pure (numpy in, numpy out, testable without a
browser); :class:`SceneView` sends them to one viser client (``client.scene``, never the shared
``server.scene``). One job in one file (about 600 lines): the scene's geometry and its drawing are
read together, each node placed where the layout says.

One job: this file draws one session's 3-D scene; it is long because every element of the scene
(wall, palm, lanes, clouds, estimates) is laid out here in one frame of coordinates.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from csfilter._types import F64
from csfilter.style import LABELS, rgb

MAX_SHOWN = 400  # particles drawn per filter
LANE_PITCH = 9.0  # mm between lane centres
LANE_JITTER = 1.6  # mm: half-width of the band a lane's particles are spread over in Y
WEIGHT_HEIGHT = 6.0  # mm: Z of the heaviest particle
PALM_DEPTH = 20.0  # mm: drawn length of the palm block behind its face
CONTACT_RGB = (255, 196, 0)  # highlight of particles in contact (amber)
MAP_WALL_HEIGHT = 5.0  # mm: Z extent of a lane's posterior walls and band
MAP_WALL_THICKNESS = 0.3  # scene units: X thickness of one posterior wall
TRUE_WALL_THICKNESS = 0.35  # scene units: the true wall as a sheet when the wall is estimated
MAP_X_MAX = 30.0  # scene units: posterior walls further right than this are not drawn (labels, frame)
MAP_BINS = 24  # bins of a lane's wall histogram: its posterior walls
_UNIT_BOX_V = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)], np.float32)
_UNIT_BOX_F = np.array(
    [
        [0, 1, 3],
        [0, 3, 2],
        [4, 6, 7],
        [4, 7, 5],
        [0, 4, 5],
        [0, 5, 1],
        [2, 3, 7],
        [2, 7, 6],
        [0, 2, 6],
        [0, 6, 4],
        [1, 5, 7],
        [1, 7, 3],
    ],
    np.uint32,
)


@dataclass(frozen=True)
class Lane:
    pair: tuple[str, str]
    name: str  # "nipf/rigid"
    label: str  # "NIPF · rigid"
    y: float  # mm
    rgb: tuple[int, int, int]


@dataclass(frozen=True)
class Layout:
    """Where everything goes, for one config. Lengths in mm (scene units)."""

    lanes: tuple[Lane, ...]
    wall_m: float  # wall position, m
    x_min: float  # left end of the drawn track, scene units
    half_width: float  # half the Y extent covering all lanes, scene units (mm)
    zoom: float = 1.0  # scene units per millimetre along X
    mapped: bool = False  # the wall is estimated: draw each lane's wall posterior
    truth: bool = True  # a true wall is known (at wall_m); else wall_m is only the scene's origin

    def scene_x(self, x_m: F64 | float) -> F64:
        """Scene X (wall face at 0) of positions ``x_m`` (m)."""
        return (np.asarray(x_m, np.float64) - self.wall_m) * 1000.0 * self.zoom


ZOOMS = {"approach": 1.0, "top": 1.0, "wall": 10.0}


def layout(
    pairs: Sequence[tuple[str, str]],
    wall: float,
    x0: float,
    view: str = "approach",
    *,
    mapped: bool = False,
    truth: bool = True,
) -> Layout:
    """Lanes for ``pairs`` (filter-major, as in ``RunConfig.pairs``), centred on Y = 0; X = 0 at
    ``wall`` (the true wall, or with ``truth`` False the estimated wall prior's centre)."""
    n = len(pairs)
    lanes = tuple(
        Lane(
            pair=p,
            name=f"{p[0]}/{p[1]}",
            label=f"{LABELS[p[0]]} · {p[1]}",
            y=float((n - 1) / 2.0 - i) * LANE_PITCH,
            rgb=rgb(p[0]),
        )
        for i, p in enumerate(pairs)
    )
    zoom = ZOOMS.get(view, 1.0)
    if zoom > 1.0:
        x_min = -60.0  # the last 6 mm
    else:
        start = min((x0 - wall) * 1000.0, -5.0)
        x_min = float(np.floor(start / 10.0) * 10.0 - 10.0)
    return Layout(lanes, float(wall), x_min, n * LANE_PITCH / 2.0 + 2.0, zoom, mapped, truth)


def subset(n: int, seed: int = 0) -> NDArray[np.int64]:
    """The fixed indices drawn when a filter has more than :data:`MAX_SHOWN` particles."""
    if n <= MAX_SHOWN:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, MAX_SHOWN, replace=False))


def _jitter(n: int) -> F64:
    # Deterministic spread of particle i across the lane band (golden-ratio sequence).
    return np.asarray(((np.arange(n) * 0.6180339887498949) % 1.0 - 0.5) * 2.0 * LANE_JITTER, np.float64)


def cloud_arrays(lay: Layout, lane: Lane, snap: F64, pale: tuple[int, int, int]) -> dict[str, Any]:
    """Point arrays for one lane from its particles ``snap`` (n, 4): x (m), v, weight, contact.

    Returns ``points`` (n, 3) float32 mm, ``colors`` (n, 3) uint8, ``contact_points`` (k, 3)
    float32, the weighted ``mean`` and ``std`` (scene mm).
    """
    x = lay.scene_x(snap[:, 0])
    w = np.clip(np.nan_to_num(snap[:, 2]), 0.0, None)
    total = float(w.sum())
    wn = w / total if total > 0 else np.full(len(w), 1.0 / max(len(w), 1))
    rel = wn / wn.max() if wn.size and wn.max() > 0 else np.zeros_like(wn)
    y = lane.y + _jitter(len(x))
    z = 0.3 + WEIGHT_HEIGHT * rel
    pts = np.stack([x, y, z], axis=1).astype(np.float32)
    shade = (0.25 + 0.75 * rel)[:, None]
    cols = np.asarray(pale, np.float64) * (1.0 - shade) + np.asarray(lane.rgb, np.float64) * shade
    contact = snap[:, 3] > 0.5
    hats = pts[contact].copy()
    hats[:, 2] += 1.1  # the contact marker sits just above its particle, which keeps its colour
    mean = float((wn * x).sum()) if x.size else 0.0
    std = float(np.sqrt(max((wn * (x - mean) ** 2).sum(), 0.0))) if x.size else 0.0
    return {
        "points": pts,
        "colors": np.clip(np.rint(cols), 0, 255).astype(np.uint8),
        "contact_points": hats,
        "mean": mean,
        "std": std,
    }


def map_arrays(lay: Layout, lane: Lane, post: dict[str, Any]) -> dict[str, Any]:
    """The drawing of one lane's wall posterior ``post`` (:func:`app.live.wall_posterior`).

    Returns the 90 % band as ``band_lo``, ``band_hi`` (scene X of the 5 % and 95 % quantiles,
    unclipped) and, per histogram bin, ``positions`` (B, 3) float32 (scene X of the bin's centre,
    the lane's Y, half the wall's height), ``weights`` (B,) (the bin's share of the weight / the
    heaviest bin's; 0 for empty bins and bins outside the drawn track), ``opacities`` (B,) float32
    (0.15 … 0.95 by weight), ``scales`` (B, 3) float32 (a thin wall; zero for a bin of weight 0)
    and ``mean`` (scene X).
    """
    edges = np.asarray(post["edges"], np.float64)
    share = np.zeros(MAP_BINS)
    centres = np.full(MAP_BINS, float(lay.scene_x(edges[0])))
    k = min(len(edges) - 1, MAP_BINS)
    share[:k] = np.asarray(post["share"], np.float64)[:k]
    centres[:k] = lay.scene_x(0.5 * (edges[:-1] + edges[1:]))[:k]
    top = float(share.max()) if share.size and share.max() > 0 else 1.0
    op = share / top
    op[(centres < lay.x_min) | (centres > MAP_X_MAX)] = 0.0
    pos = np.stack(
        [
            np.clip(centres, lay.x_min, MAP_X_MAX),
            np.full(len(centres), lane.y),
            np.full(len(centres), MAP_WALL_HEIGHT / 2.0),
        ],
        axis=1,
    )
    scales = np.tile(np.array([MAP_WALL_THICKNESS, 2 * LANE_JITTER + 1.6, MAP_WALL_HEIGHT]), (MAP_BINS, 1))
    scales[op <= 0] = 0.0
    return {
        "band_lo": float(lay.scene_x(post["q05"])),
        "band_hi": float(lay.scene_x(post["q95"])),
        "positions": pos.astype(np.float32),
        "weights": op,
        "scales": scales.astype(np.float32),
        "opacities": np.where(op > 0, 0.15 + 0.8 * op, 0.0).astype(np.float32),
        "mean": float(lay.scene_x(post["mean"])),
    }


def content_box(lay: Layout) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """The box every drawn thing lies in, scene units: ``(lo, hi)`` corners.

    X from just left of the track's start to the lane labels right of the wall (screen-scaled
    text about 30 units long at the default framing), Y across every lane plus the mm ticks and
    the magnification note below them and the wall label above, Z from the estimate bars to the
    top of the wall and its label.
    """
    hw = lay.half_width
    return (lay.x_min - 4.0, -hw - 7.0, -1.5), (34.0, hw + 4.0, 24.0)


def _corners(lay: Layout) -> F64:
    lo, hi = content_box(lay)
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])], np.float64)


def _basis(forward: F64) -> tuple[F64, F64, F64]:
    f = forward / np.linalg.norm(forward)
    up = np.array([0.0, 0.0, 1.0])
    r = np.cross(f, up)
    if np.linalg.norm(r) < 1e-9:
        r = np.array([1.0, 0.0, 0.0])
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    return f, r, u


def camera_pose(
    lay: Layout, view: str, aspect: float = 1.6, margin: float = 1.06
) -> tuple[tuple[float, float, float], tuple[float, float, float], float]:
    """``(position, look_at, vertical fov in radians)`` framing :func:`content_box` whole.

    From the front and 50° above (``approach`` and ``wall``) or from (almost) straight above
    (``top``). ``aspect`` is the scene panel's width / height as the browser reports it: the
    distance is the smallest at which every corner of the box falls inside both the vertical and
    the horizontal field of view (times ``margin``), so nothing is cropped on a wide monitor, a
    4:3 projector or with ten lanes.
    """
    fov = math.radians(30.0)
    aspect = float(aspect) if aspect and math.isfinite(aspect) and aspect > 0.1 else 1.6
    ty = math.tan(fov / 2.0) / margin
    tx = ty * aspect
    corners = _corners(lay)
    center = 0.5 * (corners.min(axis=0) + corners.max(axis=0))
    if view == "top":
        forward = np.array([0.0, 0.02, -1.0])
    else:
        el = math.radians(50.0)
        forward = np.array([0.0, math.cos(el), -math.sin(el)])
    f, r, u = _basis(forward)
    rel = corners - center
    xs, ys, zs = rel @ r, rel @ u, rel @ f
    # A corner at camera depth d + z sits inside the frustum iff |x| ≤ tx (d + z) and |y| ≤ ty (d + z).
    d = float(np.max(np.maximum(np.abs(xs) / tx, np.abs(ys) / ty) - zs))
    # Centre the box in the picture: shift the aim so the projections are symmetric (perspective
    # makes the near part of the box look bigger), a few fixed-point rounds suffice.
    aim = center.copy()
    for _ in range(4):
        pos = aim - d * f
        rel = corners - pos
        depth = rel @ f
        px, py = (rel @ r) / depth, (rel @ u) / depth
        aim = aim + r * 0.5 * (px.max() + px.min()) * d + u * 0.5 * (py.max() + py.min()) * d
        pos = aim - d * f
        rel = corners - pos
        depth = rel @ f
        px, py = np.abs(rel @ r) / depth, np.abs(rel @ u) / depth
        d *= float(max(px.max() / tx, py.max() / ty))
    pos = aim - d * f
    return (float(pos[0]), float(pos[1]), float(pos[2])), (float(aim[0]), float(aim[1]), float(aim[2])), fov


def project(points: F64, position: F64, look_at: F64, fov: float, aspect: float) -> F64:
    """Normalised device coordinates (n, 2) of ``points`` (n, 3) for a camera with +Z up:
    inside the picture iff both are in [−1, 1]; NaN behind the camera."""
    pos = np.asarray(position, np.float64)
    f, r, u = _basis(np.asarray(look_at, np.float64) - pos)
    rel = np.asarray(points, np.float64) - pos
    depth = rel @ f
    ty = math.tan(fov / 2.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.stack([(rel @ r) / depth / (ty * aspect), (rel @ u) / depth / ty], axis=1)
    out[depth <= 0] = np.nan
    return out


class SceneView:
    """The drawing of one session in one viser client's own scene (``client.scene``)."""

    def __init__(self, client: Any, dark: bool = False):
        self.client = client
        self.dark = dark
        self.lay: Layout | None = None
        self._nodes: dict[str, Any] = {}

    @property
    def pale(self) -> tuple[int, int, int]:
        return (70, 74, 84) if self.dark else (225, 228, 235)

    def build(self, lay: Layout, view: str = "approach") -> None:
        """(Re)create every node for ``lay`` and frame the camera."""
        with self.client.atomic():
            root = self._nodes.get("root")
            if root is not None:
                root.remove()  # removes every node below /csf with it
            self._nodes = {"root": self.client.scene.add_frame("/csf", show_axes=False)}
            self.lay = lay
            self._add_floor(lay)
            self._add_wall(lay)
            self._add_ticks(lay)
            self._add_palm(lay)
            for lane in lay.lanes:
                self._add_lane(lay, lane)
                if lay.mapped:
                    self._add_map_lane(lay, lane)
        self.frame_camera(view)

    def _add_floor(self, lay: Layout) -> None:
        """The grid on the floor, 1 mm cells and 10 mm sections, from the start to past the wall."""
        grid_len = -lay.x_min + 10.0
        self._nodes["grid"] = self.client.scene.add_grid(
            "/csf/grid",
            width=grid_len,
            height=2 * lay.half_width,
            plane="xy",
            cell_size=1.0,
            section_size=10.0,
            cell_color=(90, 90, 100) if self.dark else (215, 215, 222),
            section_color=(140, 140, 150) if self.dark else (150, 150, 160),
            position=(lay.x_min + grid_len / 2.0, 0.0, -0.05),
            shadow_opacity=0.0,
        )

    def _add_wall(self, lay: Layout) -> None:
        """The true wall (a sheet when the filters' own walls stand beside it) and its label; a
        recorded log has none, and its label says what 0 mm is then."""
        sc, hw = self.client.scene, lay.half_width
        if lay.truth and lay.mapped:  # a sheet: the filters' walls stay visible beside it
            self._nodes["wall"] = sc.add_box(
                "/csf/wall",
                color=rgb("wall"),
                dimensions=(TRUE_WALL_THICKNESS, 2 * hw + 6.0, 26.0),
                opacity=0.45,
                position=(0.0, 0.0, 9.0),
                cast_shadow=False,
                receive_shadow=False,
            )
        elif lay.truth:
            self._nodes["wall"] = sc.add_box(
                "/csf/wall",
                color=rgb("wall"),
                dimensions=(6.0, 2 * hw + 6.0, 26.0),
                opacity=0.55,
                position=(3.0, 0.0, 9.0),
                cast_shadow=False,
                receive_shadow=False,
            )
        if lay.truth:
            self._nodes["wall_label"] = sc.add_label(
                "/csf/wall_label",
                "true wall" if lay.mapped else "wall",
                position=(1.0, hw + 3.0, 23.0),
                font_screen_scale=1.3,
                anchor="bottom-left",
            )
        else:  # a recorded log: nothing to compare the map with
            self._nodes["wall_label"] = sc.add_label(
                "/csf/wall_label",
                "no true wall (a log); 0 mm: the wall prior's centre",
                position=(lay.x_min, hw + 3.0, 23.0),
                font_screen_scale=1.1,
                anchor="bottom-left",
            )

    def _add_ticks(self, lay: Layout) -> None:
        """A distance label every 10 scene units, and what the magnification is when there is one.
        Only the wall's label says "mm" (the panel's heading does too): a label keeps its size on
        the screen while a small panel draws the ticks closer, and "−60 mm−50 mm" ran together
        in a 1280×720 lab."""
        sc, hw = self.client.scene, lay.half_width
        for x in np.arange(lay.x_min, 0.1, 10.0):
            self._nodes[f"tick{x:g}"] = sc.add_label(
                f"/csf/ticks/t{int(-x)}",
                f"{x / lay.zoom:g}" if x < -0.05 else "0 mm",
                position=(float(x), -hw - 1.0, 0.0),
                font_screen_scale=0.95,
                anchor="top-center",
            )
        if lay.zoom > 1.0:
            self._nodes["zoom_label"] = sc.add_label(
                "/csf/zoom_label",
                f"x magnified {lay.zoom:g}×: the last {-lay.x_min / lay.zoom:g} mm",
                position=(lay.x_min, -hw - 5.0, 0.0),
                font_screen_scale=1.0,
                anchor="top-left",
            )

    def _add_palm(self, lay: Layout) -> None:
        """The palm and the true palm's plate with its label (moved by :meth:`update`)."""
        sc, hw = self.client.scene, lay.half_width
        self._nodes["palm"] = sc.add_box(
            "/csf/palm",
            color=(120, 130, 150),
            dimensions=(PALM_DEPTH, 2 * hw, 6.0),
            opacity=0.45,
            position=(lay.x_min - PALM_DEPTH / 2.0, 0.0, -3.5),
            cast_shadow=False,
            receive_shadow=False,
        )
        self._nodes["truth"] = sc.add_box(
            "/csf/truth",
            color=(235, 235, 240) if self.dark else (30, 30, 35),
            dimensions=(0.25, 2 * hw, 14.0),
            opacity=0.85,
            position=(lay.x_min, 0.0, 3.0),
            cast_shadow=False,
            receive_shadow=False,
        )
        self._nodes["truth_label"] = sc.add_label(
            "/csf/truth/label",
            "true palm",
            position=(0.0, hw + 1.0, 7.5),
            font_screen_scale=1.1,
            anchor="bottom-center",
        )

    def _add_lane(self, lay: Layout, lane: Lane) -> None:
        """One filter's lane: its label and strip, the estimate ± σ bar, its particles and the
        particles in contact."""
        sc, key = self.client.scene, lane.name
        base = f"/csf/lanes/{key.replace('/', '_')}"
        self._nodes[key + ":label"] = sc.add_label(
            base + "/label", lane.label, position=(7.0, lane.y, 0.5), font_screen_scale=1.15, anchor="center-left"
        )
        self._nodes[key + ":strip"] = sc.add_box(
            base + "/strip",
            color=lane.rgb,
            dimensions=(-lay.x_min, 2 * LANE_JITTER + 1.0, 0.05),
            opacity=0.13,
            position=(lay.x_min / 2.0, lane.y, 0.0),
            cast_shadow=False,
            receive_shadow=False,
        )
        self._nodes[key + ":band"] = sc.add_box(
            base + "/band",
            color=lane.rgb,
            dimensions=(0.1, 2 * LANE_JITTER + 1.0, 0.4),
            opacity=0.3,
            position=(lay.x_min, lane.y, 0.0),
            cast_shadow=False,
            receive_shadow=False,
        )
        self._nodes[key + ":est"] = sc.add_box(
            base + "/estimate",
            color=lane.rgb,
            dimensions=(0.35, 2 * LANE_JITTER + 2.0, 1.2),
            position=(lay.x_min, lane.y, -0.6),
            cast_shadow=False,
            receive_shadow=False,
        )
        self._nodes[key + ":cloud"] = sc.add_point_cloud(
            base + "/particles",
            points=np.zeros((1, 3), np.float32),
            colors=lane.rgb,
            point_size=0.7,
            point_shape="circle",
            precision="float32",
            point_shading="flat",
        )
        self._nodes[key + ":contact"] = sc.add_point_cloud(
            base + "/contact",
            points=np.zeros((1, 3), np.float32),
            colors=CONTACT_RGB,
            point_size=0.75,
            point_shape="diamond",
            precision="float32",
            point_shading="flat",
            visible=False,
        )

    def _add_map_lane(self, lay: Layout, lane: Lane) -> None:
        """With the wall estimated, the lane's wall posterior: its 90 % band and a stack of walls."""
        sc, key = self.client.scene, lane.name
        base = f"/csf/lanes/{key.replace('/', '_')}"
        self._nodes[key + ":map_band"] = sc.add_box(
            base + "/map_band",
            color=lane.rgb,
            dimensions=(0.05, 2 * LANE_JITTER + 1.6, MAP_WALL_HEIGHT),
            opacity=0.16,
            position=(0.0, lane.y, MAP_WALL_HEIGHT / 2.0),
            cast_shadow=False,
            receive_shadow=False,
            visible=False,
        )
        self._nodes[key + ":map_walls"] = sc.add_batched_meshes_simple(
            base + "/map_walls",
            _UNIT_BOX_V,
            _UNIT_BOX_F,
            batched_wxyzs=np.tile(np.array([1.0, 0.0, 0.0, 0.0], np.float32), (MAP_BINS, 1)),
            batched_positions=np.zeros((MAP_BINS, 3), np.float32),
            batched_scales=np.zeros((MAP_BINS, 3), np.float32),
            batched_colors=lane.rgb,
            batched_opacities=np.zeros(MAP_BINS, np.float32),
            opacity=0.999,  # < 1: a transparent material, so the per-wall opacities apply
            lod="off",
            flat_shading=True,
            cast_shadow=False,
            receive_shadow=False,
        )

    def frame_camera(self, view: str) -> None:
        if self.lay is None:
            return
        try:
            aspect = float(self.client.camera.aspect)
        except Exception:  # no camera message from the browser yet
            aspect = 1.6
        pos, look, fov = camera_pose(self.lay, view, aspect)
        cam = self.client.camera
        with self.client.atomic():
            cam.fov = fov
            cam.up_direction = (0.0, 0.0, 1.0)
            cam.position = pos  # moves look_at along; then aim
            cam.look_at = look

    def update(
        self,
        true_x: float | None,
        snaps: dict[tuple[str, str], F64],
        walls: dict[tuple[str, str], dict[str, Any]] | None = None,
    ) -> None:
        """Move the palm to ``true_x`` (m) and redraw each lane's particles ``snaps[pair]`` (n, ≥ 4)
        and, with the wall estimated, its wall posterior ``walls[pair]`` (:func:`map_arrays`)."""
        lay = self.lay
        if lay is None:
            return
        with self.client.atomic():
            if true_x is not None and np.isfinite(true_x):
                tx = float(lay.scene_x(true_x))
                self._nodes["palm"].position = (tx - PALM_DEPTH / 2.0, 0.0, -3.5)
                self._nodes["truth"].position = (tx, 0.0, 3.0)
            for lane in lay.lanes:
                snap = snaps.get(lane.pair)
                if snap is None or len(snap) == 0:
                    continue
                arr = cloud_arrays(lay, lane, snap, self.pale)
                cloud = self._nodes[lane.name + ":cloud"]
                cloud.points = arr["points"]
                cloud.colors = arr["colors"]
                cp = arr["contact_points"]
                ch = self._nodes[lane.name + ":contact"]
                if len(cp):
                    ch.points = cp
                    ch.visible = True
                else:
                    ch.visible = False
                self._nodes[lane.name + ":est"].position = (arr["mean"], lane.y, -0.6)
                band = self._nodes[lane.name + ":band"]
                band.position = (arr["mean"], lane.y, 0.0)
                band.scale = (max(2.0 * arr["std"], 0.05) / 0.1, 1.0, 1.0)
                post = (walls or {}).get(lane.pair)
                if lay.mapped and post is not None:
                    self._draw_map(lane, map_arrays(lay, lane, post))
        self.client.flush()  # now, not at the end of viser's 1/60 s message window

    def _draw_map(self, lane: Lane, m: dict[str, Any]) -> None:
        lay = self.lay
        assert lay is not None
        lo, hi = max(m["band_lo"], lay.x_min), min(m["band_hi"], MAP_X_MAX)
        band = self._nodes[lane.name + ":map_band"]
        if hi > lo - 0.05:
            width = max(hi - lo, 0.05)
            band.dimensions = (width, 2 * LANE_JITTER + 1.6, MAP_WALL_HEIGHT)
            band.position = ((lo + hi) / 2.0, lane.y, MAP_WALL_HEIGHT / 2.0)
            band.visible = True
        else:
            band.visible = False
        stack = self._nodes[lane.name + ":map_walls"]
        stack.batched_positions = m["positions"]
        stack.batched_scales = m["scales"]
        stack.batched_opacities = m["opacities"]

    def node_names(self) -> list[str]:
        """Scene-tree names this view created (for tests and diagnostics)."""
        return sorted(getattr(h, "name", k) for k, h in self._nodes.items() if k != "root")
