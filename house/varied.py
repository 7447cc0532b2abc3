"""The varied look: a room's boxes as SceneGeometry draws them, except that small objects take their
shape inside their box (cylinders, ellipsoids, thin slabs), every entity wears a material with a
texture (materials.py), and RGB is shaded by the room's light with a contact shadow on the floor.

Depth and the entity per pixel come from renderer.render, as for the plain look: shapes change which
pixels an object covers (so visibility and ALFRED's mask protocol follow them), light and materials
change only RGB.
"""
import numpy as np

from house import materials
from house.materials import TEXELS, LookConfig, MaterialDraw
from house.renderer import CURVED, CYLINDER, ELLIPSOID, box_faces, world_rays
from house.scene import SceneGeometry

# The shapes of small objects inside their boxes (a box stays a box for every other type, and for an
# open or filled container, whose box shows what it holds).
CYLINDER_TYPES = {"Mug", "Cup", "Bowl", "Pot", "Vase", "Bottle", "Kettle", "Candle", "SoapBottle", "PepperShaker",
                  "SaltShaker", "WineBottle", "SprayBottle", "ToiletPaper", "PaperTowelRoll", "Glassbottle",
                  "WateringCan"}
ELLIPSOID_TYPES = {"Apple", "Tomato", "Egg", "Potato", "Lettuce", "Bread", "BasketBall"}
SLAB_TYPES = {"Book", "Laptop", "Plate", "CellPhone", "CreditCard", "Newspaper", "CD", "DishSponge", "SoapBar"}
SLAB_THICKNESS = 0.6  # a slab keeps this share of its box's thinnest side (on the box's bottom when that is y)
SLAB_INSET = 0.05     # and gives up this share of its two other sides on each edge
SHADOW_CELL = 0.05    # metres per cell of the contact-shadow map


class VariedGeometry(SceneGeometry):
    """SceneGeometry with shapes, materials and a contact-shadow map. Every attribute refresh() sets is
    replaced, never changed in place, so drawn_state / set_drawn_state (the expert's snapshots) keep working."""

    def __init__(self, objects, reachable, scene_name, draw: MaterialDraw, cfg: LookConfig = LookConfig()):
        self.cfg = cfg
        super().__init__(objects, reachable, scene_name)
        self.wear(draw)

    def entity_types(self):
        """objectType per entity index: the objects, then the floor plane, the ceiling and the walls."""
        return [o["objectType"] for o in self.objects] + ["Floor", "Ceiling", "Wall"]

    def wear(self, draw: MaterialDraw):
        """Dress every entity in the materials of `draw` (the room's own, or a RandomizeMaterials redraw)."""
        self.draw = draw
        material = materials.draw_materials(draw, self.entity_types(), self.cfg.same_material_p)
        self.material = material
        # The materials worn here get consecutive slots of a small texture table of their own.
        worn, slot = np.unique(material, return_inverse=True)
        self.worn_texels = materials.texture_atlas().reshape(len(materials.MATERIALS), -1)[worn]   # (slots, T*T)
        self.texel_base = (slot * TEXELS * TEXELS).astype(np.int32)
        self.texel_scale = materials.texels_per_metre(material)
        self.lit = None   # (light, lit texels): lit_texels' last answer

    def lit_texels(self, light):
        """(9 * slots * T * T, 3) uint8: the worn texels' RGB as lit on each face code (light_table),
        code-major; recomputed only when the light or the materials change."""
        if self.lit is None or self.lit[0] != light:
            rgba = self.worn_texels.reshape(-1).view(np.uint8).reshape(-1, 4)
            table = light_table(light)                                          # (3, 9)
            lit = np.empty((table.shape[1], len(rgba), 3), np.uint8)
            for c in range(3):
                lit[..., c] = np.minimum(rgba[None, :, c] * table[c][:, None], 255)
            self.lit = (light, lit.reshape(-1, 3))
        return self.lit[1]

    def refresh(self):
        """SceneGeometry's boxes, then the small objects' shapes in place of their boxes, and the floor's
        contact shadow."""
        super().refresh()
        f, n = self.faces, len(self.objects)
        lo, hi, ids, hollow = f["box_lo"][::6].copy(), f["box_hi"][::6].copy(), f["id"][::6], f["hollow"][::6]
        types = np.array([self.objects[k]["objectType"] if k < n else "" for k in ids.tolist()], dtype=object)
        solid = ~hollow & (ids < n)
        cylinder = solid & np.isin(types, list(CYLINDER_TYPES))
        ellipsoid = solid & np.isin(types, list(ELLIPSOID_TYPES))
        slab = solid & np.isin(types, list(SLAB_TYPES))
        lo[slab], hi[slab] = slab_boxes(lo[slab], hi[slab])
        boxes = ~(cylinder | ellipsoid)
        self.faces = box_faces(lo[boxes], hi[boxes], hollow[boxes], ids[boxes])
        curved = cylinder | ellipsoid
        kind = np.where(cylinder[curved], CYLINDER, ELLIPSOID).astype(np.int8)
        self.shapes = dict(kind=kind, lo=lo[curved], hi=hi[curved], id=ids[curved],
                           corners=box_faces(lo[curved], hi[curved], np.zeros(int(curved.sum()), bool), ids[curved])["corners"])
        # What the shading needs per entity: its shape (0: a box) and the box the shape fills.
        self.shape_kind = np.zeros(n + 3, np.int8)
        self.shape_kind[ids[curved]] = kind
        self.shape_centre, self.shape_half = np.zeros((n + 3, 3), np.float32), np.ones((n + 3, 3), np.float32)
        self.shape_centre[ids[curved]] = (lo[curved] + hi[curved]) / 2
        self.shape_half[ids[curved]] = (hi[curved] - lo[curved]) / 2
        self.shadow_origin, self.shadow = contact_shadow(self, self.cfg)


