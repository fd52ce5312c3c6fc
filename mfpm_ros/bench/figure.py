"""The picture of fits, one 3D panel per moment: the shaded fitted mesh and skeleton standing on
the ground plane of `world` (z up, equal scales on the three axes), the true skeleton dotted, and
an inset of what the detector saw (its keypoints over the projected mesh).

`make demo` (out/demo.png, from the recorded bag) and the benchmark's sheet of fits
(docs/bench/fits.png) both draw with `draw_moments`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from msg_adapters.frames import transform_points
from mfpm_ros.model.keypoints import BODY25_BONES

LIGHT = np.array([0.35, -0.45, 0.82]) / np.linalg.norm([0.35, -0.45, 0.82])
# Meshes are simplified for drawing by merging the vertices within one cell of a grid this fine:
# ~25k triangles become ~3k, indistinguishable at this size, and matplotlib draws them quickly.
DRAW_CELL_M = 0.035
TRUTH_COLOUR = "#e0a800"    # gold: visible on every track colour and on the ground


@dataclass
class PersonView:
    joints: np.ndarray                       # (25, 3) fitted BODY_25 joints, camera optical frame
    colour: tuple                            # (r, g, b) in [0, 1]
    triangles: np.ndarray | None = None      # (F, 3, 3) fitted mesh, camera optical frame
    truth: np.ndarray | None = None          # (25, 3) true joints, camera optical frame


@dataclass
class Moment:
    title: str
    world_from_camera: np.ndarray            # (4, 4): camera optical frame -> world (z up)
    people: list[PersonView]
    keypoints: list[np.ndarray] = field(default_factory=list)   # (K, 3) px, px, confidence
    intrinsics: tuple | None = None          # (fx, fy, cx, cy, width, height) for the inset


def _shaded(colour, normals: np.ndarray) -> np.ndarray:
    """(F, 4) face colours: ambient + Lambert diffuse under one light from above the camera."""
    lambert = np.abs(normals @ LIGHT)       # two-sided: normals of a fitted mesh may face in
    shade = 0.35 + 0.65 * lambert
    rgb = np.clip(np.asarray(colour)[None, :3] * shade[:, None], 0.0, 1.0)
    return np.concatenate([rgb, np.ones((len(rgb), 1))], axis=1)


def _simplified(triangles: np.ndarray, cell: float = DRAW_CELL_M) -> np.ndarray:
    """(F, 3, 3) -> (F', 3, 3): vertex clustering (corners in one grid cell become their mean;
    triangles that collapse or repeat are dropped). The surface stays closed, unlike skipping
    triangles."""
    corners = triangles.reshape(-1, 3)
    _, inverse = np.unique(np.floor(corners / cell).astype(np.int64), axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    counts = np.bincount(inverse)
    merged = np.zeros((len(counts), 3))
    np.add.at(merged, inverse, corners)
    merged /= counts[:, None]
    faces = inverse.reshape(-1, 3)
    proper = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    _, first = np.unique(np.sort(faces[proper], axis=1), axis=0, return_index=True)
    return merged[faces[proper][np.sort(first)]]


def _draw_meshes(ax, meshes) -> None:
    """All people's meshes as one collection, so that matplotlib's per-triangle depth sort
    also orders one person in front of another."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    triangles, colours = [], []
    for mesh, colour in meshes:
        mesh = _simplified(mesh)
        normals = np.cross(mesh[:, 1] - mesh[:, 0], mesh[:, 2] - mesh[:, 0])
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        triangles.append(mesh)
        colours.append(_shaded(colour, normals))
    if triangles:
        collection = Poly3DCollection(np.concatenate(triangles), facecolors=np.concatenate(colours),
                                      edgecolors="none", linewidths=0)
        collection.set_zorder(1)
        ax.add_collection3d(collection)


def _draw_skeleton(ax, joints: np.ndarray, colour, style: str, width: float) -> None:
    for a, b in BODY25_BONES:
        ax.plot(joints[[a, b], 0], joints[[a, b], 1], joints[[a, b], 2], style, color=colour,
                lw=width, zorder=3)


def _bounds(moment: Moment, people_world) -> tuple[np.ndarray, np.ndarray]:
    points = [joints for joints, _, _ in people_world]
    points += [tri.reshape(-1, 3) for _, tri, _ in people_world if tri is not None]
    points = np.concatenate(points) if points else np.zeros((1, 3))
    low, high = points.min(axis=0) - 0.4, points.max(axis=0) + 0.4
    low[2], high[2] = 0.0, max(high[2], 1.9)
    return low, high


