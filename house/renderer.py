"""The built-in house's renderer: a colour per object type and instance, THOR's segmentation
colours, a pinhole camera with THOR's conventions (yaw about +y, horizon positive looking down),
and a numpy z-buffer over axis-aligned box faces that gives depth, an entity index per pixel and
shaded RGB. sim.py builds the boxes of a room (SceneGeometry) and calls render() for every frame.

Nothing here knows about THOR's actions or objects' states: it draws boxes (and, for the varied look,
the cylinders and ellipsoids varied.py puts inside some of them).
"""
import math
import struct
import zlib
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

NEAR, FAR = 0.1, 20.0      # THOR's camera planes (actionReturn of Initialize)

# ---------------------------------------------------------------------------------------------
# Appearance: a colour per type, a small variation per instance, one shade per face direction.
TYPE_COLORS = {
    "Floor": (150, 111, 75), "Wall": (222, 214, 196), "Ceiling": (245, 245, 240),
    "CounterTop": (170, 170, 165), "Cabinet": (139, 94, 60), "Drawer": (150, 105, 70),
    "Fridge": (225, 228, 232), "Microwave": (60, 60, 65), "StoveBurner": (40, 40, 40),
    "Sink": (200, 205, 210), "SinkBasin": (190, 200, 210), "Bed": (235, 235, 245),
    "Sofa": (90, 110, 150), "ArmChair": (120, 80, 90), "Chair": (160, 120, 80),
    "DiningTable": (120, 85, 55), "CoffeeTable": (110, 80, 50), "SideTable": (130, 90, 60),
    "Desk": (125, 95, 65), "Dresser": (140, 100, 70), "Shelf": (170, 140, 100),
    "Window": (170, 210, 240), "Mirror": (200, 225, 235), "Toilet": (245, 245, 245),
    "Bathtub": (240, 240, 240), "BathtubBasin": (230, 235, 240), "Television": (25, 25, 30),
    "Apple": (200, 30, 35), "Tomato": (220, 50, 30), "Lettuce": (110, 190, 70),
    "Potato": (180, 150, 90), "Bread": (210, 160, 90), "Egg": (245, 240, 225),
    "Mug": (70, 130, 180), "Cup": (90, 160, 200), "Bowl": (230, 200, 120), "Plate": (240, 240, 235),
    "Pot": (80, 80, 85), "Pan": (50, 50, 55), "Knife": (200, 200, 210), "Book": (150, 40, 50),
    "Laptop": (45, 45, 50), "Pillow": (200, 180, 220), "HousePlant": (50, 140, 60),
    "DeskLamp": (240, 220, 150), "FloorLamp": (240, 220, 150), "AlarmClock": (210, 60, 60),
    "GarbageCan": (90, 100, 90), "Towel": (120, 170, 200), "Painting": (180, 120, 60),
}
FACE_SHADE = np.array([0.80, 0.70, 0.55, 1.00, 0.90, 0.62, 1.0], dtype=np.float32)  # -x +x -y +y -z +z, plane


def type_color(object_type):
    if object_type in TYPE_COLORS:
        return np.array(TYPE_COLORS[object_type], dtype=np.float32)
    h = zlib.crc32(object_type.encode())  # a stable colour for every other type
    return np.array([60 + h % 170, 60 + (h >> 8) % 170, 60 + (h >> 16) % 170], dtype=np.float32)


def instance_color(object_id, object_type):
    """Type colour with +-8% brightness per instance, so two mugs are not the same pixel value."""
    jitter = 0.92 + 0.16 * ((zlib.crc32(object_id.encode()) % 1000) / 1000.0)
    return np.clip(type_color(object_type) * jitter, 0, 255)