def slab_boxes(lo, hi):
    """Thin slabs inside boxes (M, 3): the thinnest side cut to SLAB_THICKNESS of itself (kept on the
    bottom when it is the height, centred otherwise), the other sides inset by SLAB_INSET."""
    size = hi - lo
    thin = size.argmin(1)
    new_lo, new_hi = lo + SLAB_INSET * size, hi - SLAB_INSET * size
    rows = np.arange(len(lo))
    cut = (1 - SLAB_THICKNESS) * size[rows, thin]
    new_lo[rows, thin] = lo[rows, thin] + np.where(thin == 1, 0.0, cut / 2)
    new_hi[rows, thin] = hi[rows, thin] - np.where(thin == 1, cut, cut / 2)
    return new_lo, new_hi


def contact_shadow(g, cfg: LookConfig):
    """((x0, z0), (X, Z) float32 map) of the floor's brightness: darkest under the footprints of what
    stands on the floor (walls included), fading over cfg.shadow_reach beside them."""
    x0, z0 = g.floor_lo[0] - 1.0, g.floor_lo[2] - 1.0
    nx = int(np.ceil((g.floor_hi[0] + 1.0 - x0) / SHADOW_CELL))
    nz = int(np.ceil((g.floor_hi[2] + 1.0 - z0) / SHADOW_CELL))
    lo = np.concatenate([g.drawn_lo, g.wall_lo]) if len(g.wall_lo) else g.drawn_lo
    hi = np.concatenate([g.drawn_hi, g.wall_hi]) if len(g.wall_hi) else g.drawn_hi
    standing = lo[:, 1] < g.floor_y + 0.1
    occupied = np.zeros((nx + 1, nz + 1), np.float32)   # a difference array: +1 at a footprint's corner ...
    i0 = np.clip(((lo[standing, 0] - x0) / SHADOW_CELL).astype(int), 0, nx)
    i1 = np.clip(((hi[standing, 0] - x0) / SHADOW_CELL).astype(int) + 1, 0, nx)
    k0 = np.clip(((lo[standing, 2] - z0) / SHADOW_CELL).astype(int), 0, nz)
    k1 = np.clip(((hi[standing, 2] - z0) / SHADOW_CELL).astype(int) + 1, 0, nz)
    for a, b, sign in ((i0, k0, 1), (i1, k0, -1), (i0, k1, -1), (i1, k1, 1)):
        np.add.at(occupied, (a, b), sign)
    occupied = (occupied.cumsum(0).cumsum(1)[:nx, :nz] > 0).astype(np.float32)   # ... summed up: covered cells
    reach = max(1, int(round(cfg.shadow_reach / SHADOW_CELL)))
    blurred = box_blur(box_blur(occupied, reach, 0), reach, 1)
    return (np.float32(x0), np.float32(z0)), (1.0 - cfg.shadow * np.maximum(occupied, blurred)).astype(np.float32)


def box_blur(a, r, axis):
    """Mean over a window of 2r + 1 cells along `axis` (edges padded with zeros)."""
    pad = [(0, 0), (0, 0)]
    pad[axis] = (r + 1, r)
    c = np.pad(a, pad).cumsum(axis)
    n = a.shape[axis]
    upper = np.take(c, np.arange(2 * r + 1, 2 * r + 1 + n), axis)
    lower = np.take(c, np.arange(0, n), axis)
    return (upper - lower) / (2 * r + 1)


# ---------------------------------------------------------------------------------------------
# Shading: albedo from the texture at the hit point's surface coordinates, times the light.

