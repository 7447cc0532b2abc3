"""MoViLan: the agent (Saha et al. 2021), one section per module of the paper.

It sees only what `../shared/DESIGN.md` allows: RGB, depth, lastActionSuccess, a failure reason without
objectIds, its own actions and the instruction text. It never imports `house/`.
"""
import ctypes
import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from PIL import Image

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


def segment(model, rgb: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, dict]:
    """The agent's instance segmentation: RGB (H, W, 3) uint8 and depth (H, W) float metres ->
    ("instances" (H, W) int32, 0 = none; "instance_types" {id: objectType}), the shape and
    meaning of the ground-truth stand-in. `model`: models.SegmentationUNet in eval mode."""
    rgb, depth = np.asarray(rgb), np.asarray(depth)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"segment: rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    if depth.shape != rgb.shape[:2] or not np.issubdtype(depth.dtype, np.floating):
        raise ValueError(f"segment: depth must be (H, W) float metres matching rgb {rgb.shape[:2]}, "
                         f"got {depth.shape} {depth.dtype}")
    x = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None]   # (1, 3, H, W)
    with torch.no_grad():
        classes = model.classify(x)[0].numpy()                               # (H, W)
    return split_instances(classes, depth, model.cfg.classes, rgb=rgb)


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
# Cross-modal grounding (LingUNet) and disambiguation

LABEL_THRESHOLD = 0.74
"""Cosine similarity of the best visible class below which a word's object counts as "not in view"
(the best balance of right answers and right "not in view"s on tests/alternative_names_dev.tsv)."""


def word_is_blank(word):
    """Whether a word has nothing to compare: empty, or punctuation and spaces only."""
    return not any(ch.isalnum() for ch in word)


def disambiguate(word, visible_types, threshold=LABEL_THRESHOLD, encoder=None):
    """The visible class a word that names no known class means, by label comparison [MoViLan,
    "Disambiguation"]: the class whose name is most similar to the word (cosine of all-MiniLM-L6-v2
    embeddings), or None when none reaches `threshold` (not in view) or the word is punctuation."""
    types = sorted(set(visible_types))
    if not types or word_is_blank(word):
        return None
    sim = models.label_similarity([word], types, encoder)[0]          # (len(types),)
    best = int(sim.argmax())
    return types[best] if float(sim[best]) >= threshold else None


# Pixel comparison [MoViLan, "Disambiguation"]: backbone embeddings of reference images of the word
# against crops of the visible instances. The paper searches the web for the references; offline they
# come from an image bank folder, DIR/<word>/*.png (the default one is made by `python train.py lingunet`
# from crops of rooms('training') renders; point --image-bank at real photos to use those).
DEFAULT_IMAGE_BANK = Path.home() / ".cache" / "movilan-pytorch" / "image_bank"
PIXEL_THRESHOLD = 0.5
"""Mean cosine similarity to the references below which no visible instance is the word's object (a round
value, not tuned)."""


def bank_images(bank, word):
    """The reference images of a word, (N, H, W, 3) uint8 arrays, or None when the bank has no folder
    for it. Raises ValueError (one line naming the folder) when the folder holds no PNG."""
    folder = Path(bank) / models.normalize_word(word)
    if not folder.is_dir():
        return None
    paths = sorted(folder.glob("*.png"))
    if not paths:
        raise ValueError(f"image bank folder {folder} holds no .png image")
    return [np.asarray(Image.open(q).convert("RGB")) for q in paths]


def pixel_similarity(backbone, references, crops, size=96):
    """(len(crops),) mean over the references of the cosine similarity of backbone embeddings."""
    ref = models.image_embeddings(backbone, references, size)             # (R, 1280)
    crop = models.image_embeddings(backbone, crops, size)                 # (C, 1280)
    return (crop @ ref.T).mean(1)                                         # (C,)


def instance_crops(rgb, instances, ids):
    """The bounding-box crop of each instance id in the frame."""
    out = []
    for i in ids:
        ys, xs = np.nonzero(instances == i)
        out.append(rgb[ys.min():ys.max() + 1, xs.min():xs.max() + 1])
    return out


def disambiguate_by_pixels(backbone, word, rgb, instances, candidate_ids, bank=DEFAULT_IMAGE_BANK,
                           threshold=PIXEL_THRESHOLD):
    """The visible instance most like the bank's images of `word`, or None (no references for the word,
    no candidate, or none similar enough)."""
    ids = [i for i in candidate_ids if (instances == i).any()]
    if word_is_blank(word) or not ids:
        return None
    references = bank_images(bank, word)
    if references is None:
        return None
    sim = pixel_similarity(backbone, references, instance_crops(rgb, instances, ids))
    best = int(sim.argmax())
    return ids[best] if float(sim[best]) >= threshold else None


# LingUNet grounding [MoViLan Sec. 5]: when more than one instance of the wanted type is in view, the
# instance of the segmentation with the largest share of LingUNet's probability mass is the one meant.
# A LingUNet trained with the segmentation's classes (LingUNetConfig.classes, ours) also reads the
# U-Net's class per pixel, the one the agent's segmentation computes for the frame anyway.
DEFAULT_SEGMENTER = Path(__file__).resolve().parent / "checkpoints" / "seg.pt"


class GroundingModel(NamedTuple):
    backbone: "models.EfficientNetLite0"   # frozen ImageNet weights (the pass segmentation shares)
    lingunet: "models.LingUNet"
    segmenter: "models.SegmentationUNet | None" = None   # the class map's source, when LingUNet reads one


def load_grounding(path, backbone=None, segmenter=DEFAULT_SEGMENTER):
    """LingUNet from `python train.py lingunet`'s checkpoint, on the pip package's backbone; when it
    reads the segmentation's classes, also the U-Net of `segmenter` (a path or a loaded model), whose
    classes must be the ones LingUNet was trained with. `segmenter=None`: the class map is always
    painted from instances the caller hands over (the agent's, or the + GTSeg ground truth)."""
    if backbone is None:
        backbone = models.load_efficientnet_lite0(models.EfficientNetLite0()).eval()
    lingunet = models.load_lingunet(path)
    if not lingunet.cfg.classes or segmenter is None:
        return GroundingModel(backbone, lingunet)
    if not isinstance(segmenter, torch.nn.Module):
        segmenter = models.load_segmentation_unet(segmenter)
    if tuple(segmenter.cfg.classes) != tuple(lingunet.cfg.classes):
        raise ValueError(f"{path}: LingUNet was trained on another segmentation's classes "
                         f"({len(lingunet.cfg.classes)} against the U-Net's {len(segmenter.cfg.classes)})")
    return GroundingModel(backbone, lingunet, segmenter)


def instance_classes(instances, instance_types, class_names):
    """(H, W) class ids (index into class_names, -1: none) painted from an instance segmentation, e.g.
    the agent's `segment` output: the `classes` argument of `ground` without a second U-Net pass."""
    index = {name: k for k, name in enumerate(class_names)}
    instances = np.asarray(instances)
    lookup = np.full(int(instances.max()) + 1, -1, dtype=np.int64)
    for i, t in instance_types.items():
        if 0 <= i < len(lookup):
            lookup[i] = index.get(t, -1)
    lookup[0] = -1
    return lookup[instances]


@torch.no_grad()
def grounding_map(model, rgb, words, features=None, classes=None):
    """(H, W) probability over the frame's pixels of being the object the labelled words mean.
    rgb (H, W, 3) uint8; words: [(word, slot label)]; features: the backbone maps at strides 2..32
    if the segmentation pass already made them; classes: the segmentation U-Net's class id per
    pixel (H, W) if already computed (`SegmentationUNet.classify`), else LingUNets that read it run
    model.segmenter on the frame."""
    cfg = model.lingunet.cfg
    x = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None]     # (1, 3, H, W)
    if features is None:
        features = models.backbone_features(model.backbone, x, cfg.encoder_size)
    shares = None
    if cfg.classes:
        if classes is None:
            classes = model.segmenter.classify(x)[0]
        shares = models.class_fractions(torch.as_tensor(np.asarray(classes), dtype=torch.long)[None],
                                        len(cfg.classes), features[1].shape[-2:])      # (1, n, h, w)
    ids, mask = models.encode_grounding_text([([w for w, _ in words], [s for _, s in words])], cfg)
    logits = model.lingunet(features[1:5], ids, mask, shares)                 # (1, h, w)
    return models.LingUNet.probabilities(logits, rgb.shape[:2])[0]          # (H, W)