def segmentation_colors(names):
    """A stable, unique RGB per name (THOR's `colors` list), derived from a hash of the name."""
    colors, used = {}, set()
    for name in names:
        h = zlib.crc32(name.encode())
        while (h & 0xFFFFFF) in used or (h & 0xFFFFFF) == 0:
            h = zlib.crc32(struct.pack("<I", h))
        used.add(h & 0xFFFFFF)
        colors[name] = [(h >> 16) & 255, (h >> 8) & 255, h & 255]
    return colors


# ---------------------------------------------------------------------------------------------
# The renderer: a z-buffer over axis-aligned faces. Every box contributes the faces that look at
# the camera (or, for an open container, the inner faces); each face is intersected with the
# camera rays only inside its projected screen rectangle, so the cost is the covered pixels.

@dataclass
class Camera:
    width: int = 300
    height: int = 300
    fov: float = 60.0  # vertical field of view in degrees, as Unity's camera


@lru_cache(maxsize=8)
def camera_rays(width, height, fov):
    """Camera-space ray directions (H, W, 3) with z = 1, so ray length t equals depth along the axis."""
    f = (height / 2.0) / math.tan(math.radians(fov) / 2.0)
    u = (np.arange(width) + 0.5 - width / 2.0) / f
    v = -(np.arange(height) + 0.5 - height / 2.0) / f
    rays = np.stack(np.broadcast_arrays(u[None, :], v[:, None], np.ones((1, 1))), -1)
    return rays.astype(np.float64), f


@lru_cache(maxsize=64)
def visibility_depth(width, height, fov, rotation, horizon, distance):
    """Per pixel, the depth at which a hit lies `distance` metres from the agent's vertical axis.
    THOR gathers interactable objects in a capsule of radius visibilityDistance around the agent,
    so reach is measured horizontally: a mug on the floor 1.4 m away is within reach."""
    d, _ = world_rays(width, height, fov, rotation, horizon)
    with np.errstate(divide="ignore"):
        return (distance / np.hypot(d[0], d[2])).astype(np.float32)


def camera_axes(rotation, horizon):
    """World right, up and forward vectors of a camera turned by `rotation` (degrees about y,
    0 looks along +z, 90 along +x) and tilted down by `horizon` degrees."""
    yaw, pitch = math.radians(rotation), math.radians(horizon)
    forward_flat = np.array([math.sin(yaw), 0.0, math.cos(yaw)])
    right = np.array([math.cos(yaw), 0.0, -math.sin(yaw)])
    up0 = np.array([0.0, 1.0, 0.0])
    forward = forward_flat * math.cos(pitch) - up0 * math.sin(pitch)
    up = up0 * math.cos(pitch) + forward_flat * math.sin(pitch)
    return right, up, forward


@lru_cache(maxsize=64)
def world_rays(width, height, fov, rotation, horizon):
    """World ray directions (3, H, W) and their reciprocals for one camera orientation."""
    rays, _ = camera_rays(width, height, fov)
    right, up, forward = camera_axes(rotation, horizon)
    d = rays @ np.stack([right, up, forward])          # (H, W, 3)
    d = np.ascontiguousarray(d.transpose(2, 0, 1)).astype(np.float32)  # (3, H, W)
    with np.errstate(divide="ignore"):
        inv = (1.0 / d).astype(np.float32)
    return d, inv


def box_faces(lo, hi, hollow, ids):
    """The 6 faces of every box as arrays: axis (M,), side (M,) 0 = min face, plane value (M,),
    entity id (M,), bounds of the face in its two other axes (M, 2, 2), corners (M, 4, 3) in
    cyclic order, and whether the box is hollow (an open container shows its inner faces)."""
    n = len(lo)
    axis = np.repeat(np.arange(3), 2)[None, :].repeat(n, 0).ravel()         # (6N,)
    side = np.tile([0, 1], 3)[None, :].repeat(n, 0).ravel()
    box = np.arange(n).repeat(6)
    plane = np.where(side == 0, lo[box, axis], hi[box, axis])
    other = np.array([[1, 2], [0, 2], [0, 1]])[axis]                        # (6N, 2)
    bounds = np.stack([lo[box[:, None], other], hi[box[:, None], other]], -1)  # (6N, 2, 2) [axis][lo, hi]
    corners = np.empty((6 * n, 4, 3))
    rows = np.arange(6 * n)
    for j, (sb, sc) in enumerate(((0, 0), (0, 1), (1, 1), (1, 0))):
        corners[rows, j, axis] = plane
        corners[rows, j, other[:, 0]] = bounds[:, 0, sb]
        corners[rows, j, other[:, 1]] = bounds[:, 1, sc]
    return dict(axis=axis, side=side, plane=plane, id=ids[box], other=other, bounds=bounds,
                bounds32=float32_bounds(bounds), code=(2 * axis + side).astype(np.int8),
                corners=corners, hollow=hollow[box], box_lo=lo[box], box_hi=hi[box])


