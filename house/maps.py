"""Ground-truth egocentric maps of the built-in house, for training the mapping GCN, scoring it, and
the "+PerfectMap" ablation (docs/DESIGN.md: never handed to the agent otherwise).

Labels in the paper's order: 0 unknown, 1 navigable, 2 target, 3 obstacle, on the agent's grid (cells
of 0.25 m centred on the positions the agent can stand on):
  navigable  a cell the agent can stand on (the house's reachable positions);
  target     a cell the agent cannot stand on that the footprint of an object of the target type covers
             by at least TARGET_COVER, and (so that no instance is lost) the cell most covered by each. A
             CounterTop's footprint is its drawn slab pieces, not its bounding box, which for an L- or
             U-shaped counter spans the kitchen;
  obstacle   any other cell of the room (under furniture, beside walls) and the ring of wall cells
             bounding it;
  unknown    outside the room, behind that ring of wall.
The agent's own cell is navigable, except under a stool or chair it stands in (THOR's agent pushes those).
"""
import math

import numpy as np

from house import scene
from house.renderer import render, shade

UNKNOWN, NAVIGABLE, TARGET, OBSTACLE = 0, 1, 2, 3
TARGET_COVER = 0.25
"""Share of a cell a target footprint must cover to make it a target cell."""
SUBSAMPLES = 4
"""Sub-points per cell side used to measure how much of a cell a box covers."""
WALL_COVER = 0.5
"""A cell half covered by wall boxes is wall, not room."""


def _coverage(lo, hi, x, z):
    """Share of each cell (centres x (nx,), z (nz,)) covered by the union of x-z boxes (B, 2) lo/hi:
    (nx, nz) in [0, 1], measured on SUBSAMPLES^2 sub-points per cell."""
    g = scene.GRID
    offs = (np.arange(SUBSAMPLES) + 0.5) / SUBSAMPLES * g - g / 2
    px = (x[:, None] + offs[None, :]).ravel()            # (nx * S,)
    pz = (z[:, None] + offs[None, :]).ravel()            # (nz * S,)
    if len(lo) == 0:
        return np.zeros((len(x), len(z)))
    in_x = (px[None, :] >= lo[:, None, 0]) & (px[None, :] <= hi[:, None, 0])   # (B, nx * S)
    in_z = (pz[None, :] >= lo[:, None, 1]) & (pz[None, :] <= hi[:, None, 1])   # (B, nz * S)
    covered = (in_x[:, :, None] & in_z[:, None, :]).any(0)                     # (nx * S, nz * S)
    return covered.reshape(len(x), SUBSAMPLES, len(z), SUBSAMPLES).mean((1, 3))


class RoomGrid:
    """One room on the agent's grid: cell (i, k) is centred at ((x0 + i) r, (z0 + k) r); `base` holds
    the labels without a target (unknown / navigable / obstacle)."""

    def __init__(self, house):
        g = house.geometry
        r = scene.GRID
        self.x0 = int(math.floor(g.floor_lo[0] / r)) - 2
        self.z0 = int(math.floor(g.floor_lo[2] / r)) - 2
        nx = int(math.ceil(g.floor_hi[0] / r)) + 2 - self.x0 + 1
        nz = int(math.ceil(g.floor_hi[2] / r)) + 2 - self.z0 + 1
        self.x = (self.x0 + np.arange(nx)) * r
        self.z = (self.z0 + np.arange(nz)) * r
        walls = _coverage(g.wall_lo[:, [0, 2]], g.wall_hi[:, [0, 2]], self.x, self.z) if len(g.wall_lo) else 0
        in_floor = ((self.x[:, None] >= g.floor_lo[0]) & (self.x[:, None] <= g.floor_hi[0])
                    & (self.z[None, :] >= g.floor_lo[2]) & (self.z[None, :] <= g.floor_hi[2]))
        room = in_floor & (walls < WALL_COVER)
        padded = np.pad(room, 1)
        near_room = np.zeros_like(room)
        for di in (-1, 0, 1):
            for dk in (-1, 0, 1):
                near_room |= padded[1 + di:1 + di + nx, 1 + dk:1 + dk + nz]
        base = np.where(near_room, OBSTACLE, UNKNOWN)
        cells = np.array(sorted(house.reachable_cells), dtype=np.int64).reshape(-1, 2)
        i, k = cells[:, 0] - self.x0, cells[:, 1] - self.z0
        ok = (i >= 0) & (i < nx) & (k >= 0) & (k < nz)
        base[i[ok], k[ok]] = NAVIGABLE
        self.base = base
        self.house = house

    def footprints(self, target_type):
        """x-z boxes (lo (B, 2), hi (B, 2)) of every object of the type, one list per instance."""
        g = self.house.geometry
        out = []
        for k, o in enumerate(self.house.objects):
            if o["objectType"] != target_type or o.get("isPickedUp"):
                continue
            if k in g.slab_columns and g.slab_columns[k]:
                boxes = g.slab_columns[k]
            else:
                boxes = [scene.aabb(o)]
            out.append((np.array([b[0][[0, 2]] for b in boxes]), np.array([b[1][[0, 2]] for b in boxes])))
        return out

    def labels(self, target_type):
        """(nx, nz) labels with the target's cells."""
        instances = self.footprints(target_type)
        if not instances:
            present = sorted({o["objectType"] for o in self.house.objects})
            raise ValueError(f"unknown target type '{target_type}': {self.house.scene_name} has no such object "
                             f"(its types: {', '.join(present)})")
        labels = self.base.copy()
        for lo, hi in instances:
            cover = _coverage(lo, hi, self.x, self.z)
            target = (cover >= TARGET_COVER) & (self.base != NAVIGABLE)
            if cover.max() > 0:
                target.flat[np.argmax(cover)] = True
            labels[target] = TARGET
        return labels