def ground(model, rgb, words, instances, instance_types, candidate_types, features=None, classes=None):
    """The instance id the labelled words [(word, slot)] refer to among the instances of
    candidate_types in view (instances: (H, W) ids; instance_types: id -> type), or None when none
    is in view. One candidate is returned without running LingUNet. features / classes: the
    backbone maps and the U-Net's class ids of this frame when the caller has them (see grounding_map)."""
    present = set(np.unique(instances).tolist())
    ids = sorted(i for i, t in instance_types.items() if t in set(candidate_types) and i in present)
    if len(ids) <= 1:
        return ids[0] if ids else None
    p = grounding_map(model, rgb, words, features, classes)
    mass = models.instance_mass(p, torch.from_numpy(np.asarray(instances)), max(present) + 1)
    return max(ids, key=lambda i: float(mass[i]))


# =============================================================================================
# The agent: MoViLan.act(observation, memory) -> (action, memory)
#
# The agent keeps everything it knows in its memory (passed in and returned, never on `self`): the
# dead-reckoned pose, the persistent map (mapping section), an object memory (one entry per object
# instance it has seen: type and where, in metres of the start frame), the behaviours of the
# instruction (planner.py's rule tree) and where it is in them. Each behaviour becomes a short list of
# operations ("reach a type", "interact with a type"), each operation a few low-level actions: A* over
# the agent's own map to a pose from which the object is in view within reach, the horizon turned
# towards it, then (action, pixel mask) from its own instance segmentation (Sec. 3.5).
import copy
from dataclasses import field, replace

from planner import OPENABLE

NAVIGATION = ("MoveAhead", "RotateLeft", "RotateRight", "LookUp", "LookDown")
INTERACTIONS = ("PickupObject", "PutObject", "OpenObject", "CloseObject", "ToggleObjectOn", "ToggleObjectOff",
                "SliceObject")
CLOSED_CONTAINERS = frozenset({"Fridge", "Microwave", "Cabinet", "Drawer", "Safe"})
"""Closed receptacles a small object may hide in: opened one after another when a search finds nothing."""
SINGLE_APPLIANCES = frozenset({"Fridge", "Microwave"})   # one per iTHOR kitchen
STATE_CHANGES = ("HeatObject", "CoolObject", "CleanObject")   # sub-goals that change the object they move
STRUCTURE = frozenset({"Floor", "Wall", "Ceiling"})
KNIVES = ("Knife", "ButterKnife")
LAMPS = frozenset({"FloorLamp", "DeskLamp"})
SURFACES = ("CounterTop", "DiningTable", "SideTable", "Desk", "CoffeeTable", "Dresser", "Shelf", "Bed", "Sofa",
            "ArmChair")
"""Where the agent sets down what it holds when the hand must be freed (ours)."""
PIECE_RADIUS = 0.3
"""Metres from where the agent cut within which it takes the pieces (a sliced apple's pieces lie within
about 0.15 m of the whole's centre; ours)."""
PUT_PIXELS = 5
"""Changed pixels a put needs before the agent takes them for the thing it put down (a piece of potato at
the back of a microwave shows a dozen; ours)."""
STOWED_RADIUS = 0.15
"""Metres from the centre of what a put changed within which the agent takes an instance of any class for the
piece it put into a fridge or a microwave (what else is in there lies farther; ours)."""
PIECE_PIXELS = 4000
"""At most this many pixels for an instance the agent takes for a piece whatever its class (a piece is small;
a shelf, a counter or a microwave is not; ours)."""
PLAN_TIERS = ({}, {"optimistic": True}, {"optimistic": True, "escape": 2})
"""free_cells' arguments for A*, tried in turn: the seen floor, then unseen cells too, then the mapped
obstacles next to the agent too."""
DESTINATION_RADIUS = 0.35
"""Metres (across the floor) from a remembered receptacle within which an object counts as lying in it
(MoViLan._destination; ours: a bin's, a box's or a bowl's half width)."""


@dataclass
class AgentConfig:
    reach: float = 1.5
    """Metres (horizontal, from the agent's axis) within which an object can be interacted with (ALFRED's
    visibility distance)."""
    stand_min: float = 0.5
    """Closest a planning goal puts the agent to an object (metres, ours)."""
    stand_max: float = 1.25
    """Farthest a planning goal puts the agent from an object (metres, ours: a margin inside `reach`)."""
    min_pixels: int = 24
    """Pixels within reach an instance needs before the agent interacts with it, and pixels a sighting needs
    to enter the object memory (ours: the learned segmentation's specks of a few pixels are mostly wrong)."""
    receptacle_pixels: int = 150
    """Pixels within reach a receptacle needs before the agent puts into, opens or closes it (ours: from
    within reach a bin, a bowl or a drawer front covers several hundred pixels, and smaller specks of these
    types in the learned segmentation are mostly a thing beside them)."""
    merge_distance: float = 0.4
    """Two sightings of one type closer than this (metres) are one object in the object memory (ours)."""
    explore_spacing: float = 1.5
    """A place is unexplored when no panorama was taken within this many metres of it (ours)."""
    behaviour_steps: int = 160
    """Steps one behaviour may take before the agent gives it up and goes on (ours)."""
    search_steps: int = 30
    """Steps a search may spend walking to one closed container to open it before it goes on (ours)."""
    narrow_steps: int = 100
    """Steps of a behaviour after which a pickup takes a lower-ranked type in view even though the search
    for the likelier ones has not ended (ours)."""
    start_horizon: float = 30.0
    """ALFRED's episodes start looking 30 degrees down."""
    horizons: tuple = (-30.0, 60.0)
    """The camera horizon range (THOR: up to 30 up, 60 down)."""
    look_step: float = 15.0
    """LookUp / LookDown step in degrees (ALFRED's 15)."""
    max_off: float = 25.0
    """Degrees off the heading a planning goal may leave an object (within the camera's 30-degree half field
    of view, with a margin for the object's size; ours)."""
    floor_ratio: float = 2.0
    """A cell is free when its floor hits outnumber its object hits this many times (projection rule, ours)."""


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
class Memory:
    """Everything the agent carries from one step to the next (returned by `act`, never kept on the agent)."""
    pose: Pose
    amap: "AlloMap"
    nav: np.ndarray
    """(M, M) int8 map labels kept across the episode, the planner's map (UNKNOWN, NAVIGABLE, TARGET, OBSTACLE)."""
    behaviours: list
    ops: list = field(default_factory=list)
    index: int = -1
    """Which behaviour is running (-1: none yet)."""
    op: int = 0
    objects: list = field(default_factory=list)
    held: str = ""
    opened: list = field(default_factory=list)
    """(type, x, z, y) of receptacles the agent opened and has not closed."""
    panoramas: list = field(default_factory=list)
    """(x, z) metres where the agent took a panorama looking down (horizon > 0: the floor, tables, counters)."""
    level_panoramas: list = field(default_factory=list)
    """(x, z) metres where the agent took a panorama at horizon 0 (what stands above the camera: wall
    cabinets, microwaves over the stove, high shelves, which a downward view never shows)."""
    surveyed: bool = False
    """The first survey (both panoramas where the episode starts) is done."""
    sliced: tuple = ()
    """Types the agent has sliced: later operations on them look for the pieces (e.g. TomatoSliced) first."""
    slice_points: tuple = ()
    """(type, x, z, y) where the agent sliced: the pieces lie there (the learned segmentation often calls
    them by another class, and a whole one elsewhere in the room is not what the sentence means)."""
    turns: int = 0
    """Rotations of the panorama under way (0: none)."""
    path: list = field(default_factory=list)
    tried: set = field(default_factory=set)
    """Planning goals ((cell, heading), entry) already tried for the current operation."""
    searched: set = field(default_factory=set)
    """(type, x, z, y) of the containers opened in the current search (a door swung open moves the centre
    of what is seen of it: same_opened tells whether a sighting is one of them)."""
    last: tuple = ()
    """The last action: (name,) or (name, target type)."""
    steps: int = 0
    behaviour_start: int = 0
    retries: int = 0
    log: list = field(default_factory=list)
    """(step, behaviour index, message) of what the agent decided; `eval.py` prints it."""
    failed_behaviours: list = field(default_factory=list)
    """(behaviour index, reason) of behaviours given up."""
    hint: tuple = ()
    """The place types the last GotoLocation named: the first containers a search opens."""
    walked: int = 0
    """Actions of the current hard / arbitrary navigation already taken."""
    placing: tuple = ()
    """(type, x, z, y): the type just put down and the receptacle it went to; the next frame's sighting of
    that type nearest the receptacle is marked as placed."""
    ruled_out: list = field(default_factory=list)
    """(type, x, z, y) where THOR said the thing the mask hit cannot take the action ('not an Openable
    object'): what the segmentation calls that type there is something else; its sightings are ignored."""
    path_tier: int = 0
    """Which of PLAN_TIERS the current path was planned over (its next MoveAhead is checked on that map)."""
    op_start: int = 0
    """The step the current operation began (a search's detour to a container is cut off after
    cfg.search_steps)."""
    frame: object = None
    """The RGB frame the last action was chosen on (a put's changed pixels are measured against it)."""
    put_mask: tuple = ()
    """(mask, pose) of the pixels the last put changed, seen from where it stood: the object it put down,
    whatever class the segmentation gives it (a piece of potato in a fridge comes out as "Candle")."""
    wide: bool = False
    """The current operation may take the lower-ranked types of its argument (Behaviour.close): its search
    for the types the name most likely means has failed, or took cfg.narrow_steps."""


