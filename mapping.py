"""Mapping (MoViLan Sec. 3 and its supplementary): the agent's own picture of the room.

Depth and an instance segmentation become a bird's-eye-view projection around the agent; projections
join a persistent allocentric map kept across the episode; a graph convolution network (models.DenseGCN)
refines the egocentric window of that map into cell labels; the pose is dead reckoned from the agent's
own successful actions. Everything here is a pure function of its arguments: the map is passed in and
returned (`update_map(map, observation, pose, cfg) -> map`). It never imports `house/`.

The segmentation source is here too (`segment`, `load_segmenter`): the learned U-Net's classes split into
instances, the same shape as the ground-truth stand-in of the + GTSeg ablation.
"""
import ctypes
import math
import copy
from dataclasses import dataclass, field
from functools import lru_cache
from typing import NamedTuple

import numpy as np
import torch

import models

# =============================================================================================
# Mapping (Sec. 3 and the supplementary): bird's-eye-view projection, persistent map
#
# Frames and conventions. The egocentric grid is s x s cells of r metres with the agent in the
# centre cell c = s // 2, heading up: row c - k is k cells ahead, column c + k is k cells to the
# right. The agent's own frame has X to the right, Z ahead and Y up from the floor. Headings are
# degrees clockwise seen from above (RotateRight adds 90, THOR's convention); MoveAhead at heading
# h moves (x, z) by (sin h, cos h) cells. Cell labels, in the paper's order: unknown, navigable,
# target, obstacle.

UNKNOWN, NAVIGABLE, TARGET, OBSTACLE = 0, 1, 2, 3
MAP_CLASSES = ("unknown", "navigable", "target", "obstacle")
# Evidence channels of a projection p (s, s, 10): pixel hits per cell of the floor, of the target
# type, of any other object, and of anything (target or not) higher than MappingConfig.tall; then
# (ours) the ray-cast free-space evidence at the three heights of MappingConfig.free_heights: views
# whose ray through the point above the cell's centre went past it (free), and views that had the
# point in their image at all (seen).
FLOOR, TARGET_HITS, OBSTACLE_HITS, TALL_HITS = 0, 1, 2, 3
FREE, SEEN = slice(4, 7), slice(7, 10)
EVIDENCE_CHANNELS = ("floor", "target", "obstacle", "tall", "free_low", "free_mid", "free_high",
                     "seen_low", "seen_mid", "seen_high")
# Types that carry no evidence: the ceiling (and the agent's own frame, when a segmenter says so).
IGNORED_TYPES = frozenset({"Ceiling"})

# Navigation targets by footprint (median floor area over the iTHOR rooms, measured from the
# metadata): big > ~1.4 m^2 (and the Fridge, tall), medium ~0.4-1 m^2, small < ~0.4 m^2. Used to
# report the paper's per-size recall; the map itself takes any object type as its target.
TARGET_SIZE_GROUPS = {
    "big": ("Bed", "Sofa", "Fridge", "CounterTop", "DiningTable", "Bathtub"),
    "medium": ("Desk", "Dresser", "TVStand", "ArmChair", "CoffeeTable", "Toilet", "ShelvingUnit", "DogBed"),
    "small": ("SideTable", "Stool", "GarbageCan", "Ottoman", "Safe", "LaundryHamper", "Chair"),
}
BIG_TYPES = frozenset(TARGET_SIZE_GROUPS["big"]) - {"CounterTop", "DiningTable"}
"""Types whose sightings need cfg.receptacle_pixels to enter the object memory (a counter or a table is often
seen as a sliver at the frame's edge; a fridge, a bed, a sofa or a bathtub seldom)."""


@dataclass
class MappingConfig:
    size: int = 33
    """s: cells per side of the egocentric window (the paper's 33)."""
    cell: float = 0.25
    """r: metres per cell, THOR's grid step (the paper's 0.25)."""
    fov: float = 60.0
    """Vertical field of view in degrees (ALFRED's 60); K follows from it and the frame size."""
    camera_height: float = 1.65
    """Camera above the floor in metres: ALFRED's agent y (0.90) plus its cameraY (0.75)."""
    tall: float = 1.5
    """Hits higher than this (metres above the floor) also count as 'tall' (walls, fridges; ours)."""
    max_height: float = 2.4
    """Hits higher than this are dropped (the ceiling, should a segmenter miss it; ours)."""
    max_depth: float = 19.9
    """Depth at or beyond this is 'no hit' (THOR's far plane is 20 m)."""
    stride: int = 2
    """Every stride-th pixel of every stride-th row is binned (ours; the paper bins all of them):
    at 2, a pixel is at most ~15 cm wide on the floor inside the window, so cells of 0.25 m keep
    their evidence, at a quarter of the cost."""
    free_heights: tuple = (0.3, 0.7, 1.3)
    """Heights in metres above the floor of the points whose visibility is the free-space
    evidence (ours): low furniture, the agent's body, walls and tall furniture."""
    free_margin: float = 0.125
    """A point is free when the depth at its pixel exceeds its own depth by this much (half a cell)."""
    map_size: int = 129
    """Cells per side of the persistent allocentric map (32 m, the agent starting in its centre)."""
    reach: int = 65
    """Cells per side of the grid one observation is binned into before it joins the persistent map
    (16 m: a room seen from its far end)."""


class Pose(NamedTuple):
    """The agent's dead-reckoned pose: cells right of / ahead of its start, heading (degrees
    clockwise from the start heading, a multiple of 90) and camera horizon (degrees, down > 0)."""
    x_cell: int
    z_cell: int
    heading: float
    horizon: float