def room_grid(house):
    """The room's grid, cached while its static objects stay where they are."""
    static = tuple((o["objectId"], bool(o.get("isOpen"))) for o in house.objects if not o.get("pickupable"))
    key = hash(static)
    cached = _GRIDS.get(house.scene_name)
    if cached is None or cached[0] != key or cached[1].house is not house:
        _GRIDS[house.scene_name] = (key, RoomGrid(house))
    return _GRIDS[house.scene_name][1]


_GRIDS = {}


def house_pose(house):
    """(x, z, rotation) of the agent in the house, metres and degrees."""
    return float(house.position[0]), float(house.position[2]), float(house.rotation)


def true_map(house, pose, target_type, size=33):
    """The true egocentric size x size map around `pose` = (x, z, rotation) in world metres and
    degrees (None: the agent's current pose), heading up, the agent in the centre cell: (s, s) int64."""
    x, z, rotation = house_pose(house) if pose is None else pose
    grid = room_grid(house)
    labels = grid.labels(target_type)
    c = size // 2
    ahead, right = np.meshgrid(c - np.arange(size), np.arange(size) - c, indexing="ij")
    t = math.radians(rotation)
    cos, sin = round(math.cos(t), 12), round(math.sin(t), 12)
    dx = np.rint(right * cos + ahead * sin).astype(np.int64)     # R(rotation): agent frame -> world
    dz = np.rint(ahead * cos - right * sin).astype(np.int64)
    i = int(round(x / scene.GRID)) + dx - grid.x0
    k = int(round(z / scene.GRID)) + dz - grid.z0
    ok = (i >= 0) & (i < labels.shape[0]) & (k >= 0) & (k < labels.shape[1])
    return np.where(ok, labels[np.clip(i, 0, labels.shape[0] - 1), np.clip(k, 0, labels.shape[1] - 1)], UNKNOWN)


def instance_types(house):
    """{instance id: objectType} for the ids of `panorama` (entity index + 1; 0 is no instance)."""
    g = house.geometry
    kinds = {k + 1: o["objectType"] for k, o in enumerate(house.objects)}
    kinds[g.floor_index + 1] = "Floor"
    kinds[g.ceiling_index + 1] = "Ceiling"
    kinds[g.wall_index + 1] = "Wall"
    return kinds


def panorama(house, pose=None, horizon=30.0, headings=(0.0, 90.0, 180.0, 270.0), rgb=False):
    """Ground-truth views of a panorama from `pose` (x, z, rotation; None: the current pose): one dict
    per heading with depth (H, W) metres, instances (H, W) int32 (0 none), instance_types, horizon and
    theta (the view's turn from the agent's heading, degrees clockwise); with `rgb`, the frame too."""
    x, z, rotation = house_pose(house) if pose is None else pose
    eye = np.array([x, house.position[1] + house.camera_height, z])
    kinds = instance_types(house)
    views = []
    for theta in headings:
        depth, index, face = render(house.geometry, eye, (rotation + theta) % 360.0, horizon, house.camera)
        views.append({"depth": depth, "instances": index + 1, "instance_types": kinds,
                      "horizon": float(horizon), "theta": float(theta)})
        if rgb:
            views[-1]["rgb"] = shade(house.geometry, index, face)
    return views