def behaviour_ops(b):
    """The operations of one behaviour (the rule tree's manipulation compositions, as ALFRED's expert
    writes them): ('goto', types), ('act', action, types) (reach an instance of one of the types, then
    interact), ('put', types) (open first when closed), ('look', actions)."""
    first = tuple(b.objects[0]) if b.objects else ()
    second = tuple(b.objects[1]) if len(b.objects) > 1 else ()
    s = b.subgoal
    if s == "GotoLocation":
        return [("goto", first)]
    if s == "PickupObject":
        if first and set(first) <= LAMPS:   # "click the light on" read as a pickup: lamps are switched, not carried
            return [("act", "ToggleObjectOn", first)]
        return [("act", "PickupObject", first)]
    if s == "PutObject":
        return [("put", second)]
    if s == "HeatObject":
        mw = ("Microwave",)
        return [("act", "OpenObject", mw), ("put", mw), ("act", "ToggleObjectOn", mw),
                ("act", "ToggleObjectOff", mw), ("act", "OpenObject", mw), ("act", "PickupObject", first),
                ("act", "CloseObject", mw)]
    if s == "CoolObject":
        fridge = ("Fridge",)
        return [("act", "OpenObject", fridge), ("put", fridge), ("act", "OpenObject", fridge),
                ("act", "PickupObject", first), ("act", "CloseObject", fridge)]
    if s == "CleanObject":
        return [("put", ("SinkBasin",)), ("act", "ToggleObjectOn", ("Faucet",)),
                ("act", "ToggleObjectOff", ("Faucet",)), ("act", "PickupObject", first)]
    if s == "SliceObject":
        return [("act", "SliceObject", first)]
    if s == "ToggleObject":
        return [("act", "ToggleObjectOff" if b.toggle == "off" else "ToggleObjectOn", first)]
    if s in ("OpenObject", "CloseObject"):
        return [("act", s, first)]
    if s == "Look":
        return [("look", tuple(b.actions))]
    if s == "Navigate":   # walked only when no later behaviour names a target (MoViLan._next_behaviour)
        return [("look", tuple(b.actions))]
    return []


def agree_on_objects(behaviours):
    """A pickup's ranked types re-ordered by the next behaviour that handles the held object (a put, heat,
    cool, clean), when that one's first type is among them: a later sentence often names the object more
    precisely ("the bottle" ... "leave the spraybottle")."""
    out = list(behaviours)
    for i, b in enumerate(out):
        if b.subgoal != "PickupObject" or not b.objects or len(b.objects[0]) == 1:
            continue
        mine = tuple(b.objects[0])
        for later in out[i + 1:]:
            if later.subgoal == "PickupObject":
                break
            if later.subgoal in ("PutObject",) + STATE_CHANGES and later.objects:
                theirs = [t for t in later.objects[0] if t in mine or not mine]   # no name: the later one's
                if theirs and (not mine or theirs[0] != mine[0]):
                    ranked = tuple(theirs) + tuple(t for t in mine if t not in theirs)
                    close = (min(len(theirs), later.close[0]) if later.close else 1,) + tuple(b.close[1:])
                    # (a NamedTuple from eval.py's --parse expert, or a planner.Behaviour dataclass)
                    changes = dict(objects=(ranked,) + tuple(b.objects[1:]), close=close)
                    out[i] = b._replace(**changes) if hasattr(b, "_replace") else replace(b, **changes)
                break
    return out


def wrong_kind(message):
    """Whether a failure says the object cannot take the action at all (THOR's 'must have the property
    CanPickup', 'NOT a receptacle', 'not an Openable object', 'not toggleable', 'not a valid Object Type to be
    placed in'): another ranked type is tried."""
    text = message.lower()
    return any(s in text for s in ("canpickup", "not pickupable", "not a receptacle", "not receptacle",
                                   "not an openable", "not toggleable", "canbesliced",
                                   "not a valid object type to be placed"))


def known_rank(types, objects, placed=False):
    """The ranked types up to the first one the object memory knows: a lower-ranked candidate ("Toilet"
    for "the counter") is taken only while no better-ranked one has been seen anywhere in the room.
    `placed`: what the agent put down itself counts (a receptacle to put into, not a thing to pick up)."""
    seen = {o.kind for o in objects if placed or not o.placed}
    for i, kind in enumerate(types):
        if kind in seen:
            return tuple(types[:i + 1])
    return tuple(types)


def open_radius(kind):
    """Metres within which a sighting of `kind` is the instance the agent opened: a fridge's or a
    microwave's centre moves with its door when it opens, a drawer's or a cabinet's little (ours)."""
    return 1.0 if kind in SINGLE_APPLIANCES else 0.6


def same_opened(entry, kind, at):
    """Whether an entry (type, x, z, y) of the receptacles the agent opened is the instance of `kind` seen
    at `at` (x, z[, y]): near enough across the floor (open_radius) and, for drawers and cabinets stacked
    one over another, at the same height."""
    if entry[0] != kind or math.hypot(entry[1] - at[0], entry[2] - at[1]) >= open_radius(kind):
        return False
    return len(at) < 3 or kind in SINGLE_APPLIANCES or abs(entry[3] - at[2]) < 0.15


def face_mask(mask, depth, margin=0.1):
    """A door's mask without what stands in front of it: the pixels no nearer than `margin` metres before
    the mask's median depth (a pepper shaker on the counter below a wall cabinet, taken by the learned
    segmentation for part of it, would otherwise win ALFRED's mask protocol: 'not an Openable object')."""
    d = depth[mask]
    if d.size == 0:
        return mask
    face = mask & (depth >= float(np.median(d)) - margin)
    return face if face.sum() >= 10 else mask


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


def interaction_target(b):
    """The types a manipulation behaviour walks up to first (what a GotoLocation before it should reach)."""
    ops = behaviour_ops(b)
    for op in ops:
        if op[0] in ("act", "put"):
            return op[2] if op[0] == "act" else op[1]
    return ()


def instance_stats(observation, pose, cfg, map_cfg, stride=2):
    """Per instance of the frame: (type, pixels within reach, pixels, id, centre x, z, y in the start
    frame, metres), from every `stride`-th pixel row and column (pixel counts scaled back). One bincount
    per coordinate: no loop over pixels."""
    instances = np.asarray(observation["instances"])
    depth = check_depth(observation["depth"])
    X, Z, Y = agent_points(depth, pose.horizon, map_cfg)                      # (H, W) agent frame
    n = max(int(instances.max(initial=0)), max(observation["instance_types"], default=0)) + 1
    sub = (slice(None, None, stride), slice(None, None, stride))
    valid = depth[sub] < map_cfg.max_depth
    ids, X, Z, Y = instances[sub][valid], X[sub][valid], Z[sub][valid], Y[sub][valid]
    scale = stride * stride
    count = np.bincount(ids, minlength=n).astype(np.float64)
    near = np.bincount(ids[np.hypot(X, Z) <= cfg.reach - 0.05], minlength=n) * scale
    sums = [np.bincount(ids, weights=c, minlength=n) for c in (X, Z, Y)]
    out = []
    for k, kind in observation["instance_types"].items():
        if kind in STRUCTURE or kind in IGNORED_TYPES or k >= n or count[k] == 0:
            continue
        ax, az, y = sums[0][k] / count[k], sums[1][k] / count[k], sums[2][k] / count[k]
        wx, wz = rotate(ax, az, pose.heading)
        out.append((kind, int(near[k]), int(count[k] * scale), k,
                    pose.x_cell * map_cfg.cell + wx, pose.z_cell * map_cfg.cell + wz, y))
    return out