@lru_cache(maxsize=16)
def pixel_rays(height, width, fov):
    """The supplementary's back-projection, per pixel (i, j): with K = [[f, 0, c_x], [0, f, c_y],
    [0, 0, 1]], f = (H / 2) / tan(fov / 2), c = (W / 2, H / 2), a pixel at depth d lies at camera
    coordinates x_c = d (j + 1/2 - c_x) / f (right), y_c = d (c_y - i - 1/2) / f (up), z_c = d.
    Returns the two factors (H, W): a = x_c / d and b = y_c / d."""
    f = (height / 2.0) / math.tan(math.radians(fov) / 2.0)
    a = (np.arange(width) + 0.5 - width / 2.0) / f
    b = (height / 2.0 - np.arange(height) - 0.5) / f
    a, b = np.broadcast_arrays(a[None, :], b[:, None])
    return a.astype(np.float32), b.astype(np.float32)


@lru_cache(maxsize=64)
def tilted_rays(height, width, fov, horizon):
    """The same factors after the horizon tilt θ (down > 0), so that X = d a, Z = d (cos θ + b sin θ)
    and Y = h + d (b cos θ - sin θ): returns a, the Z factor and the Y factor, each (H, W) float32."""
    a, b = pixel_rays(height, width, fov)
    t = math.radians(horizon)
    return a, (math.cos(t) + b * math.sin(t)).astype(np.float32), (b * math.cos(t) - math.sin(t)).astype(np.float32)


def check_depth(depth, name="depth"):
    """A depth frame must be (H, W) finite metres; anything else is one clear error."""
    depth = np.asarray(depth)
    if depth.ndim != 2 or depth.shape[0] < 2 or depth.shape[1] < 2:
        raise ValueError(f"{name}: expected an (H, W) frame of metres, got shape {depth.shape}")
    if not np.isfinite(depth).all():
        raise ValueError(f"{name}: {int((~np.isfinite(depth)).sum())} pixels are NaN or infinite")
    return depth.astype(np.float32, copy=False)


def agent_points(depth, horizon, cfg):
    """Every pixel in the agent frame: X right, Z ahead, Y above the floor, each (H, W) metres.
    The camera is tilted down by the horizon θ: Z = z_c cos θ + y_c sin θ, Y = h + y_c cos θ - z_c sin θ."""
    depth = check_depth(depth)
    a, kz, ky = tilted_rays(depth.shape[0], depth.shape[1], float(cfg.fov), float(horizon))
    return a * depth, kz * depth, cfg.camera_height + ky * depth


def rotate(x, z, theta):
    """R(θ): a point of a view turned θ degrees clockwise, in the frame of heading 0."""
    t = math.radians(theta)
    c, s = round(math.cos(t), 12), round(math.sin(t), 12)
    return x * c + z * s, z * c - x * s