def float32_bounds(bounds):
    """(..., 2) float64 [lo, hi] as float32 [lo', hi'] such that, for any float32 x, lo <= x <= hi
    exactly when lo' <= x <= hi': lo' is the smallest float32 >= lo, hi' the largest <= hi. The
    renderer compares its float32 hit points in float32 and gets the float64 comparison's answer."""
    out = bounds.astype(np.float32)
    lo, hi = out[..., 0], out[..., 1]
    lo[:] = np.where(lo < bounds[..., 0], np.nextafter(lo, np.float32(np.inf)), lo)
    hi[:] = np.where(hi > bounds[..., 1], np.nextafter(hi, np.float32(-np.inf)), hi)
    return out


def face_rects(corners, eye, axes, width, height, focal):
    """Screen rectangles (F, 4) as row0, row1, col0, col1 covering each face's projection, after
    clipping the face against the near plane (a wall beside the agent covers only its side)."""
    right, up, forward = axes
    rel = corners - eye
    cam = np.stack([rel @ right, rel @ up, rel @ forward], -1)        # (F, 4, 3) camera space
    nxt = np.roll(cam, -1, axis=1)
    za, zb = cam[..., 2], nxt[..., 2]
    crosses = (za - NEAR) * (zb - NEAR) < 0
    s = np.where(crosses, (NEAR - za) / np.where(crosses, zb - za, 1.0), 0.0)
    cut = cam + s[..., None] * (nxt - cam)                             # edge points on the near plane
    points = np.concatenate([cam, cut], 1)                             # (F, 8, 3)
    valid = np.concatenate([za >= NEAR, crosses], 1)
    z = np.maximum(points[..., 2], NEAR)
    cols = width / 2.0 + focal * points[..., 0] / z
    rows = height / 2.0 - focal * points[..., 1] / z
    big = 1e9
    rects = np.stack([np.floor(np.where(valid, rows, big).min(1)) - 1, np.ceil(np.where(valid, rows, -big).max(1)) + 1,
                      np.floor(np.where(valid, cols, big).min(1)) - 1, np.ceil(np.where(valid, cols, -big).max(1)) + 1], 1)
    rects[:, :2] = np.clip(rects[:, :2], 0, height)
    rects[:, 2:] = np.clip(rects[:, 2:], 0, width)
    return rects.astype(np.int64)