def nearest_entry(objects, kind, x, z, y):
    """The entry of `kind` nearest (x, z, y) in 3-D (stacked drawers stay apart), or None."""
    return min((o for o in objects if o.kind == kind), default=None,
               key=lambda o: math.dist((o.x, o.z, o.y), (x, z, y)))


def new_entry(objects, kind, x, z, y):
    """A fresh object-memory entry of `kind` at (x, z, y), its key one above every key in `objects`."""
    return ObjectEntry(kind, x, z, y, key=1 + max((o.key for o in objects), default=0))


def remember_objects(objects, stats, cfg):
    """The object memory after one frame: each sighting joins the entry of its type within
    cfg.merge_distance (running mean) or starts a new one."""
    objects = [copy.copy(o) for o in objects]
    for kind, _, count, _, x, z, y in stats:
        if count < (cfg.receptacle_pixels if kind in BIG_TYPES else cfg.min_pixels):
            continue   # a fridge or a bed is never a speck: one is the segmentation's mistake
        best = nearest_entry(objects, kind, x, z, y)
        if best is not None and math.dist((best.x, best.z, best.y), (x, z, y)) < cfg.merge_distance:
            w = 1.0 / (best.seen + 1)
            best.x, best.z, best.y = best.x + w * (x - best.x), best.z + w * (z - best.z), best.y + w * (y - best.y)
            best.seen += 1
        else:
            objects.append(new_entry(objects, kind, x, z, y))
    return objects


def forget_nearest(objects, kind, x, z, y):
    """The object memory without the entry of `kind` nearest (x, z, y) (one the mask protocol found
    nothing at)."""
    gone = nearest_entry(objects, kind, x, z, y)
    return [o for o in objects if o is not gone]


def mark_placed(objects, stats, kind, x, z, y, changed=False):
    """The object memory with the entry of `kind` the agent just put down into the receptacle seen at
    (x, z, y) marked `placed` (a pick-two task must not pick it up again): the sighting of that type within
    reach nearest the receptacle, or, when the frame shows none (hidden in a bin), a new entry there.
    `changed`: (x, z, y) is the centre of the pixels the put changed, where the thing now is: the
    entry within 0.4 m of it is the thing, else a new one (the one beside it is the next to fetch)."""
    if changed:
        best = nearest_entry(objects, kind, x, z, y)
        there = best is not None and math.dist((best.x, best.z, best.y), (x, z, y)) < 0.4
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


def free_cells(nav, amap, pose, around=3, optimistic=False, escape=0):
    """The planner's cells in the start frame: (x_cell, z_cell) of every navigable cell, the cells
    stood on, and the unseen cells within `around` cells of the agent (the floor below the camera's
    view), minus registered collisions; `optimistic`: every unseen cell too (a plan through what has
    not been seen yet, taken when the seen cells hold none; a wrong guess costs a collision, which is
    registered and planned around); `escape`: the mapped obstacles within this many cells of the agent
    too (a counter's overhang seen from above can box in the cell the agent stands on)."""
    o = nav.shape[0] // 2
    r, c = o - pose.z_cell, o + pose.x_cell

    def square(k):
        box = np.zeros(nav.shape, bool)
        box[max(r - k, 0):r + k + 1, max(c - k, 0):c + k + 1] = True
        return box
    unseen = nav == UNKNOWN
    free = (nav == NAVIGABLE) | amap.visited | (unseen & (square(around) | optimistic))
    if escape:
        free |= (nav == OBSTACLE) & square(escape)
    free &= ~amap.collision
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