def rotate_grid(grid, theta):
    """R(θ) applied to a grid (s, s, ...) centred on the agent, θ a multiple of 90 degrees: each cell
    of a view turned θ clockwise goes where R(θ) takes its centre (exact on the lattice)."""
    if round(theta) % 90:
        raise ValueError(f"view heading {theta} is not a multiple of 90 degrees")
    return np.rot90(grid, k=-(int(round(theta)) // 90) % 4, axes=(0, 1))


def stride_pick(cfg):
    """The pixels the projection bins: every cfg.stride-th of every cfg.stride-th row."""
    k = max(int(cfg.stride), 1)
    return slice(k // 2, None, k), slice(k // 2, None, k)


def bin_view(depth, codes, n_codes, horizon, size, cfg):
    """Bin every pixel of one view into its own size x size grid (heading up): column
    u = c + round(X / r), row v = c - round(Z / r). `codes` (H, W) int (or already taken at
    stride_pick(cfg)): 0 no evidence, 1 floor, 2 .. n_codes - 1 an object class. Returns
    (size, size, n_codes + 1) float32: the hits of each code per cell (competing hits add up) and,
    last, the hits of objects higher than cfg.tall.
    Pixels outside the grid, at the far plane or above cfg.max_height are dropped; only every
    cfg.stride-th pixel of every cfg.stride-th row is binned."""
    depth = check_depth(depth)
    pick = stride_pick(cfg)
    strided = depth[pick]
    if codes.shape == depth.shape:
        codes = codes[pick]
    elif codes.shape != strided.shape:
        raise ValueError(f"class frame {codes.shape} and depth frame {depth.shape} differ in shape")
    a, kz, ky = tilted_rays(depth.shape[0], depth.shape[1], float(cfg.fov), float(horizon))
    depth, a, kz, ky = strided, a[pick], kz[pick], ky[pick]
    c, big = size // 2, 4096      # (w + big).astype(int) - big is floor(w) for every w > -big
    cells = depth / cfg.cell
    u = (a * cells + (c + 0.5 + big)).astype(np.int32) - big                      # (H, W) column
    v = (c + big) - (kz * cells + (0.5 + big)).astype(np.int32)                   # (H, W) row
    height = ky * depth                                                          # (H, W) Y - h
    keep = ((u.view(np.uint32) < size) & (v.view(np.uint32) < size) & (codes > 0)
            & (depth < cfg.max_depth) & (height <= cfg.max_height - cfg.camera_height))
    tall = (height > cfg.tall - cfg.camera_height) & (codes > 1)
    index = (v * size + u) * (2 * n_codes) + codes + n_codes * tall               # (H, W)
    trash = size * size * 2 * n_codes
    counts = np.bincount(np.where(keep, index, trash).ravel(), minlength=trash + 1)[:trash]
    counts = counts.reshape(size, size, 2, n_codes).astype(np.float32)
    return np.concatenate([counts.sum(2), counts[:, :, 1].sum(-1, keepdims=True)], -1)


@lru_cache(maxsize=64)
def free_space_points(height, width, fov, horizon, size, cell, camera_height, free_heights, margin):
    """Where free_space looks, for one camera and grid: the pixel (flat index) of the point above
    each cell's centre at each height, whether it is in the frame (seen), and the depth beyond
    which the point counts as free (its z_c + margin). Each (s, s, K)."""
    f = (height / 2.0) / math.tan(math.radians(fov) / 2.0)
    t = math.radians(horizon)
    c = size // 2
    z = ((c - np.arange(size)) * cell)[:, None, None]                               # (s, 1, 1) ahead
    x = ((np.arange(size) - c) * cell)[None, :, None]                               # (1, s, 1) right
    y = (np.asarray(free_heights, dtype=np.float64) - camera_height)[None, None, :]  # (1, 1, K)
    zc = z * math.cos(t) - y * math.sin(t)                                          # (s, 1, K)
    yc = z * math.sin(t) + y * math.cos(t)
    ok = zc > 1e-3
    zc_safe = np.where(ok, zc, 1.0)
    i = np.floor(height / 2.0 - f * yc / zc_safe).astype(np.int64)                # (s, 1, K)
    j = np.floor(width / 2.0 + f * x / zc_safe).astype(np.int64)                  # (s, s, K)
    i = np.broadcast_to(i, j.shape)
    seen = np.broadcast_to(ok, j.shape) & (i >= 0) & (i < height) & (j >= 0) & (j < width)
    flat = np.clip(i, 0, height - 1) * width + np.clip(j, 0, width - 1)
    return flat, seen, np.broadcast_to(zc + margin, j.shape).astype(np.float32)


def free_space(depth, horizon, size, cfg):
    """Ray-cast free-space evidence of one view (ours), on its own size x size grid (heading up).
    The point above each cell's centre at each height h of cfg.free_heights is put through the
    supplementary's equations the other way: agent frame (X, Y, Z) -> camera z_c = Z cos θ - (Y - h_c)
    sin θ, y_c = Z sin θ + (Y - h_c) cos θ, x_c = X -> pixel (i, j) = (c_y - f y_c / z_c, c_x + f x_c / z_c).
    The point is seen when that pixel is in the frame; it is free when the depth there exceeds z_c
    by cfg.free_margin (the ray went past the point: nothing stands there), which also covers cells
    no pixel of the floor lands in (under a table, beyond the image's bottom edge at a tall height).
    Returns (size, size, 2K) float32: free per height, then seen per height."""
    depth = np.asarray(depth, dtype=np.float32)
    if depth.ndim != 2:
        raise ValueError(f"depth: expected an (H, W) frame of metres, got shape {depth.shape}")
    flat, seen, beyond = free_space_points(depth.shape[0], depth.shape[1], float(cfg.fov), float(horizon), size,
                                           float(cfg.cell), float(cfg.camera_height), tuple(cfg.free_heights),
                                           float(cfg.free_margin))
    free = seen & (depth.ravel()[flat] > beyond)                                    # (s, s, K)
    return np.concatenate([free, seen], -1).astype(np.float32)


def pixel_classes(instances, instance_types, target_type):
    """Per pixel (H, W) int code from an instance frame and its types: 0 no evidence (no instance,
    the ceiling), 1 floor, 2 the target type, 3 any other object."""
    if not isinstance(target_type, str) or not target_type:
        raise ValueError(f"target type must be an object type name such as 'Sofa', got {target_type!r}")
    instances = np.asarray(instances)
    if instances.ndim != 2:
        raise ValueError(f"instances: expected an (H, W) frame of instance ids, got shape {instances.shape}")
    lookup = np.zeros(max(int(instances.max(initial=0)), max(instance_types, default=0)) + 1, dtype=np.int32)
    for k, kind in instance_types.items():
        lookup[k] = 0 if kind in IGNORED_TYPES else 1 if kind == "Floor" else 2 if kind == target_type else 3
    lookup[0] = 0
    return lookup[instances]


def project_view(depth, classes, horizon, theta, cfg):
    """The BEV projection of one view turned θ from the agent's heading, in the agent's frame:
    (s, s, 10) pixel hits of floor, target, obstacle and tall, then free and seen per height
    (EVIDENCE_CHANNELS)."""
    counts = bin_view(depth, classes, 4, horizon, cfg.size, cfg)                  # (s, s, 5)
    free = free_space(depth, horizon, cfg.size, cfg)                              # (s, s, 6)
    return rotate_grid(np.concatenate([counts[..., 1:], free], -1), theta)        # (s, s, 10)


def project_panorama(views, target_type, cfg):
    """The paper's panorama: p = 1/4 Σ_k R(θ_k) p_k over views θ_k = 0, 90, 180, 270 degrees
    (each view a dict with depth, instances, instance_types, horizon, theta). Returns (s, s, 10)."""
    p = np.zeros((cfg.size, cfg.size, len(EVIDENCE_CHANNELS)), dtype=np.float32)
    for view in views:   # four views: the pixels of each are binned at once
        classes = pixel_classes(np.asarray(view["instances"])[stride_pick(cfg)], view["instance_types"], target_type)
        p += project_view(view["depth"], classes, view["horizon"], view["theta"], cfg)
    return p / max(len(views), 1)


def projection_labels(p):
    """Projection alone: per cell the class with the most hits (floor -> navigable, target,
    obstacle), unknown where no pixel landed. (s, s) int64."""
    hits = p[..., [FLOOR, TARGET_HITS, OBSTACLE_HITS]]
    return np.where(hits.sum(-1) > 0, hits.argmax(-1) + 1, UNKNOWN)


GCN_FEATURES = ("floor share", "target share", "obstacle share", "tall share", "any hit",
                "free low", "free mid", "free high", "seen low", "seen mid", "seen high",
                "ahead", "right", "distance")


def gcn_features(p):
    """Node features for the GCN from projections (..., s, s, 10) -> (..., s*s, 14) (GCN_FEATURES),
    scale-free so that a panorama's average and a persistent map's sums give the same features: the
    share of the cell's hits per channel (floor, target, obstacle, tall), whether it has any hit,
    per height the share of the views that saw the point free among those that saw it, and whether
    any did, and the cell's offset from the agent (ahead, right, distance), normalised to [-1, 1]."""
    if p.shape[-1] != len(EVIDENCE_CHANNELS):
        raise ValueError(f"projection: expected {len(EVIDENCE_CHANNELS)} evidence channels "
                         f"({', '.join(EVIDENCE_CHANNELS)}), got {p.shape[-1]}")
    size = p.shape[-2]
    total = p[..., FLOOR] + p[..., TARGET_HITS] + p[..., OBSTACLE_HITS]            # (..., s, s)
    share = p[..., :4] / np.maximum(total, 1e-6)[..., None]                        # (..., s, s, 4)
    seen = p[..., SEEN]
    free = p[..., FREE] / np.maximum(seen, 1e-6)                                   # (..., s, s, 3)
    c = size // 2
    ahead, right = np.meshgrid((c - np.arange(size)) / c, (np.arange(size) - c) / c, indexing="ij")
    position = np.stack([ahead, right, np.hypot(ahead, right) / math.sqrt(2)], -1)  # (s, s, 3)
    position = np.broadcast_to(position, p.shape[:-1] + (3,))
    feats = np.concatenate([share, (total > 0)[..., None], free, seen > 0, position], -1)  # (..., s, s, 14)
    return feats.reshape(p.shape[:-3] + (size * size, feats.shape[-1])).astype(np.float32)


# -- the persistent allocentric map -----------------------------------------------------------
class AlloMap(NamedTuple):
    """Evidence kept across an episode in the start frame (row = origin - z_cell, column = origin +
    x_cell): pixel hits of the floor and of tall things, per object type the hits of that type,
    collisions (a failed MoveAhead into the cell), cells the agent stood on and the free-space
    evidence (free_space: views that saw each height's point free, then views that saw it)."""
    floor: np.ndarray          # (M, M) float32
    tall: np.ndarray           # (M, M) float32
    types: tuple               # object type names, one per channel of `objects`
    objects: np.ndarray        # (M, M, T) float32
    collision: np.ndarray      # (M, M) bool
    visited: np.ndarray        # (M, M) bool
    space: np.ndarray          # (M, M, 2K) float32


def new_map(cfg):
    m = cfg.map_size
    return AlloMap(np.zeros((m, m), np.float32), np.zeros((m, m), np.float32), (),
                   np.zeros((m, m, 0), np.float32), np.zeros((m, m), bool), np.zeros((m, m), bool),
                   np.zeros((m, m, 2 * len(cfg.free_heights)), np.float32))


def _map_index(amap, x_cell, z_cell):
    """(row, column) of start-frame cells in the map, and whether they lie in it."""
    o = amap.floor.shape[0] // 2
    row, col = o - np.asarray(z_cell), o + np.asarray(x_cell)
    return row, col, (row >= 0) & (row < amap.floor.shape[0]) & (col >= 0) & (col < amap.floor.shape[1])


def _check_pose(amap, pose):
    _, _, ok = _map_index(amap, pose.x_cell, pose.z_cell)
    if not ok:
        raise ValueError(f"pose {tuple(pose)} is outside the {amap.floor.shape[0]}-cell persistent map")
    if round(pose.heading) % 90:
        raise ValueError(f"pose heading {pose.heading} is not a multiple of 90 degrees")


def update_map(amap, observation, pose, cfg):
    """Add one observation (depth, instances, instance_types) seen from `pose` to the map; returns
    the new map (the old one is not changed). The view is binned into its own grid of cfg.reach
    cells, turned by R(heading) and added at the dead-reckoned offset."""
    _check_pose(amap, pose)
    depth = check_depth(observation["depth"], "observation depth")
    instances, kinds = np.asarray(observation["instances"]), observation["instance_types"]
    if instances.shape != depth.shape:
        raise ValueError(f"observation instances {instances.shape} and depth {depth.shape} differ in shape")
    types = amap.types + tuple(sorted({t for t in kinds.values() if t not in amap.types
                                       and t != "Floor" and t not in IGNORED_TYPES}))
    lookup = np.zeros(max(int(instances.max(initial=0)), max(kinds, default=0)) + 1, dtype=np.int32)
    for k, kind in kinds.items():   # code 0 nothing, 1 floor, 2 + i the i-th object type
        lookup[k] = 0 if kind in IGNORED_TYPES else 1 if kind == "Floor" else 2 + types.index(kind)
    lookup[0] = 0
    local = bin_view(depth, lookup[instances[stride_pick(cfg)]], 2 + len(types), pose.horizon, cfg.reach, cfg)
    local = np.concatenate([local, free_space(depth, pose.horizon, cfg.reach, cfg)], -1)
    local = rotate_grid(local, pose.heading)                          # (L, L, 3 + T + 2K) start frame
    m, half = amap.floor.shape[0], cfg.reach // 2
    top, left = m // 2 - pose.z_cell - half, m // 2 + pose.x_cell - half  # map cell of local (0, 0)
    r0, r1, c0, c1 = max(top, 0), min(top + cfg.reach, m), max(left, 0), min(left + cfg.reach, m)
    piece = local[r0 - top:r1 - top, c0 - left:c1 - left]
    objects = np.concatenate([amap.objects, np.zeros((m, m, len(types) - len(amap.types)), np.float32)], -1)
    k = amap.space.shape[-1]
    floor, tall, space = amap.floor.copy(), amap.tall.copy(), amap.space.copy()
    floor[r0:r1, c0:c1] += piece[..., 1]
    objects[r0:r1, c0:c1] += piece[..., 2:-1 - k]
    tall[r0:r1, c0:c1] += piece[..., -1 - k]
    space[r0:r1, c0:c1] += piece[..., -k:]
    visited = amap.visited.copy()
    visited[m // 2 - pose.z_cell, m // 2 + pose.x_cell] = True
    return amap._replace(floor=floor, tall=tall, types=types, objects=objects, visited=visited, space=space)


def register_collision(amap, pose):
    """A failed MoveAhead: the cell ahead of `pose` is an obstacle (the paper registers collisions)."""
    _check_pose(amap, pose)
    t = math.radians(pose.heading)
    row, col, ok = _map_index(amap, pose.x_cell + round(math.sin(t)), pose.z_cell + round(math.cos(t)))
    collision = amap.collision.copy()
    if ok:
        collision[row, col] = True
    return amap._replace(collision=collision)


def map_window(amap, pose, target_type, cfg):
    """The egocentric s x s window around `pose`, heading up: (p (s, s, 10) evidence in
    EVIDENCE_CHANNELS, collision (s, s) bool, visited (s, s) bool), for the GCN and the planner."""
    _check_pose(amap, pose)
    if not isinstance(target_type, str) or not target_type:
        raise ValueError(f"target type must be an object type name such as 'Sofa', got {target_type!r}")
    c = cfg.size // 2
    ahead, right = np.meshgrid(c - np.arange(cfg.size), np.arange(cfg.size) - c, indexing="ij")
    x, z = rotate(right.astype(np.float64), ahead.astype(np.float64), pose.heading)
    row, col, ok = _map_index(amap, pose.x_cell + np.rint(x).astype(np.int64), pose.z_cell + np.rint(z).astype(np.int64))
    row, col = np.where(ok, row, 0), np.where(ok, col, 0)
    objects = amap.objects[row, col]                                                 # (s, s, T)
    target = objects[..., amap.types.index(target_type)] if target_type in amap.types else np.zeros(row.shape, np.float32)
    p = np.concatenate([np.stack([amap.floor[row, col], target, objects.sum(-1) - target, amap.tall[row, col]], -1),
                        amap.space[row, col]], -1) * ok[..., None]
    return p.astype(np.float32), amap.collision[row, col] & ok, amap.visited[row, col] & ok


def refine_map(gcn, p, collision=None, visited=None):
    """The map the planner searches: the GCN's most likely class per cell from the projection p
    (s, s, 10), with registered collisions as obstacles and cells the agent stood on as navigable.
    Returns (labels (s, s) int64, log-probabilities (s, s, 4))."""
    size = p.shape[0]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)   # one 33 x 33 map is too small to share: on a busy machine the
    try:                       # threads of its ~200 small operations only wait for each other
        with torch.no_grad():
            logp = gcn(torch.from_numpy(gcn_features(p))[None])[0].reshape(size, size, -1).numpy()
    finally:
        torch.set_num_threads(threads)
    labels = logp.argmax(-1)
    if visited is not None:
        labels = np.where(visited & (labels != TARGET), NAVIGABLE, labels)
    if collision is not None:
        labels = np.where(collision, OBSTACLE, labels)
    return labels, logp


# =============================================================================================
# Perception: the segmentation U-Net's class map split into instances

STUFF_CLASSES = ("Floor", "Wall", "Ceiling")   # split by connectivity only, never at depth steps


def connected_components(n: int, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Component root of each of `n` nodes joined by the edges (u[i], v[i]): hooking of roots
    (the larger onto the smaller) and pointer jumping, all vectorised (Shiloach & Vishkin 1982).
    Returns (n,) the smallest node index of each node's component."""
    parent = np.arange(n)
    while True:
        pu, pv = parent[u], parent[v]
        differ = pu != pv
        if not differ.any():
            return parent
        np.minimum.at(parent, np.maximum(pu, pv)[differ], np.minimum(pu, pv)[differ])
        while True:                                   # pointer jumping: every node to its root
            grand = parent[parent]
            if (grand == parent).all():
                break
            parent = grand


def colour_noise(rgb: np.ndarray) -> float:
    """The pixel noise of a frame (H, W, 3): a robust standard deviation of the differences of
    horizontal neighbours (most neighbours lie on one surface; 0 for the house's flat shading)."""
    d = np.abs(np.diff(rgb[:, ::2].astype(np.int16), axis=1)).ravel()
    return float(np.median(d)) / 0.954          # median |N(0, 2 s^2)| = 0.954 s


def folds_at(depth: np.ndarray, rows: np.ndarray, cols: np.ndarray, planar: float) -> np.ndarray:
    """(N,) bool: pixels (r, c) and (r, c+1) meet at a fold of a surface: the depth step between
    them at most twice the larger step beside them (+ 1 mm), and inverse depth not on one line
    across them (a second difference above `planar` times it, at c or at c+1). Edge pixels
    repeat at the frame's border. Pass depth.T (and swapped indices) for vertical neighbours."""
    d = np.pad(depth.astype(np.float64), ((0, 0), (1, 2)), mode="edge")
    z = [d[rows, cols + k] for k in range(4)]                                 # depth at c-1, c, c+1, c+2
    step = np.abs(z[2] - z[1])
    continuous = step <= 2 * np.maximum(np.abs(z[1] - z[0]), np.abs(z[3] - z[2])) + 1e-3
    inv = [1.0 / np.maximum(v, 1e-3) for v in z]
    bent = ((np.abs(inv[0] - 2 * inv[1] + inv[2]) > planar * inv[1])
            | (np.abs(inv[1] - 2 * inv[2] + inv[3]) > planar * inv[2]))
    return continuous & bent


def split_instances(classes: np.ndarray, depth: np.ndarray, class_names: tuple,
                    depth_step: float = 0.05, depth_ratio: float = 0.03, min_pixels: int = 4,
                    rgb: np.ndarray | None = None, colour_step: float = 3.0, planar: float = 5e-3
                    ) -> tuple[np.ndarray, dict]:
    """Class map (H, W) -> instances (H, W) int32 (0 = none) and {id: type}.

    Two 4-neighbours are one instance when they have the same class and, for objects (not
    Floor / Wall / Ceiling), their depths differ by at most depth_step + depth_ratio * depth
    (metres): two touching cabinets at different distances come apart. With `rgb` (H, W, 3), two
    neighbours whose colours differ by more than colour_step + 6 x the frame's noise (summed over
    channels, 0..255) come apart too unless they meet at a fold: depth continuous across them (a
    change no larger than twice the slope beside them) but not on one plane (the second
    difference of inverse depth above `planar` times it). A box's faces meet at folds and keep
    together; a row of cabinets on one wall, each painted a little differently, comes apart.
    Components of fewer than `min_pixels` pixels get id 0. Ids are 1..N in raster order of their
    first pixel.
    """
    h, w = classes.shape
    stuff = np.isin(np.asarray(class_names), STUFF_CLASSES)
    if rgb is not None:
        colour = rgb.astype(np.int16)
        threshold = colour_step + 6.0 * colour_noise(rgb)

    def joined(a, b, axis):                              # (..) bool: neighbours a and b are one
        ca, cb, da, db = classes[a], classes[b], depth[a], depth[b]
        same = (ca == cb) & (stuff[ca] | (np.abs(da - db) <= depth_step + depth_ratio * np.minimum(da, db)))
        if rgb is None:
            return same
        diff = np.abs(colour[a] - colour[b])                                  # (.., 3)
        edge = same & ~stuff[ca] & (diff[..., 0] + diff[..., 1] + diff[..., 2] > threshold)
        r, c = np.nonzero(edge)                          # the few pairs to test for a fold
        fold = folds_at(depth, r, c, planar) if axis == 0 else folds_at(depth.T, c, r, planar)
        same[r[~fold], c[~fold]] = False
        return same

    # Runs of joined pixels along each row are the nodes; vertical joins between runs the edges.
    right = joined(np.s_[:, :-1], np.s_[:, 1:], 0)                           # (H, W-1)
    starts = np.ones((h, w), dtype=bool)
    starts[:, 1:] = ~right
    run = np.cumsum(starts.ravel()).reshape(h, w) - 1                        # (H, W) run id
    down = joined(np.s_[:-1, :], np.s_[1:, :], 1)                            # (H-1, W)
    up_run, down_run = run[:-1], run[1:]
    # One edge per stretch where the same two runs touch (the left end of the stretch).
    first = down.copy()
    first[:, 1:] &= ~(down[:, :-1] & (up_run[:, 1:] == up_run[:, :-1]) & (down_run[:, 1:] == down_run[:, :-1]))
    run_root = connected_components(int(run[-1, -1]) + 1, up_run[first], down_run[first])
    root = np.flatnonzero(starts)[run_root][run.ravel()]     # pixel -> first pixel of its component
    size = np.bincount(root, minlength=h * w)
    keep = np.nonzero(size >= min_pixels)[0]                 # component roots, in raster order
    ids = np.zeros(h * w, dtype=np.int32)
    ids[keep] = np.arange(1, len(keep) + 1, dtype=np.int32)
    instances = ids[root].reshape(h, w)
    flat_classes = classes.ravel()
    types = {int(i): class_names[int(flat_classes[r])] for i, r in zip(ids[keep], keep)}
    return instances, types


def segment(model, rgb: np.ndarray, depth: np.ndarray, exact: bool = False, with_classes: bool = False) -> tuple:
    """The agent's instance segmentation: RGB (H, W, 3) uint8 and depth (H, W) float metres ->
    ("instances" (H, W) int32, 0 = none; "instance_types" {id: objectType}), the shape and
    meaning of the ground-truth stand-in; `with_classes`: (class ids (H, W), instances, types).
    `model`: models.SegmentationUNet in eval mode (`exact`: its head on every pixel, see classify);
    instances are split by colour edges too if its config says so (colour_split)."""
    rgb, depth = np.asarray(rgb), np.asarray(depth)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"segment: rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    if depth.shape != rgb.shape[:2] or not np.issubdtype(depth.dtype, np.floating):
        raise ValueError(f"segment: depth must be (H, W) float metres matching rgb {rgb.shape[:2]}, "
                         f"got {depth.shape} {depth.dtype}")
    x = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None]   # (1, 3, H, W)
    with torch.no_grad():
        classes = model.classify(x, exact, torch.from_numpy(np.ascontiguousarray(depth, np.float32))[None])[0].numpy()
    instances, types = split_instances(classes, depth, model.cfg.classes, rgb=rgb if model.cfg.colour_split else None)
    return (classes, instances, types) if with_classes else (instances, types)


def keep_freed_memory() -> bool:
    """Ask glibc's malloc to keep freed memory for the next frame instead of handing it back to the
    system (ours, by measurement). The U-Net's per-frame temporaries (up to 11 MB each) otherwise come
    back as fresh pages on every step: ~900k page faults and ~15 ms of a ~75 ms step on one core in
    `bench.py agent`. PyTorch's CPU performance notes make the same point for swapping in jemalloc or
    tcmalloc; this is the same effect without a new dependency. It keeps up to 512 MB of freed memory in
    the process. Returns whether it took effect (False off glibc, e.g. on macOS or Windows)."""
    try:
        libc = ctypes.CDLL("libc.so.6")
        m_trim_threshold, m_mmap_threshold = -1, -3          # glibc's <malloc.h> parameter numbers
        return bool(libc.mallopt(m_mmap_threshold, 32 << 20) and libc.mallopt(m_trim_threshold, 512 << 20))
    except (OSError, AttributeError):
        return False


def load_segmenter(path):
    """The agent's segmentation source from a `train.py seg` checkpoint: a function
    (rgb, depth) -> (instances, instance_types), the same as the +GTSeg stand-in hands over.
    Loading it also sets `keep_freed_memory`, the allocator setting its per-frame work needs."""
    keep_freed_memory()
    model = models.load_segmentation_unet(path)
    return lambda rgb, depth: segment(model, rgb, depth)


# =============================================================================================
# Dead reckoning and the planner's map: the persistent map's cells as the labels A* plans over (Sec. 3.4)

def dead_reckon(pose, last, success, cfg):
    """The pose after the last action: MoveAhead moves one cell along the heading, rotations turn 90
    degrees, LookUp / LookDown tilt by the look step; a failed action changes nothing."""
    if not last or not success:
        return pose
    name = last[0]
    if name == "MoveAhead":
        t = math.radians(pose.heading)
        return pose._replace(x_cell=pose.x_cell + round(math.sin(t)), z_cell=pose.z_cell + round(math.cos(t)))
    if name in ("RotateLeft", "RotateRight"):
        return pose._replace(heading=(pose.heading + (90 if name == "RotateRight" else -90)) % 360)
    if name in ("LookUp", "LookDown"):
        return pose._replace(horizon=pose.horizon + (cfg.look_step if name == "LookDown" else -cfg.look_step))
    return pose


def free_cells(nav, amap, pose, around=3):
    """The planner's cells in the start frame: (x_cell, z_cell) of every navigable cell, the cells
    stood on, and the unseen cells within `around` cells of the agent (the floor below the camera's
    view), minus registered collisions (A* plans over the seen floor only, Sec. 3.4)."""
    o = nav.shape[0] // 2
    r, c = o - pose.z_cell, o + pose.x_cell
    near = np.zeros(nav.shape, bool)
    near[max(r - around, 0):r + around + 1, max(c - around, 0):c + around + 1] = True
    free = ((nav == NAVIGABLE) | amap.visited | ((nav == UNKNOWN) & near)) & ~amap.collision
    rows, cols = np.nonzero(free)
    return set(zip((cols - o).tolist(), (o - rows).tolist()))


def projection_nav(amap, cfg):
    """The projection-only map over the whole persistent map: floor where floor hits outnumber the
    object hits cfg.floor_ratio times, obstacle where objects dominate, unknown where nothing was seen."""
    objects = amap.objects.sum(-1) + amap.tall
    nav = np.where(amap.floor > cfg.floor_ratio * objects, NAVIGABLE,
                   np.where(objects > 0, OBSTACLE, UNKNOWN)).astype(np.int8)
    return nav


def paste_window(nav, labels, pose):
    """Write an egocentric window of labels (s, s) (heading up) into the allocentric map `nav`."""
    nav = nav.copy()
    s = labels.shape[0]
    c = s // 2
    ahead, right = np.meshgrid(c - np.arange(s), np.arange(s) - c, indexing="ij")
    x, z = rotate(right.astype(np.float64), ahead.astype(np.float64), pose.heading)
    o = nav.shape[0] // 2
    row = o - (pose.z_cell + np.rint(z).astype(np.int64))
    col = o + pose.x_cell + np.rint(x).astype(np.int64)
    ok = (row >= 0) & (row < nav.shape[0]) & (col >= 0) & (col < nav.shape[1]) & (labels != UNKNOWN)
    nav[row[ok], col[ok]] = np.where(labels[ok] == TARGET, OBSTACLE, labels[ok])
    return nav


# =============================================================================================
# The object memory: one entry per object instance the agent has seen (its type and where, in metres
# of the start frame), the semantic part of the agent's map, and what it knows of their state.

STRUCTURE = frozenset({"Floor", "Wall", "Ceiling"})


@dataclass
class ObjectEntry:
    """One object instance in the object memory: its type, centre (metres right of / ahead of the start,
    height above the floor) and how many frames saw it."""
    kind: str
    x: float
    z: float
    y: float
    seen: int = 1
    placed: bool = False
    """The agent put something of this type here itself (not to be picked up again by a pick-two task)."""
    key: int = 0
    """A number that stays with the entry (planning goals already tried are kept by it)."""


@dataclass
class ObjectMemory:
    """What the agent knows of the room's objects, changed by `remember_objects`, `mark_placed`,
    `forget_nearest` and the skills' success tests (skills.after)."""
    entries: list = field(default_factory=list)
    """ObjectEntry per instance seen."""
    opened: list = field(default_factory=list)
    """(type, x, z, y) of receptacles the agent opened and has not closed."""
    ruled_out: list = field(default_factory=list)
    """(type, x, z, y) where THOR said the thing the mask hit cannot take the action ('not an Openable
    object'): what the segmentation calls that type there is something else; its sightings are ignored."""
    sliced: tuple = ()
    """Types the agent has sliced: later operations on them look for the pieces (e.g. TomatoSliced) first."""
    slice_points: tuple = ()
    """(type, x, z, y) where the agent sliced: the pieces lie there (the learned segmentation often calls
    them by another class, and a whole one elsewhere in the room is not what the sentence means)."""
    placing: tuple = ()
    """(type, x, z, y): the type just put down and the receptacle it went to; the next frame's sighting of
    that type nearest the receptacle is marked as placed."""
    put_mask: tuple = ()
    """(mask, pose) of the pixels the last put changed, seen from where it stood: the object it put down,
    whatever class the segmentation gives it (a piece of potato in a fridge comes out as "Candle")."""


class Sighting(NamedTuple):
    """One instance of a frame: its type, pixels within reach, pixels, instance id, centre (start frame)."""
    type: str
    near: int
    pixels: int
    id: int
    x: float
    z: float
    y: float


def instance_stats(observation, pose, reach, map_cfg, stride=2):
    """Per instance of the frame a Sighting, from every `stride`-th pixel row and column (pixel counts
    scaled back); `reach`: metres within which a pixel counts as within reach. One bincount per
    coordinate: no loop over pixels."""
    instances = np.asarray(observation["instances"])
    depth = check_depth(observation["depth"])
    X, Z, Y = agent_points(depth, pose.horizon, map_cfg)                      # (H, W) agent frame
    n = max(int(instances.max(initial=0)), max(observation["instance_types"], default=0)) + 1
    sub = (slice(None, None, stride), slice(None, None, stride))
    valid = depth[sub] < map_cfg.max_depth
    ids, X, Z, Y = instances[sub][valid], X[sub][valid], Z[sub][valid], Y[sub][valid]
    scale = stride * stride
    count = np.bincount(ids, minlength=n).astype(np.float64)
    near = np.bincount(ids[np.hypot(X, Z) <= reach], minlength=n) * scale
    sums = [np.bincount(ids, weights=c, minlength=n) for c in (X, Z, Y)]
    out = []
    for k, kind in observation["instance_types"].items():
        if kind in STRUCTURE or kind in IGNORED_TYPES or k >= n or count[k] == 0:
            continue
        ax, az, y = sums[0][k] / count[k], sums[1][k] / count[k], sums[2][k] / count[k]
        wx, wz = rotate(ax, az, pose.heading)
        out.append(Sighting(kind, int(near[k]), int(count[k] * scale), k,
                            pose.x_cell * map_cfg.cell + wx, pose.z_cell * map_cfg.cell + wz, y))
    return out


def nearest_entry(objects, kind, x, z, y):
    """The entry of `kind` nearest (x, z, y) in 3-D (stacked drawers stay apart), or None."""
    return min((o for o in objects if o.kind == kind), default=None,
               key=lambda o: math.dist((o.x, o.z, o.y), (x, z, y)))


def new_entry(objects, kind, x, z, y):
    """A fresh object-memory entry of `kind` at (x, z, y), its key one above every key in `objects`."""
    return ObjectEntry(kind, x, z, y, key=1 + max((o.key for o in objects), default=0))


def remember_objects(objects, stats, min_pixels, big_pixels, merge_distance):
    """The object memory's entries after one frame: each sighting of at least `min_pixels` pixels
    (`big_pixels` for BIG_TYPES) joins the entry of its type within `merge_distance` metres (running
    mean) or starts a new one."""
    objects = [copy.copy(o) for o in objects]
    for kind, _, count, _, x, z, y in stats:
        if count < (big_pixels if kind in BIG_TYPES else min_pixels):
            continue   # a fridge or a bed is never a speck: one is the segmentation's mistake
        best = nearest_entry(objects, kind, x, z, y)
        if best is not None and math.dist((best.x, best.z, best.y), (x, z, y)) < merge_distance:
            w = 1.0 / (best.seen + 1)
            best.x, best.z, best.y = best.x + w * (x - best.x), best.z + w * (z - best.z), best.y + w * (y - best.y)
            best.seen += 1
        else:
            objects.append(new_entry(objects, kind, x, z, y))
    return objects


def forget_nearest(objects, kind, x, z, y):
    """The object memory without the entry of `kind` nearest (x, z, y) (one the mask protocol found
    nothing at, or THOR refused)."""
    gone = nearest_entry(objects, kind, x, z, y)
    return [o for o in objects if o is not gone]


def mark_placed(objects, stats, kind, x, z, y, changed=False, radius=0.4):
    """The object memory with the entry of `kind` the agent just put down into the receptacle seen at
    (x, z, y) marked `placed` (a pick-two task must not pick it up again): the sighting of that type within
    reach nearest the receptacle, or, when the frame shows none (hidden in a bin), a new entry there.
    `changed`: (x, z, y) is the centre of the pixels the put changed, where the thing now is: the
    entry within `radius` metres of it is the thing, else a new one (the one beside it is the next to fetch)."""
    if changed:
        best = nearest_entry(objects, kind, x, z, y)
        there = best is not None and math.dist((best.x, best.z, best.y), (x, z, y)) < radius
    else:
        seen = [s for s in stats if s[0] == kind and s[1] > 0]
        best = nearest_entry(objects, kind, *min(seen, key=lambda s: math.dist(s[4:], (x, z, y)))[4:]) if seen else None
        there = bool(seen)
    if not there:
        best = new_entry(objects, kind, x, z, y)
        objects = objects + [best]
    if best is not None:
        best.placed = True
    return objects


def known_rank(types, objects, placed=False):
    """The ranked types up to the first one the object memory knows: a lower-ranked candidate ("Toilet"
    for "the counter") is taken only while no better-ranked one has been seen anywhere in the room.
    `placed`: what the agent put down itself counts (a receptacle to put into, not a thing to pick up)."""
    seen = {o.kind for o in objects if placed or not o.placed}
    for i, kind in enumerate(types):
        if kind in seen:
            return tuple(types[:i + 1])
    return tuple(types)


def place_distance(at, x, z, y):
    """Metres from a place `at` (x, z[, radius[, y]]) to a point: across the floor, or in 3-D when the place
    has a height (the piece in the microwave, not the potato on the shelf above it)."""
    if len(at) > 3:
        return math.dist((at[0], at[1], at[3]), (x, z, y))
    return math.hypot(at[0] - x, at[1] - z)


def changed_pixels(before, after, depth, near=0.6, threshold=24):
    """(H, W) bool: the pixels whose colour an action changed, farther than `near` metres (Unity THOR draws
    the held object in front of the camera; its disappearance is not the thing put down)."""
    diff = np.abs(np.asarray(after, np.int16) - np.asarray(before, np.int16)).max(-1)
    return (diff > threshold) & (np.asarray(depth) > near)