def render(scene, eye, rotation, horizon, camera, window=None):
    """Ray-cast the scene's boxes, floor and ceiling. Returns depth (H, W) float32 metres along the
    camera axis, the index of the drawn entity per pixel (H, W) and the face code per pixel.
    `window` (row0, row1, col0, col1): render only that part of the frame, the same pixels as there.

    A pixel shows the face with the smallest (depth, number in `sel`), which is what a z-buffer
    drawing the faces in that order with a strict `<` keeps, so the faces can be drawn in any grouping
    with the same result to the bit: the large ones one by one on their screen rectangle, the many
    small ones in one batch (_draw_small), as a small face costs the overhead of its ~15 array
    operations rather than its pixels."""
    d, inv = world_rays(camera.width, camera.height, camera.fov, float(rotation), float(horizon))
    _, focal = camera_rays(camera.width, camera.height, camera.fov)
    top, bottom, left, right = window or (0, camera.height, 0, camera.width)
    d, inv = d[:, top:bottom, left:right], inv[:, top:bottom, left:right]
    h, w = bottom - top, right - left
    depth = np.full((h, w), FAR, dtype=np.float32)
    index = np.full((h, w), scene.ceiling_index, dtype=np.int32)
    # Floor and ceiling are planes: one division each over the whole screen.
    for plane_y, idx in ((scene.floor_y, scene.floor_index), (scene.ceiling_y, scene.ceiling_index)):
        t = np.float32(plane_y - eye[1]) * inv[1]
        hit = (t > NEAR) & (t < depth)
        np.copyto(depth, t, where=hit)
        np.copyto(index, idx, where=hit)
    f = scene.faces
    facing = np.where(f["side"] == 0, eye[f["axis"]] < f["plane"], eye[f["axis"]] > f["plane"])
    around = ((eye > f["box_lo"]) & (eye < f["box_hi"])).all(1)   # a box the camera stands in is not drawn
    sel = np.nonzero((facing != f["hollow"]) & ~around)[0]
    rects = face_rects(f["corners"][sel], eye, camera_axes(rotation, horizon), camera.width, camera.height, focal)
    rects = np.concatenate([np.clip(rects[:, :2] - top, 0, h), np.clip(rects[:, 2:] - left, 0, w)], 1)
    keep = (rects[:, 1] > rects[:, 0]) & (rects[:, 3] > rects[:, 2])
    sel, rects = sel[keep], rects[keep]
    eye32 = eye.astype(np.float32)
    t_plane = (f["plane"][sel] - eye[f["axis"][sel]]).astype(np.float32)  # = np.float32(plane - eye) per face
    drawn = np.full((h, w), -1, dtype=np.int32)  # number (in sel) of the face a pixel shows; -1: a plane
    large = (rects[:, 1] - rects[:, 0]) * (rects[:, 3] - rects[:, 2]) >= SMALL_FACE_PIXELS
    for n in np.nonzero(large)[0].tolist():  # in increasing n: the strict `<` keeps the first of equal depths
        k = sel[n]
        r0, r1, c0, c1 = rects[n].tolist()
        axis = int(f["axis"][k])
        b, c = f["other"][k]
        (b_lo, b_hi), (c_lo, c_hi) = f["bounds32"][k]
        t = t_plane[n] * inv[axis, r0:r1, c0:c1]
        pb = t * d[b, r0:r1, c0:c1]
        pb += eye32[b]
        pc = t * d[c, r0:r1, c0:c1]
        pc += eye32[c]
        zsub = depth[r0:r1, c0:c1]
        hit = (t > NEAR) & (t < zsub) & (pb >= b_lo) & (pb <= b_hi) & (pc >= c_lo) & (pc <= c_hi)
        np.copyto(zsub, t, where=hit)
        np.copyto(drawn[r0:r1, c0:c1], n, where=hit)
    small = np.nonzero(~large)[0]
    if len(small):
        _draw_small(f, sel[small], small, rects[small], t_plane[small], eye32, d, inv, depth, drawn)
    codes, ids = f["code"][sel], f["id"][sel]
    shapes = getattr(scene, "shapes", None)  # the varied look's curved shapes (varied.py); plain has none
    if shapes is not None and len(shapes["id"]):
        _draw_shapes(shapes, len(sel), eye, rotation, horizon, camera, (top, left), d, depth, drawn)
        codes = np.concatenate([codes, np.full(len(shapes["id"]), CURVED, np.int8)])
        ids = np.concatenate([ids, shapes["id"]])
    # Per-face tables with one more entry, which drawn == -1 (a plane) picks: its face code is 6.
    face = np.append(codes, np.int8(6))[drawn]
    index = np.where(drawn >= 0, np.append(ids, np.int32(0))[drawn], index)
    return depth, index, face