class MoViLan:
    """The agent. `start(task_desc, high_descs)` parses the instruction and returns the first memory;
    `act(observation, memory) -> (action, memory)`, the action a navigation name, 'Stop', or
    (interaction name, (H, W) bool mask). The observation holds what DESIGN.md allows ('rgb', 'depth',
    'lastActionSuccess', 'errorMessage'); the +GTSeg ablation adds 'instances' / 'instance_types', the
    +PerfectMap one 'true_map' (the true egocentric window, heading up)."""

    def __init__(self, cfg=None, map_cfg=None, language=None, gcn=None, segmenter=None, graph=None, grounding=None):
        self.cfg = cfg or AgentConfig()
        self.map_cfg = map_cfg or MappingConfig()
        self.language, self.gcn, self.segmenter, self.graph = language, gcn, segmenter, graph
        self.grounding = grounding   # a GroundingModel (load_grounding): picks one of several same-type instances

    # -- the instruction -------------------------------------------------------------------------
    def start(self, task_desc="", high_descs=(), behaviours=None):
        """The first memory. `behaviours` (a list of planner.Behaviour) skips the language module (tests,
        sub-goal replays with a given parse); otherwise the rule tree reads the sentences."""
        if behaviours is None:
            behaviours = self.read(task_desc, high_descs)
        m = self.map_cfg.map_size
        pose = Pose(0, 0, 0.0, self.cfg.start_horizon)
        return Memory(pose=pose, amap=new_map(self.map_cfg), nav=np.zeros((m, m), np.int8),
                      behaviours=agree_on_objects(behaviours))

    def read(self, task_desc, high_descs):
        """Sentences -> behaviours (planner.behaviours_for_annotation: BERT parse, then the rule tree)."""
        import planner
        if self.language is None:
            raise ValueError("the agent has no language module: pass language=(model, tokenizer) "
                             "(python train.py lang writes checkpoints/lang.pt)")
        model, tokenizer = self.language
        per_sentence = planner.behaviours_for_annotation(model, tokenizer, task_desc, list(high_descs), self.graph)
        return [b for sentence in per_sentence for b in sentence]

    # -- one step -------------------------------------------------------------------------------
    def witness(self, observation, memory, action, held=""):
        """Take an action someone else chose (the expert prefix of a sub-goal evaluation) as the agent's
        own: dead reckoning, the map and the object memory follow it; `held`: the type now in hand."""
        memory = replace(memory, last=(action,) if action in NAVIGATION else ())
        mem, _, _ = self._perceive(observation, memory)
        mem.held = held
        mem.last = (action,) if action in NAVIGATION else ()
        return mem

    def follow(self, memory, behaviours):
        """The memory with new behaviours to run (what it knows of the room kept)."""
        return replace(memory, behaviours=list(behaviours), ops=[], index=-1, op=0, path=[], tried=set(),
                       searched=set(), turns=0, behaviour_start=memory.steps, surveyed=True)

    def _perceive(self, observation, memory):
        """Dead reckoning, the persistent map and the object memory after one observation."""
        cfg = self.cfg
        mem = replace(memory, objects=memory.objects, opened=list(memory.opened), panoramas=list(memory.panoramas),
                      level_panoramas=list(memory.level_panoramas),
                      path=list(memory.path), tried=set(memory.tried), searched=set(memory.searched),
                      log=list(memory.log), failed_behaviours=list(memory.failed_behaviours))
        success = bool(observation["lastActionSuccess"])
        if mem.last and mem.last[0] == "MoveAhead" and not success:
            mem.amap = register_collision(mem.amap, mem.pose)
            mem.path = []
        mem.pose = dead_reckon(mem.pose, mem.last, success, cfg)
        if mem.last and mem.last[0] in INTERACTIONS:
            mem = self._after_interaction(mem, success, observation.get("errorMessage", ""))
        if mem.last and mem.last[0] == "PutObject" and success and mem.frame is not None:
            mem = self._remember_put(mem, changed_pixels(mem.frame, observation["rgb"], observation["depth"]),
                                     observation["depth"])
        mem.frame = observation["rgb"]
        view = dict(observation)
        if "instances" not in view:
            if self.segmenter is None:
                raise ValueError("the agent has no segmentation: pass segmenter= or observations with "
                                 "'instances' / 'instance_types' (the +GTSeg ablation)")
            view["instances"], view["instance_types"] = self.segmenter(observation["rgb"], observation["depth"])
        mem.amap = update_map(mem.amap, view, mem.pose, self.map_cfg)
        mem.nav = self._refresh_nav(mem, view)
        stats = instance_stats(view, mem.pose, cfg, self.map_cfg)
        mem.objects = remember_objects(mem.objects, stats, cfg)
        if mem.placing:
            mem.objects, mem.placing = mark_placed(mem.objects, stats, *mem.placing), ()
        return mem, view, stats

    def act(self, observation, memory):
        cfg = self.cfg
        mem, view, stats = self._perceive(observation, memory)
        mem.steps += 1
        action = None
        for _ in range(400):   # operations that finish without acting hand over to the next one
            if mem.index < 0 or mem.op >= len(mem.ops) or mem.steps - mem.behaviour_start > cfg.behaviour_steps:
                if mem.index >= 0 and mem.op < len(mem.ops):
                    mem = self._give_up(mem, "behaviour step limit")
                mem = self._next_behaviour(mem)
                if mem.index >= len(mem.behaviours):
                    action = "Stop"
                    break
                continue
            action, mem = self._run_op(mem, view, stats)
            if action is not None:
                break
        if action is None:
            action = "Stop"
        mem.last = (action,) if isinstance(action, str) else (action[0],) + tuple(action[2:])
        if not isinstance(action, str):
            action = action[:2]
        return action, mem

    # -- maps -----------------------------------------------------------------------------------
    def _refresh_nav(self, mem, view):
        nav = projection_nav(mem.amap, self.cfg)
        if "true_map" in view:   # +PerfectMap: the true egocentric window where the GCN would be called
            return paste_window(np.where(mem.nav != UNKNOWN, mem.nav, nav), np.asarray(view["true_map"]), mem.pose)
        if self.gcn is not None:
            p, collision, visited = map_window(mem.amap, mem.pose, "none", self.map_cfg)
            labels, _ = refine_map(self.gcn, p, collision, visited)
            return paste_window(nav, labels, mem.pose)
        return nav

    # -- behaviours -----------------------------------------------------------------------------
    def _next_behaviour(self, mem):
        mem.index += 1
        mem.op, mem.path, mem.tried, mem.searched, mem.retries, mem.walked, mem.wide = 0, [], set(), set(), 0, 0, False
        mem.behaviour_start = mem.op_start = mem.steps
        mem.ops = behaviour_ops(mem.behaviours[mem.index]) if mem.index < len(mem.behaviours) else []
        if mem.index < len(mem.behaviours) and mem.behaviours[mem.index].subgoal == "Navigate" and any(
                interaction_target(x) or x.subgoal == "GotoLocation" for x in mem.behaviours[mem.index + 1:]):
            mem.ops = []   # a target follows: targeted navigation to it replaces the step-by-step route
        if mem.index < len(mem.behaviours):
            b = mem.behaviours[mem.index]
            if not mem.ops and b.subgoal != "Navigate":
                mem.failed_behaviours.append((mem.index, b.note or "nothing doable in the sentence"))
            mem.log.append((mem.steps, mem.index, f"behaviour {b.subgoal} {b.objects} ({b.branch}): {b.sentence!r}"))
            if b.subgoal == "GotoLocation":
                mem.hint = tuple(b.objects[0]) if b.objects else ()
            if b.subgoal == "GotoLocation":   # targeted navigation: walk to what the next behaviour handles
                nxt = next((x for x in mem.behaviours[mem.index + 1:] if x.subgoal != "GotoLocation"), None)
                target = interaction_target(nxt) if nxt is not None else ()
                if target and not set(target) & {mem.held}:
                    mem.ops = [("goto", tuple(target) + tuple(mem.ops[0][1]))]
        return mem

    def _give_up(self, mem, reason):
        mem.failed_behaviours.append((mem.index, reason))
        mem.log.append((mem.steps, mem.index, f"gave up: {reason}"))
        mem.op = len(mem.ops)
        return mem

    def _advance(self, mem):
        mem.op += 1
        mem.path, mem.tried, mem.retries, mem.walked, mem.wide = [], set(), 0, 0, False
        mem.op_start = mem.steps
        return mem

    def _likely(self, mem, types):
        """The ranked types of a behaviour's argument (a pickup's object, a put's receptacle) the agent looks
        for first: those its name most likely means (Behaviour.close), until the search for them fails
        (`mem.wide`) or takes cfg.narrow_steps; a lower-ranked type in view ("toilet paper" for "the box of
        tissues", the toilet for "the toilet paper holder") is no reason to stop looking."""
        b = mem.behaviours[mem.index]
        close = getattr(b, "close", ())
        arg = next((i for i, ranked in enumerate(b.objects) if tuple(ranked) == tuple(types)), None)
        if mem.wide or arg is None or arg >= len(close) or mem.steps - mem.behaviour_start >= self.cfg.narrow_steps:
            return types
        return tuple(types[:close[arg]])

    @staticmethod
    def _set_aside(mem, there, kind, x, z, y, radius=0.3):
        """Whether a sighting or entry of `kind` at (x, z, y) is not to be acted on: it lies in one of the
        receptacles `there` (_destination), or THOR has refused an action on a `kind` the segmentation saw
        within `radius` metres of it (mem.ruled_out)."""
        return (any(math.hypot(x - dx, z - dz) < DESTINATION_RADIUS for dx, dz in there)
                or any(w[0] == kind and math.dist(w[1:], (x, z, y)) < radius for w in mem.ruled_out))

    @staticmethod
    def _widen(mem, likely, ranked):
        """Let the operation take the lower-ranked of its `ranked` types (its search for the `likely` ones
        failed); None, mem for the act loop to run it again."""
        mem.wide = True
        mem.log.append((mem.steps, mem.index, f"no {likely} found: trying {ranked}"))
        return None, mem

    def _destination(self, mem, name):
        """(x, z) of the remembered receptacles the pickup's object is to be put into by the next put
        (its best-ranked known type): an object already lying there is not the one to fetch (a pick-two
        task's first object, or one that was there from the start), until the search fails (`mem.wide`).
        A heat, cool or clean before that put changes the object: a pot on the stove that goes back there
        cooled is the one to fetch."""
        if name != "PickupObject" or mem.wide:
            return []
        later = next((b for b in mem.behaviours[mem.index + 1:]
                      if b.subgoal in ("PutObject", "PickupObject") + STATE_CHANGES), None)
        if later is None or later.subgoal != "PutObject" or len(later.objects) < 2:
            return []
        kinds = known_rank(tuple(later.objects[1]), mem.objects, placed=True)[:1]
        return [(o.x, o.z) for o in mem.objects if o.kind in kinds and o.kind not in SURFACES]

    def _run_op(self, mem, view, stats):
        op = mem.ops[mem.op]
        if mem.turns:   # a panorama under way (Sec. 3.1: four views)
            mem.turns -= 1
            if mem.turns == 0:
                done = mem.level_panoramas if mem.pose.horizon <= 0 else mem.panoramas
                done.append(self._xz(mem.pose))
                mem.path = []
            return "RotateRight", mem
        if not mem.surveyed:   # where the episode starts: both panoramas, the room's first map
            action = self._survey(mem)
            if action is not None:
                return action, mem
            mem.surveyed = True
        kind = op[0]
        if len(op) > 3 and op[3] == "search" and mem.steps - mem.op_start > self.cfg.search_steps:
            mem.log.append((mem.steps, mem.index, f"the {op[2][0]} to open takes too long to reach: going on"))
            return None, self._advance(mem)
        if kind == "look":   # hard / arbitrary navigation: the sentence's own actions, in order
            actions = [a for a in op[1] if a in NAVIGATION]
            if mem.walked >= len(actions):
                return None, self._advance(mem)
            mem.walked += 1
            return actions[mem.walked - 1], mem
        types = op[2] if kind == "act" else op[1]
        if kind == "act" and op[1] == "SliceObject" and mem.held not in KNIVES:
            mem.ops = mem.ops[:mem.op] + [("act", "PickupObject", KNIVES)] + mem.ops[mem.op:]
            mem.log.append((mem.steps, mem.index, "slicing needs a knife in hand: picking one up first"))
            return None, mem
        if kind == "act" and op[1] == "PickupObject":
            if mem.held and (mem.held in types or mem.held.removesuffix("Sliced") in types):
                # "... and take it out again" after a heat: already in hand (a piece counts as its whole's type)
                return None, self._advance(mem)
            if mem.held:   # a hand holds one thing: what it holds (the knife after a slice) goes down first
                mem.ops = mem.ops[:mem.op] + [("put", SURFACES)] + mem.ops[mem.op:]
                mem.log.append((mem.steps, mem.index, f"putting the {mem.held} down to free the hand"))
                return None, mem
            types = self._likely(mem, types)
            cut = next((p for p in reversed(mem.slice_points) if p[0] in types), None)
            if cut is not None and len(op) < 4:   # the pieces of what it cut lie where it cut: only there
                op = op[:3] + ("pieces", (cut[1], cut[2], PIECE_RADIUS, cut[3]))
                mem.ops = mem.ops[:mem.op] + [op] + mem.ops[mem.op + 1:]
            types = tuple(t + "Sliced" for t in types if t in mem.sliced) + tuple(types)
        if kind == "act" and op[1] == "OpenObject" and len(op) < 4 and any(
                o[0] in types and o[0] in SINGLE_APPLIANCES for o in mem.opened):
            return None, self._advance(mem)   # "open the fridge" once more: it stands open already
        if kind == "act" and op[1] == "CloseObject" and len(op) < 4:   # "close the door": what was opened last
            if not mem.opened:
                return None, self._advance(mem)
            opened = tuple(t for t in types if any(o[0] == t for o in mem.opened))
            if opened and opened != tuple(types):   # "close it": of the ranked types, one the agent opened
                mem.ops = mem.ops[:mem.op] + [op[:2] + (opened,) + op[3:]] + mem.ops[mem.op + 1:]
                return None, mem
            if not opened:
                last = mem.opened[-1]
                op = ("act", "CloseObject", (last[0],), "last opened", (last[1], last[2], open_radius(last[0])))
                mem.ops = mem.ops[:mem.op] + [op] + mem.ops[mem.op + 1:]
                types = op[2]
        if kind == "goto":
            if self._in_reach(stats, types, mem, "goto") is not None:
                return None, self._advance(mem)
            return self._approach(mem, types, stats)
        name = "PutObject" if kind == "put" else op[1]
        if kind == "put" and not mem.held:
            return None, self._give_up(mem, "nothing held to put")
        if kind == "put":   # a receptacle of the ranked ones: the likely ones first, as a pickup's object
            types = self._likely(mem, types)
        at = op[4] if len(op) > 4 else None
        stowed = name == "PickupObject" and len(op) > 3 and op[3] == "stowed"
        if stowed and any(t.endswith("Sliced") for t in types):   # a piece: what changed when it went in, first
            hit = self._where_put(mem, types, op[4])              # (a whole potato may lie in there too)
            if hit is not None:
                return hit, mem
        hit = self._in_reach(stats, types, mem, name, at, view)
        if hit is None and stowed:
            hit = self._where_put(mem, types, op[4])
            if hit is not None:
                return hit, mem
        if hit is None:
            return self._approach(mem, types, stats, at)
        kind_seen, k, x, z, y = hit
        mask = view["instances"] == k
        if kind == "put" and kind_seen in OPENABLE and not self._is_open(mem, kind_seen, (x, z, y)):
            name = "OpenObject"
        if name in ("OpenObject", "CloseObject") and kind_seen in CLOSED_CONTAINERS:
            mask = face_mask(mask, np.asarray(view["depth"]))
        return (name, mask, kind_seen, x, z, y), mem

    def _after_interaction(self, mem, success, message):
        name, kind, x, z, y = mem.last
        op = mem.ops[mem.op] if 0 <= mem.op < len(mem.ops) else None
        if success:
            if name == "PickupObject":
                mem.held = kind
                near = [o for o in mem.objects if o.kind == kind]
                if near:
                    gone = min(near, key=lambda o: math.hypot(o.x - x, o.z - z))
                    mem.objects = [o for o in mem.objects if o is not gone]
            elif name == "PutObject":
                behaviour = mem.behaviours[mem.index]
                if behaviour.subgoal in STATE_CHANGES:
                    mem.ops = [o[:3] + ("stowed", (x, z, 1.2)) if o[:2] == ("act", "PickupObject") else
                               o[:3] + ("by the basin", (x, z, 0.8)) if o[2:3] == (("Faucet",),) else o
                               for o in mem.ops]   # the faucet of that basin runs water into it, not another
                if behaviour.subgoal == "PutObject" and mem.held:
                    mem.placing = (mem.held, x, z, y)   # marked where the next frame shows it (mark_placed)
                mem.held = ""
            elif name == "SliceObject":
                mem.sliced = mem.sliced + (kind,)
                mem.slice_points = mem.slice_points + ((kind, x, z, y),)
            elif name == "OpenObject":
                mem.opened.append((kind, x, z, y))
            elif name == "CloseObject":   # a kitchen has one fridge and one microwave: closed is closed
                mem.opened = [o for o in mem.opened if not same_opened(o, kind, (x, z, y))
                              and not (o[0] == kind and kind in SINGLE_APPLIANCES)]
            if op is not None and (name == "PutObject" if op[0] == "put" else op[0] == "act" and name == op[1]):
                mem = self._advance(mem)
                if name == "PutObject" and (kind in ("Microwave", "Fridge") or
                                            kind in OPENABLE and self._is_open(mem, kind, (x, z, y))):
                    mem.ops = mem.ops[:mem.op] + [("act", "CloseObject", (kind,))] + mem.ops[mem.op:]
            return mem
        mem.log.append((mem.steps, mem.index, f"{name} on {kind} failed: {message}"))
        if name == "OpenObject" and ("already open" in message or "not openable" in message):
            mem.opened.append((kind, x, z, y))
            if op is not None and op[0] == "act" and op[1] == "OpenObject":
                return self._advance(mem)
            return mem
        if name == "CloseObject" and "already closed" in message:
            return self._advance(mem)
        if name == "PutObject" and "is closed" in message:   # taken for one opened beside it: open it now
            mem.opened = [o for o in mem.opened if not same_opened(o, kind, (x, z, y))]
            mem.ops = mem.ops[:mem.op] + [("act", "OpenObject", (kind,), "closed", (x, z))] + mem.ops[mem.op:]
            return mem
        if name in ("ToggleObjectOn", "ToggleObjectOff") and "already" in message:
            return self._advance(mem)
        if name == "PickupObject" and "canpickup" in message.lower() and kind in (self.graph or {}).get("lies_on", {}):
            # the knowledge graph has seen this type picked up: the mask hit something else (the U-Net's "Pot" on a
            # microwave's door). That sighting is ruled out and forgotten; the type stays, retried below.
            mem.ruled_out = mem.ruled_out + [(kind, x, z, y)]
            mem.objects = forget_nearest(mem.objects, kind, x, z, y)
            mem.path = []
        elif op is not None and op[0] in ("act", "put") and wrong_kind(message):
            mem.ruled_out = mem.ruled_out + [(kind, x, z, y)]
            mem.objects = forget_nearest(mem.objects, kind, x, z, y)
            at = 2 if op[0] == "act" else 1   # the wrong one of the ranked types: go on with the others
            rest = tuple(t for t in op[at] if t != kind)
            if rest:
                mem.ops = mem.ops[:mem.op] + [op[:at] + (rest,) + op[at + 1:]] + mem.ops[mem.op + 1:]
                mem.path, mem.tried = [], set()
                return mem
            if op[0] == "act" and name == "PickupObject":   # nothing else to try (a wrong mask retries below)
                return self._give_up(mem, f"{name}: no ranked type takes it ({message})")
        mem.retries += 1
        mem.tried.add(("here", self._xz(mem.pose), mem.pose.heading))
        if "bad interact mask" in message.lower():   # nothing there: a false sighting of the segmentation
            mem.objects = forget_nearest(mem.objects, kind, x, z, y)
        if mem.retries > 3:
            return self._give_up(mem, f"{name} failed {mem.retries} times: {message}")
        return mem

    # -- perception helpers ---------------------------------------------------------------------
    def _xz(self, pose):
        return (round(pose.x_cell * self.map_cfg.cell, 2), round(pose.z_cell * self.map_cfg.cell, 2))

    def _ahead_xz(self, pose):
        t = math.radians(pose.heading)
        x, z = self._xz(pose)
        return x + math.sin(t) * 0.75, z + math.cos(t) * 0.75

    def _is_open(self, mem, kind, at):
        return any(same_opened(o, kind, at) for o in mem.opened)

    def _in_reach(self, stats, types, mem, name="", at=None, view=None):
        """(type, instance id, x, z, y) of the best instance of the first type (in rank order) in view within
        reach: most pixels within reach; for a pickup not one the agent placed itself, for an open not
        one it opened, for a close the one it opened; `at` (x, z): only the instance there."""
        here = ("here", self._xz(mem.pose), mem.pose.heading)
        if here in mem.tried:
            return None
        placed = [(o.kind, o.x, o.z) for o in mem.objects if o.placed]
        there = self._destination(mem, name)
        need = self.cfg.receptacle_pixels if name in ("PutObject", "OpenObject", "CloseObject") else self.cfg.min_pixels
        for kind in known_rank(types, mem.objects, placed=name != "PickupObject"):
            best, fits = None, []
            for kind_seen, near, count, k, x, z, y in stats:
                if kind_seen != kind or near < need:
                    continue
                if self._set_aside(mem, there, kind, x, z, y):
                    continue
                if at is not None and place_distance(at, x, z, y) > (at[2] if len(at) > 2 else 0.6):
                    continue
                if name == "PickupObject" and any(p[0] == kind and math.hypot(p[1] - x, p[2] - z) < 0.3 for p in placed):
                    continue
                was_opened = self._is_open(mem, kind, (x, z, y))
                if name == "OpenObject" and was_opened:
                    continue
                if name == "PutObject" and any(p[0] == kind for p in placed) and not any(
                        p[0] == kind and math.hypot(p[1] - x, p[2] - z) < 0.3 for p in placed):
                    continue   # into the bowl it set down itself, not another one
                score = near + (10 ** 6 if name == "CloseObject" and was_opened else 0)
                fits.append((score, k, x, z, y))
                if best is None or score > best[0]:
                    best = (score, k, x, z, y)
            if len(fits) > 1 and name == "PickupObject" and view is not None:
                best = self._grounded(mem, view, kind, fits) or best
            if best is not None:
                return (kind,) + best[1:]
        if name == "PickupObject" and at is not None:
            return self._piece(mem, stats, types, at)
        return None

    def _piece(self, mem, stats, types, at):
        """(type, instance id, x, z, y) of a piece of what the agent sliced, lying where it cut, whatever class
        the learned segmentation gives it: a sliced potato's pieces are a few pixels each and come out as
        "Shelf" or "Bowl". The instance nearest the place, small, not a knife (the one that cut often lies
        beside them), not a door; None when the operation has no such place or nothing there. Where it put a
        piece into a fridge or a microwave (the centre of the pixels that put changed), only within
        STOWED_RADIUS: the next small thing in there is as often a lettuce or a loaf."""
        op = mem.ops[mem.op]
        cut = [t for t in types if t in mem.sliced]
        if not cut or len(op) < 5 or op[3] not in ("pieces", "stowed") or len(at) < 4:
            return None   # (a place with a height: where it cut, or the centre of what its put changed)
        radius = at[2] if op[3] == "pieces" else STOWED_RADIUS
        near = [(place_distance(at, x, z, y), k, x, z, y) for kind, inside, count, k, x, z, y in stats
                if inside >= self.cfg.min_pixels and count <= PIECE_PIXELS and kind not in KNIVES
                and kind not in OPENABLE and kind not in STRUCTURE and place_distance(at, x, z, y) <= radius
                and not any(math.dist(w[1:], (x, z, y)) < 0.15 for w in mem.ruled_out)]   # THOR said: not a piece
        if not near:
            return None
        _, k, x, z, y = min(near)
        mem.log.append((mem.steps, mem.index, f"taking the instance where the {cut[0]} was cut for a piece"))
        return (cut[0] + "Sliced", k, x, z, y)

    def _remember_put(self, mem, mask, depth):
        """After a put: the pixels it changed, and their centre; a later pickup of the thing (after a heat
        or a cool: its operation is tagged "stowed") looks for it there, not anywhere near the receptacle."""
        mem.put_mask = ()
        if mask.sum() < PUT_PIXELS:
            return mem
        X, Z, Y = agent_points(check_depth(depth), mem.pose.horizon, self.map_cfg)
        if math.hypot(float(X[mask].mean()), float(Z[mask].mean())) < self.cfg.reach - 0.05:
            mem.put_mask = (mask, mem.pose)   # within reach: that mask can take it out again from here
        wx, wz = rotate(float(X[mask].mean()), float(Z[mask].mean()), mem.pose.heading)
        x, z = mem.pose.x_cell * self.map_cfg.cell + wx, mem.pose.z_cell * self.map_cfg.cell + wz
        mem.ops = [o[:4] + ((x, z, PIECE_RADIUS, float(Y[mask].mean())),) if o[3:4] == ("stowed",) else o
                   for o in mem.ops]
        if mem.placing:   # the thing is marked placed where it changed the frame, not near the receptacle
            mem.placing = (mem.placing[0], x, z, float(Y[mask].mean()), True)
        return mem

    def _where_put(self, mem, types, at):
        """The pickup of what the agent put into a fridge or a microwave to cool or heat it, when the
        segmentation names nothing of its types in there: the pixels that changed when it put the thing
        down, if it still stands where it did (an interaction by ALFRED's mask protocol, the mask its own
        observation); None otherwise. Used once."""
        if not mem.put_mask or mem.put_mask[1] != mem.pose:
            return None
        mask, mem.put_mask = mem.put_mask[0], ()
        kind = next((t + "Sliced" for t in types if t in mem.sliced), types[0])
        mem.log.append((mem.steps, mem.index, f"taking what changed where it put the {kind}"))
        return ("PickupObject", mask, kind, at[0], at[1], 1.0)

    def _grounded(self, mem, view, kind, fits):
        """Of 2+ instances of `kind` within reach, the one the sentence's words refer to (LingUNet, Sec. 5:
        "the mug to the left of the coffee machine"), or None when the agent has no grounding model or the
        sentence says nothing that tells them apart (no relation or landmark words)."""
        b = mem.behaviours[mem.index]
        words = getattr(b, "words", {}) or {}
        if self.grounding is None or not any(words.get(s) for s in ("target_rel", "refinement_obj", "target_attri")):
            return None
        labelled = [(w, s) for s in models.GROUNDING_SLOTS for w in words.get(s, [])]
        ids = {f[1] for f in fits}
        instances = np.asarray(view["instances"])
        names = self.grounding.lingunet.cfg.classes   # the U-Net's classes, checked equal at load
        classes = instance_classes(instances, view["instance_types"], names) if names else None
        chosen = ground(self.grounding, np.asarray(view["rgb"]), labelled, np.where(np.isin(instances, list(ids)),
                        instances, 0), {k: kind for k in ids}, [kind], classes=classes)
        mem.log.append((mem.steps, mem.index, f"grounding: {len(fits)} {kind}s in reach, the words pick {chosen}"))
        return next((f for f in fits if f[1] == chosen), None)

    # -- navigation -----------------------------------------------------------------------------
    def _approach(self, mem, types, stats, at=None):
        """One action towards a pose from which an instance of `types` is in view within reach: follow
        the current path, or plan one with A* to the goals around the remembered instances (4 sides of
        each, nearest first), or search (panorama, unexplored places, closed containers)."""
        import planner
        cells = free_cells(mem.nav, mem.amap, mem.pose)
        state = ((mem.pose.x_cell, mem.pose.z_cell), int(mem.pose.heading) % 360)
        if mem.path:
            action = mem.path.pop(0)
            if action == "MoveAhead":   # the cell ahead still free on the map the path was planned on
                di, dk = planner.HEADING_STEP[state[1]]
                pool = free_cells(mem.nav, mem.amap, mem.pose, **PLAN_TIERS[mem.path_tier]) if mem.path_tier else cells
                if (state[0][0] + di, state[0][1] + dk) not in pool:
                    mem.path = []
                    return self._approach(mem, types, stats, at)
            return action, mem
        pick = mem.ops[mem.op][0] == "act" and mem.ops[mem.op][1] == "PickupObject"
        types = known_rank(types, mem.objects, placed=not pick)   # as _in_reach
        there = self._destination(mem, "PickupObject" if pick else "")
        entries = [o for o in mem.objects if o.kind in types and not (pick and o.placed)
                   and (at is None or place_distance(at, o.x, o.z, o.y) < (at[2] if len(at) > 2 else 0.6))
                   and not self._set_aside(mem, there, o.kind, o.x, o.z, o.y)]
        entries.sort(key=lambda o: types.index(o.kind))
        op = mem.ops[mem.op]
        if op[0] == "put" and any(o.placed for o in entries):   # into the bowl it set down itself
            entries = [o for o in entries if o.placed]
        if not entries and len(op) > 4 and op[3] in ("stowed", "pieces"):   # not seen there yet: go to where
            entries = [ObjectEntry(types[0], op[4][0], op[4][1], op[4][3] if len(op[4]) > 3 else 0.9, key=-1)]
        goals = self._goal_poses(mem, entries, cells)
        if state in goals:   # at a goal: turn the camera towards the object, then look
            o = goals[state]
            dist = math.hypot(o.x - state[0][0] * self.map_cfg.cell, o.z - state[0][1] * self.map_cfg.cell)
            want = math.degrees(math.atan2(self.map_cfg.camera_height - o.y, max(dist, 0.1)))
            want = min(max(round(want / self.cfg.look_step) * self.cfg.look_step, self.cfg.horizons[0]), 45.0)
            if want > mem.pose.horizon:
                return "LookDown", mem
            if want < mem.pose.horizon:
                return "LookUp", mem
            mem.tried.add((state, o.key))
            return self._approach(mem, types, stats, at)
        path, mem.path_tier = (planner.astar(cells, state, set(goals)) if goals else None), 0
        for tier in (1, 2):
            if path or not entries:   # no goal or no path over the seen floor: through the unseen cells,
                break                 # then, boxed in, past the obstacles next to it (Sec. 3.4: collisions remap)
            if tier == 2 and any((state[0][0] + di, state[0][1] + dk) in pool for di, dk in planner.HEADING_STEP.values()):
                break   # a free cell beside it: not boxed in
            pool = free_cells(mem.nav, mem.amap, mem.pose, **PLAN_TIERS[tier])
            goals = {**self._goal_poses(mem, entries, pool), **goals}
            path, mem.path_tier = (planner.astar(pool, state, set(goals)) if goals else None), tier
        if path:
            mem.path = path[1:]
            return path[0], mem
        for g in goals:
            mem.tried.add((g, goals[g].key))
        return self._search(mem, types, cells, state)

    def _goal_poses(self, mem, entries, cells):
        """Planning goal -> object entry: the untried goals of each entry (4 sides, _goals), best-ranked first."""
        goals = {}
        for o in entries:
            for g in self._goals(o, cells):
                if (g, o.key) not in mem.tried and g not in goals:
                    goals[g] = o
        return goals

    def _goals(self, o, cells):
        """Planning goals for an object entry: (cell, heading) with the cell free, cfg.stand_min to
        cfg.stand_max metres from the object and the heading the one of four that faces it."""
        r = self.map_cfg.cell
        reach = int(math.ceil(self.cfg.stand_max / r))
        ci, ck = round(o.x / r), round(o.z / r)
        out = []
        for i in range(ci - reach, ci + reach + 1):
            for k in range(ck - reach, ck + reach + 1):
                if (i, k) not in cells:
                    continue
                dx, dz = o.x - i * r, o.z - k * r
                d = math.hypot(dx, dz)
                if not self.cfg.stand_min <= d <= self.cfg.stand_max:
                    continue
                heading = int(round(math.degrees(math.atan2(dx, dz)) / 90.0)) % 4 * 90
                off = abs((math.degrees(math.atan2(dx, dz)) - heading + 180) % 360 - 180)
                if off <= self.cfg.max_off:
                    out.append(((i, k), heading))
        return out

    def _look_to(self, mem, horizon):
        """LookUp / LookDown towards `horizon` degrees, None when there."""
        if mem.pose.horizon < horizon:
            return "LookDown"
        if mem.pose.horizon > horizon:
            return "LookUp"
        return None

    def _survey(self, mem, types=()):
        """The next action of the panoramas where the agent stands (None when both are taken and the camera
        is back at the walking horizon): four views looking down (cfg.start_horizon), then four at
        horizon 0, since a view 30 degrees down never shows what stands above the camera."""
        here = self._xz(mem.pose)
        for done, horizon in ((mem.panoramas, self.cfg.start_horizon), (mem.level_panoramas, 0.0)):
            if all(math.hypot(here[0] - px, here[1] - pz) > 0.5 for px, pz in done):
                action = self._look_to(mem, horizon)
                if action is None:
                    mem.turns = 3
                    mem.log.append((mem.steps, mem.index, f"panorama at horizon {horizon:.0f}"
                                    + (f", searching for {types}" if types else "")))
                    action = "RotateRight"
                return action
        return self._look_to(mem, self.cfg.start_horizon)

    def _open_to_search(self, mem, types, containers, here):
        """Insert an operation that opens the nearest of `containers` (then the search goes on)."""
        o = min(containers, key=lambda o: math.hypot(o.x - here[0], o.z - here[1]))
        mem.searched.add((o.kind, round(o.x, 2), round(o.z, 2), round(o.y, 2)))
        mem.log.append((mem.steps, mem.index, f"searching for {types}: opening a {o.kind}"))
        mem.ops = mem.ops[:mem.op] + [("act", "OpenObject", (o.kind,), "search", (o.x, o.z))] + mem.ops[mem.op:]
        mem.op_start, mem.path = mem.steps, []
        return None, mem

    def _search(self, mem, types, cells, state):
        """Nothing to plan to: a panorama here, then the nearest unexplored free place, then the closed
        containers (opened in turn); nothing left: give the operation up."""
        import planner
        here = self._xz(mem.pose)
        op = mem.ops[mem.op]
        if len(op) > 3 and op[3] == "search":
            mem.log.append((mem.steps, mem.index, f"the {types[0]} to open is out of reach: going on"))
            return None, self._advance(mem)
        action = self._survey(mem, types)
        if action is not None:
            return action, mem
        containers = [o for o in mem.objects if o.kind in CLOSED_CONTAINERS
                      and not any(same_opened(w, o.kind, (o.x, o.z, o.y)) for w in mem.searched)
                      and not self._is_open(mem, o.kind, (o.x, o.z, o.y))]
        hinted = [o for o in containers if o.kind in mem.hint]
        if hinted and op[0] != "goto":   # the place the instruction named, opened first
            return self._open_to_search(mem, types, hinted, here)
        r = self.map_cfg.cell
        cost = planner.path_costs(cells, state)
        far = [(c, s) for s, c in cost.items() if ("explore", s[0]) not in mem.tried and all(
            math.hypot(s[0][0] * r - px, s[0][1] * r - pz) > self.cfg.explore_spacing for px, pz in mem.panoramas)]
        if far:
            _, goal = min(far)
            path = planner.astar(cells, state, {goal})
            mem.tried.add(("explore", goal[0]))
            if path:
                mem.path, mem.path_tier = path[1:], 0
                mem.log.append((mem.steps, mem.index, f"searching for {types}: exploring {goal[0]}"))
                return path[0], mem
        if not mem.wide and op[0] == "put" and self._likely(mem, op[1]) != tuple(op[1]):
            return self._widen(mem, types, op[1])   # no likely receptacle in the room: the others before opening doors
        if containers and op[0] != "goto":
            return self._open_to_search(mem, types, containers, here)
        if op[0] == "goto":
            mem.log.append((mem.steps, mem.index, f"no {types} found: going on"))
            return None, self._advance(mem)
        if not mem.wide and op[:2] == ("act", "PickupObject") and (
                self._likely(mem, op[2]) != tuple(op[2]) or self._destination(mem, "PickupObject")):
            return self._widen(mem, types, op[2])   # the likelier types are nowhere: the lower-ranked ones now count
        return None, self._give_up(mem, f"no {types} found")