NORMALS = np.array([[-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, -1], [0, 0, 1], [0, 1, 0]], np.float32)
# The surface coordinates (u, v) of a face code are two world axes in its plane: u is z on the faces across
# x and x on every other (the floor and ceiling planes too); v is z on the faces across y and on the planes,
# else y. For a curved shape, the plane its normal crosses most.
U_IS_Z = np.array([1, 1, 0, 0, 0, 0, 0, 0, 0], bool)
V_IS_Z = np.array([0, 0, 1, 1, 0, 0, 1, 0, 1], bool)
U_OF_NORMAL_AXIS, V_OF_NORMAL_AXIS = np.array([2, 0, 0]), np.array([1, 2, 1])
CEILING_CODE = 8   # the ceiling plane's pixels (face code 6, as the floor's) are shaded as facing down


def light_table(light):
    """(3, 9) light factor per channel and face code: ambient plus the key light by the cosine of the face
    normal (codes 0-5 the face directions, 6 the floor; 7, a curved shape, is shaded per pixel; 8 the ceiling)."""
    key, ambient, direction = (np.array(v, np.float32) for v in (light.key, light.ambient, light.direction))
    cos = np.maximum(NORMALS @ direction, 0)
    table = np.concatenate([ambient + cos[:, None] * key, ambient[None], ambient[None]], 0)
    return np.ascontiguousarray(table.T, dtype=np.float32)


def curved_normals(g, points, entity):
    """Unit normals (P, 3) at points (P, 3) on the curved shapes of entities (P,)."""
    q = (points - g.shape_centre[entity]) / g.shape_half[entity]
    cylinder = g.shape_kind[entity] == CYLINDER
    on_cap = cylinder & (np.abs(q[:, 1]) > 0.999) & (q[:, 0] ** 2 + q[:, 2] ** 2 < 0.998)
    q[cylinder & ~on_cap, 1] = 0.0
    q[on_cap] = np.stack([np.zeros(on_cap.sum()), np.sign(q[on_cap, 1]), np.zeros(on_cap.sum())], 1)
    n = q / g.shape_half[entity]
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-6)


def shade(g, light, eye, rotation, horizon, camera, depth, index, face):
    """RGB (H, W, 3) uint8 of a frame rendered by renderer.render from the varied geometry `g`: per pixel
    the texel of its entity's material at the hit point's surface coordinates, lit as its face is lit."""
    h, w = index.shape
    d, _ = world_rays(camera.width, camera.height, camera.fov, float(rotation), float(horizon))
    points = (d * depth[None] + np.asarray(eye, np.float32)[:, None, None]).reshape(3, -1)   # (3, HW) hit points
    entity = index.reshape(-1)
    codes = np.where(entity == g.ceiling_index, CEILING_CODE, face.reshape(-1)).astype(np.int32)
    u = np.where(codes < 2, points[2], points[0])
    v = np.where(V_IS_Z[codes], points[2], points[1])
    curved = np.flatnonzero(codes == CURVED)
    if len(curved):
        normals = curved_normals(g, points[:, curved].T, entity[curved])
        major = np.abs(normals).argmax(1)
        u[curved] = points[U_OF_NORMAL_AXIS[major], curved]
        v[curved] = points[V_OF_NORMAL_AXIS[major], curved]
    # Texels: the entity's texels per metre, a phase of its own (from its number: no table to gather) and
    # a large positive offset, so that int conversion rounds down everywhere in the room.
    scale = g.texel_scale[entity]
    tu = ((u * scale + np.float32(65536)).astype(np.int32) + entity * 23) & (TEXELS - 1)
    tv = ((v * scale + np.float32(65536)).astype(np.int32) + entity * 41) & (TEXELS - 1)
    texel = g.texel_base[entity] + tv * TEXELS + tu
    lit = g.lit_texels(light)
    rgb = np.take(lit, codes * (len(lit) // (CEILING_CODE + 1)) + texel, axis=0)     # (HW, 3)
    if len(curved):   # lit per pixel by its own normal
        cos = np.maximum(normals @ np.array(light.direction, np.float32), 0)[:, None]
        albedo = g.worn_texels.reshape(-1)[texel[curved]].view(np.uint8).reshape(-1, 4)[:, :3]
        factor = np.array(light.ambient, np.float32) + cos * np.array(light.key, np.float32)
        rgb[curved] = np.minimum(albedo * factor, 255)
    floor = np.flatnonzero((entity == g.floor_index) & (codes == 6))
    (x0, z0), shadow = g.shadow_origin, g.shadow
    cx = np.clip(((points[0, floor] - x0) / SHADOW_CELL).astype(np.int32), 0, shadow.shape[0] - 1)
    cz = np.clip(((points[2, floor] - z0) / SHADOW_CELL).astype(np.int32), 0, shadow.shape[1] - 1)
    rgb[floor] = np.take(rgb, floor, axis=0) * shadow[cx, cz][:, None]
    return rgb.reshape(h, w, 3)