SMALL_FACE_PIXELS = 800  # faces covering fewer screen pixels than this are drawn in one batch (speed only)


def _draw_small(f, ks, ns, rects, t_plane, eye32, d, inv, depth, drawn):
    """Draw faces `ks` (numbers `ns` in the frame's face order) at once into `depth` and `drawn`:
    every pixel of their screen rectangles is one ray-plane test, as in render's loop, and a pixel
    keeps its smallest (depth, number). Both are packed in one int64 key, depth's float32 bits
    (monotonic for positive floats) above the number, so np.minimum.at finds each pixel's winner."""
    h, w = depth.shape
    hw = h * w
    rows = (rects[:, 1] - rects[:, 0]).astype(np.int32)
    cols = (rects[:, 3] - rects[:, 2]).astype(np.int32)
    seg = np.repeat(np.arange(len(ks), dtype=np.int32), rows)            # one segment per rectangle row
    first = np.cumsum(rows, dtype=np.int32) - rows
    seg_row = rects[seg, 0].astype(np.int32) + np.arange(len(seg), dtype=np.int32) - first[seg]
    seg_len = cols[seg]
    seg_pix = seg_row * w + rects[seg, 2].astype(np.int32) - (np.cumsum(seg_len, dtype=np.int32) - seg_len)
    run = np.arange(int(seg_len.sum()), dtype=np.int32)                 # (P,) pixel tests
    axis, other, bounds = f["axis"][ks], f["other"][ks], f["bounds32"][ks]
    spread = lambda per_face: np.repeat(per_face[seg], seg_len)         # a per-face value to each test
    pix = run + np.repeat(seg_pix, seg_len)
    t = spread(t_plane) * inv.reshape(-1)[pix + spread((axis * hw).astype(np.int32))]
    pb = t * d.reshape(-1)[pix + spread((other[:, 0] * hw).astype(np.int32))]
    pb += spread(eye32[other[:, 0]])
    pc = t * d.reshape(-1)[pix + spread((other[:, 1] * hw).astype(np.int32))]
    pc += spread(eye32[other[:, 1]])
    flat = depth.reshape(-1)
    hit = ((t > NEAR) & (t <= flat[pix]) & (pb >= spread(bounds[:, 0, 0])) & (pb <= spread(bounds[:, 0, 1]))
           & (pc >= spread(bounds[:, 1, 0])) & (pc <= spread(bounds[:, 1, 1])))
    keep_nearest(pix[hit], t[hit], spread(ns.astype(np.int32))[hit], depth, drawn)


def keep_nearest(pix, t, n, depth, drawn):
    """Pixel tests `pix` (flat pixel numbers) that hit at depth `t` the face or shape numbered `n`: where a
    test beats what `depth` and `drawn` hold (smaller depth, then smaller number), it is drawn."""
    if not len(pix):
        return
    hw = depth.size
    flat = depth.reshape(-1)
    key = (t.view(np.int32).astype(np.int64) << 32) | (n + 1)
    best = np.full(hw, np.iinfo(np.int64).max, dtype=np.int64)
    np.minimum.at(best, pix, key)
    touched = np.flatnonzero(best != np.iinfo(np.int64).max)
    new = best[touched]
    new_t, new_n = (new >> 32).astype(np.int32).view(np.float32), (new & 0xFFFFFFFF).astype(np.int32) - 1
    old_t, old_n = flat[touched], drawn.reshape(-1)[touched]
    win = (new_t < old_t) | ((new_t == old_t) & (new_n < old_n))
    flat[touched[win]] = new_t[win]
    drawn.reshape(-1)[touched[win]] = new_n[win]


# ---------------------------------------------------------------------------------------------
# Curved shapes (the varied look): a vertical cylinder or an ellipsoid filling an axis-aligned box,
# ray-cast on the pixels of the box's screen rectangle and kept where nearer than the faces drawn.
CYLINDER, ELLIPSOID = 1, 2
CURVED = 7  # the face code of a pixel on a curved shape (6 face directions, 6 the floor and ceiling planes)