def _draw_ground(ax, low: np.ndarray, high: np.ndarray) -> None:
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    corners = np.array([[low[0], low[1], 0], [high[0], low[1], 0], [high[0], high[1], 0],
                        [low[0], high[1], 0]])
    ground = Poly3DCollection([corners], facecolors=(0.85, 0.87, 0.9, 1.0), edgecolors="none")
    ground.set_zorder(0)
    ax.add_collection3d(ground)
    for x in np.arange(np.ceil(low[0] * 2) / 2, high[0], 0.5):
        ax.plot([x, x], [low[1], high[1]], [0, 0], color="0.7", lw=0.5, zorder=0.5)
    for y in np.arange(np.ceil(low[1] * 2) / 2, high[1], 0.5):
        ax.plot([low[0], high[0]], [y, y], [0, 0], color="0.7", lw=0.5, zorder=0.5)


def _inset(ax, moment: Moment) -> None:
    """The image as the detector saw it, in the panel's upper left corner."""
    from matplotlib.collections import PolyCollection

    fx, fy, cx, cy, width, height = moment.intrinsics
    inset = ax.inset_axes([0.0, 0.70, 0.36, 0.36 * height / width * 1.2])
    inset.set_xlim(0, width)
    inset.set_ylim(height, 0)
    inset.set_xticks([])
    inset.set_yticks([])
    inset.set_facecolor("white")
    for person in moment.people:
        if person.triangles is None:
            continue
        tri = _simplified(person.triangles)
        z = np.maximum(tri[..., 2], 1e-3)
        uv = np.stack([fx * tri[..., 0] / z + cx, fy * tri[..., 1] / z + cy], axis=-1)
        inset.add_collection(PolyCollection(uv, facecolor=person.colour, edgecolor="none",
                                            alpha=0.45))
    for points in moment.keypoints:
        seen = points[:, 2] > 0
        for a, b in BODY25_BONES:
            if a < len(points) and b < len(points) and seen[a] and seen[b]:
                inset.plot(points[[a, b], 0], points[[a, b], 1], "-", color="k", lw=0.6)
        inset.scatter(points[seen, 0], points[seen, 1], s=2, color="k", zorder=3)
    inset.set_title("camera image: keypoints, mesh", fontsize=6, pad=2)


def draw_moments(moments: list[Moment], path: Path, *, title: str = "") -> Path:
    """One 3D panel per moment, side by side; writes a PNG to `path`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = len(moments)
    fig = plt.figure(figsize=(4.4 * columns, 5.0), dpi=110)
    for column, moment in enumerate(moments):
        # Drawing order by zorder (ground, meshes, skeletons), not by matplotlib's guess of
        # each artist's depth, which puts the ground over the feet.
        ax = fig.add_subplot(1, columns, column + 1, projection="3d", computed_zorder=False)
        to_world = moment.world_from_camera
        people_world = []
        for person in moment.people:
            joints = transform_points(to_world, person.joints)
            triangles = (None if person.triangles is None
                         else transform_points(to_world, person.triangles))
            truth = None
            if person.truth is not None:
                # The truth moved onto the fit's pelvis: a monocular fit's depth error would
                # otherwise pull the two apart and hide the pose difference.
                truth = transform_points(to_world, person.truth)
                truth = truth - truth[8] + joints[8]
            people_world.append((joints, triangles, truth))
        low, high = _bounds(moment, people_world)
        _draw_ground(ax, low, high)
        _draw_meshes(ax, [(triangles, person.colour) for person, (_, triangles, _)
                          in zip(moment.people, people_world) if triangles is not None])
        for joints, _, truth in people_world:
            _draw_skeleton(ax, joints, "k", "-", 0.8)
            if truth is not None:
                _draw_skeleton(ax, truth, TRUTH_COLOUR, ":", 1.5)
        # Equal scales: the box has the proportions of the data's extent.
        ax.set_xlim(low[0], high[0])
        ax.set_ylim(low[1], high[1])
        ax.set_zlim(low[2], high[2])
        ax.set_box_aspect(high - low)
        ax.view_init(elev=14, azim=205)      # from behind and beside the camera (at x = 0)
        ax.set_xlabel("x (m)", fontsize=7, labelpad=-2)
        ax.set_ylabel("y (m)", fontsize=7, labelpad=-2)
        ax.set_zlabel("z (m)", fontsize=7, labelpad=-2)
        ax.tick_params(labelsize=6, pad=0)
        ax.set_title(moment.title, fontsize=8)
        if moment.intrinsics is not None:
            _inset(ax, moment)
    legend = ("fitted mesh and skeleton (black) on the ground of world; truth dotted gold, at the "
              "fit's pelvis")
    fig.suptitle((title + "\n" if title else "") + legend, fontsize=9)
    fig.subplots_adjust(left=0.01, right=0.99, bottom=0.02, top=0.82, wspace=0.02)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