def shape_hits(kind, o, dn):
    """Ray parameter t of the first hit of rays `dn` (3, P) from `o` (3, P), both in the shape's unit
    coordinates (box centre at 0, half sizes 1), on a unit cylinder (axis y) or sphere; inf for a miss."""
    inf = np.float32(np.inf)
    sphere = kind == ELLIPSOID
    a = np.where(sphere, (dn * dn).sum(0), dn[0] * dn[0] + dn[2] * dn[2])
    b = np.where(sphere, (o * dn).sum(0), o[0] * dn[0] + o[2] * dn[2])
    c = np.where(sphere, (o * o).sum(0), o[0] * o[0] + o[2] * o[2]) - 1
    disc = b * b - a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (-b - np.sqrt(np.maximum(disc, 0))) / a
        side = (disc >= 0) & (c > 0) & (sphere | (np.abs(o[1] + t * dn[1]) <= 1))
        t = np.where(side, t, inf)
        cap = np.where(o[1] > 0, 1, -1)                                # the cap facing the camera
        t_cap = (cap - o[1]) / dn[1]
        on_cap = ((o[0] + t_cap * dn[0]) ** 2 + (o[2] + t_cap * dn[2]) ** 2 <= 1) & (np.abs(o[1]) > 1) & (t_cap > 0) & ~sphere
    return np.where(on_cap & (t_cap < t), t_cap, t)


def _draw_shapes(shapes, first, eye, rotation, horizon, camera, origin, d, depth, drawn):
    """Ray-cast every shape on its screen rectangle (the rectangles of its box's faces) into `depth` and
    `drawn`, numbered from `first` on. `origin`: the frame's row and column of depth[0, 0] (a window)."""
    h, w = depth.shape
    _, focal = camera_rays(camera.width, camera.height, camera.fov)
    rects = face_rects(shapes["corners"], eye, camera_axes(rotation, horizon), camera.width, camera.height, focal)
    rects = rects.reshape(-1, 6, 4)
    rects = np.stack([rects[..., 0].min(1), rects[..., 1].max(1), rects[..., 2].min(1), rects[..., 3].max(1)], 1)
    rects = np.concatenate([np.clip(rects[:, :2] - origin[0], 0, h), np.clip(rects[:, 2:] - origin[1], 0, w)], 1)
    around = ((eye > shapes["lo"]) & (eye < shapes["hi"])).all(1)   # as a box the camera stands in: not drawn
    rows, cols = rects[:, 1] - rects[:, 0], rects[:, 3] - rects[:, 2]
    todo = np.nonzero((rows > 0) & (cols > 0) & ~around)[0]
    if not len(todo):
        return
    sizes = rows[todo] * cols[todo]
    owner = np.repeat(todo, sizes)                                     # the shape of every pixel test
    k = np.arange(len(owner)) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    pix = (rects[owner, 0] + k // cols[owner]) * w + rects[owner, 2] + k % cols[owner]
    centre, half = (shapes["lo"] + shapes["hi"]) / 2, (shapes["hi"] - shapes["lo"]) / 2
    o = ((eye - centre) / half)[owner].T.astype(np.float32)           # (3, P) the eye in unit coordinates
    dn = d.reshape(3, -1)[:, pix] / half[owner].T.astype(np.float32)
    t = shape_hits(shapes["kind"][owner], o, dn).astype(np.float32)
    hit = (t > NEAR) & (t <= depth.reshape(-1)[pix])
    keep_nearest(pix[hit], t[hit], (first + owner[hit]).astype(np.int32), depth, drawn)


def shade(scene, index, face):
    """RGB (H, W, 3) uint8: entity colour x the shade of the face direction (one table lookup)."""
    return scene.shaded[index * len(FACE_SHADE) + face]
