"""The varied look's appearance data: materials with procedural textures, which materials each object
type may wear, how a room draws them, and the room's light. varied.py draws with these tables.

THOR gives one object type many materials and splits its materials into train, val and test sets tied to
its rooms (RandomizeMaterials, https://ai2thor.allenai.org/ithor/documentation/objects/domain-randomization).
Here the three sets are tied to ALFRED's split of the house instead: train = the training rooms, val = the
dev rooms, test = ALFRED's unseen rooms (house/config.py), so a dev or unseen room never wears a material a
training job has seen.
"""
import colorsys
import math
import zlib
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from house.config import DEV_ROOMS, UNSEEN_ROOMS

SETS = ("train", "val", "test")
ROOM_TYPES = ("kitchen", "livingroom", "bedroom", "bathroom")  # FloorPlan 1-30, 201-230, 301-330, 401-430
ALL_ROOM_TYPES = frozenset(ROOM_TYPES)


@dataclass(frozen=True)
class LookConfig:
    """Settings of the varied look (the plain look has none: it is today's renderer)."""
    seed: int = 0
    """Seeds every room's draw: the same room and seed give the same frames run after run."""
    same_material_p: float = 0.7
    """Probability that an instance wears its room's material for its type (else another of its palette)."""
    ambient: tuple = (0.45, 0.6)
    """Range of the ambient light's share of the brightness (faces turned away get only this)."""
    elevation: tuple = (35.0, 75.0)
    """Range of the key light's elevation above the horizon, degrees."""
    intensity: tuple = (0.85, 1.15)
    """Range of the room's overall light intensity."""
    temperature: tuple = (2700.0, 6500.0)
    """Range of the light's colour temperature, kelvin (warm bulbs to daylight)."""
    white_balance: float = 0.6
    """How much of the light's colour a camera's white balance removes (0: none, 1: all)."""
    shadow: float = 0.45
    """Darkening of the floor right under an object standing on it (the contact shadow)."""
    shadow_reach: float = 0.18
    """Metres the contact shadow reaches beside an object."""


LOOKS = ("plain", "varied")
DEFAULT_LOOK = "varied"
"""The house's look unless a caller says otherwise: the varied one, which a colour table cannot read."""


def check_look(look):
    """'plain' or 'varied'; anything else is an error (the switch has two positions)."""
    if look not in LOOKS:
        raise ValueError(f"look must be one of {', '.join(LOOKS)}, got {look!r}")
    return look


# ---------------------------------------------------------------------------------------------
# Materials: a base colour, a second colour, a texture and the texture's period in metres.

@dataclass(frozen=True)
class Material:
    name: str
    color: tuple
    color2: tuple
    texture: str        # grain, noise, tiles, stripes, weave
    period: float       # metres per repeat of the texture
    family: str
    set: str            # train, val or test
    rooms: frozenset    # room types it is found in (THOR's inRoomTypes filter)


def family(name, texture, period, rooms, entries):
    """Materials of one family from (label, colour[, second colour]) entries; set membership cycles
    train, val, test along the list, so every family (and so every palette) has materials of all three."""
    out = []
    for i, (label, color, *second) in enumerate(entries):
        color2 = second[0] if second and second[0] is not None else darker(color, 0.85)
        out.append(Material(f"{name}:{label}", tuple(color), tuple(color2), texture, period, name, SETS[i % 3],
                            frozenset(rooms)))
    return out


def darker(c, f=0.78):
    return tuple(int(v * f) for v in c)


ANY, WET, SOFT = ALL_ROOM_TYPES, {"kitchen", "bathroom"}, {"livingroom", "bedroom"}
WOODS = [("oak", (176, 132, 82), (138, 96, 56)), ("walnut", (96, 64, 42), (68, 44, 30)),
         ("cherry", (150, 78, 50), (116, 56, 36)), ("birch", (214, 190, 150), (186, 158, 118)),
         ("pine", (205, 165, 105), (170, 126, 72)), ("teak", (160, 110, 60), (124, 80, 44)),
         ("maple", (222, 184, 135), (194, 150, 102)), ("ebony", (52, 40, 34), (34, 26, 22)),
         ("ash grey", (168, 160, 148), (136, 128, 116)), ("mahogany", (120, 52, 38), (90, 36, 26)),
         ("beech", (200, 150, 110), (168, 118, 84)), ("whitewash", (225, 215, 200), (196, 186, 170))]
PAINTS = [("white", (236, 234, 228)), ("navy", (44, 58, 92)), ("sage", (150, 168, 140)), ("cream", (232, 222, 196)),
          ("charcoal", (62, 64, 68)), ("dusty blue", (120, 146, 170)), ("forest", (52, 86, 64)),
          ("mustard", (200, 160, 60)), ("black", (30, 30, 32)), ("grey", (150, 150, 152)),
          ("red", (150, 50, 44)), ("teal", (40, 110, 112))]
WALL_PAINTS = [("eggshell", (238, 232, 218)), ("powder blue", (186, 204, 220)), ("sage", (184, 196, 170)),
               ("beige", (220, 204, 176)), ("blush", (230, 200, 196)), ("mint", (196, 228, 210)),
               ("light grey", (200, 202, 204)), ("butter", (240, 226, 170)), ("lavender", (206, 196, 222)),
               ("greige", (190, 182, 170)), ("terracotta", (196, 120, 90)), ("slate blue", (104, 124, 150)),
               ("peach", (240, 196, 160)), ("olive", (150, 150, 100)), ("charcoal", (90, 92, 98))]
WALLPAPERS = [("cream gold", (236, 226, 200), (200, 170, 100)), ("blue white", (214, 226, 240), (90, 120, 170)),
              ("green white", (222, 236, 222), (110, 150, 110)), ("grey white", (230, 230, 230), (150, 150, 156)),
              ("red cream", (236, 220, 200), (160, 60, 60)), ("mauve", (210, 186, 200), (150, 110, 140))]
TILES = [("white", (230, 230, 226), (170, 170, 168)), ("terracotta", (180, 96, 64), (140, 120, 100)),
         ("slate", (110, 112, 116), (70, 70, 72)), ("black white", (235, 235, 235), (40, 40, 40)),
         ("beige stone", (200, 186, 160), (160, 148, 128)), ("blue mosaic", (80, 120, 170), (200, 210, 220)),
         ("green", (100, 140, 110), (220, 220, 210)), ("cream brown", (226, 214, 190), (120, 84, 60)),
         ("grey", (170, 172, 176), (120, 122, 126))]
CARPETS = [("grey", (140, 140, 140), None), ("beige", (196, 180, 150), None), ("navy", (50, 60, 90), None),
           ("burgundy", (120, 40, 50), None), ("moss", (100, 120, 80), None), ("charcoal", (70, 70, 74), None)]
STONES = [("white marble", (235, 235, 232), (180, 180, 186)), ("black granite", (40, 40, 44), (100, 100, 106)),
          ("grey granite", (130, 130, 130), (80, 80, 80)), ("travertine", (214, 196, 164), (176, 156, 126)),
          ("green marble", (60, 90, 76), (130, 160, 140)), ("concrete", (160, 158, 152), (128, 126, 122)),
          ("quartz", (240, 238, 230), (160, 150, 140)), ("red granite", (150, 80, 70), (90, 50, 45)),
          ("blue pearl", (60, 70, 90), (120, 130, 150))]
CERAMICS = [("white", (242, 242, 238), None), ("navy", (40, 52, 96), None), ("sage glaze", (150, 176, 150), None),
            ("cream", (236, 226, 200), None), ("terracotta", (190, 100, 70), None), ("matte black", (40, 40, 42), None),
            ("sky blue", (150, 190, 220), None), ("mustard", (214, 168, 60), None), ("pink", (232, 170, 180), None),
            ("speckled grey", (170, 170, 165), (110, 110, 106)), ("red", (180, 40, 40), None),
            ("turquoise", (60, 160, 160), None)]
METALS = [("stainless", (190, 192, 196), (170, 172, 176)), ("black steel", (44, 46, 50), (60, 62, 66)),
          ("copper", (184, 115, 80), (160, 96, 64)), ("brushed steel", (160, 164, 168), (140, 144, 148)),
          ("brass", (190, 160, 90), (166, 138, 72)), ("white enamel", (230, 230, 228), (214, 214, 212)),
          ("chrome", (215, 218, 222), (190, 194, 200)), ("cast iron", (56, 56, 58), (44, 44, 46)),
          ("red enamel", (170, 40, 36), (150, 34, 30)), ("gunmetal", (90, 94, 100), (76, 80, 86)),
          ("blue enamel", (40, 80, 150), (34, 68, 130)), ("green enamel", (60, 110, 80), (50, 94, 68))]
FABRICS = [("grey", (150, 150, 150), None), ("navy", (44, 56, 92), None), ("mustard", (200, 160, 60), None),
           ("cream", (226, 216, 196), None), ("rust", (170, 84, 50), None), ("olive", (110, 116, 70), None),
           ("teal", (40, 120, 124), None), ("burgundy", (112, 34, 48), None), ("blush", (220, 170, 170), None),
           ("charcoal", (64, 64, 68), None), ("sky", (150, 180, 210), None), ("forest", (50, 90, 60), None),
           ("white", (240, 240, 236), None), ("lilac", (180, 160, 200), None), ("sand", (210, 190, 150), None)]
STRIPED = [("blue stripe", (230, 230, 236), (70, 100, 160)), ("red stripe", (236, 226, 216), (170, 50, 50)),
           ("green stripe", (226, 232, 216), (80, 130, 80)), ("grey stripe", (220, 220, 220), (100, 100, 104)),
           ("yellow stripe", (240, 232, 200), (200, 160, 50)), ("black stripe", (230, 230, 230), (40, 40, 44))]
PLASTICS = [("red", (200, 40, 40), None), ("blue", (40, 90, 190), None), ("green", (50, 150, 70), None),
            ("yellow", (230, 200, 40), None), ("white", (235, 235, 235), None), ("black", (35, 35, 38), None),
            ("orange", (230, 120, 40), None), ("purple", (120, 70, 160), None), ("pink", (230, 120, 170), None),
            ("teal", (40, 160, 160), None), ("grey", (128, 128, 128), None), ("lime", (150, 200, 60), None)]
GLASSES = [("clear blue", (180, 210, 220), None), ("green", (80, 140, 90), None), ("amber", (170, 110, 40), None),
           ("smoky", (110, 110, 115), None), ("clear", (210, 225, 225), None), ("cobalt", (40, 70, 150), None),
           ("rose", (220, 170, 170), None), ("aqua", (130, 200, 190), None), ("violet", (140, 100, 160), None)]
PAPERS = [("red cover", (160, 40, 50), (220, 200, 150)), ("navy gold", (36, 48, 90), (200, 170, 90)),
          ("green cream", (50, 100, 70), (230, 220, 190)), ("black red", (30, 30, 32), (170, 40, 40)),
          ("yellow black", (230, 200, 60), (40, 40, 40)), ("white blue", (236, 236, 236), (60, 90, 160)),
          ("brown tan", (110, 76, 50), (200, 170, 130)), ("purple white", (100, 60, 130), (230, 230, 230)),
          ("orange cream", (220, 120, 50), (240, 226, 200))]
ELECTRONICS = [("black", (28, 28, 30), None), ("silver", (180, 182, 186), None), ("white", (232, 232, 232), None),
               ("graphite", (70, 72, 76), None), ("dark blue", (30, 40, 70), None), ("rose gold", (200, 160, 150), None)]
PLANTS = [("green", (50, 140, 60), (30, 100, 40)), ("dark green", (40, 90, 45), (26, 64, 30)),
          ("variegated", (120, 170, 90), (200, 210, 150)), ("olive", (100, 120, 60), (76, 94, 44)),
          ("teal green", (40, 120, 90), (28, 90, 66)), ("yellow green", (150, 180, 60), (110, 140, 40))]
CEILINGS = [("white", (245, 245, 240), None), ("warm white", (240, 236, 226), None), ("cool white", (236, 240, 244), None),
            ("light grey", (225, 225, 225), None), ("ivory", (242, 238, 220), None), ("pale beige", (232, 226, 210), None)]
# Produce varies little in a home: one material of each set per type (THOR's Apple materials are reds,
# greens and yellows).
PRODUCE = {
    "Apple": [("red", (190, 30, 35)), ("green", (120, 180, 60)), ("yellow red", (220, 170, 60))],
    "Tomato": [("red", (215, 45, 30)), ("orange", (230, 110, 40)), ("dark red", (150, 30, 30))],
    "Potato": [("brown", (170, 130, 80)), ("yellow", (210, 180, 110)), ("red skin", (150, 70, 60))],
    "Lettuce": [("green", (110, 180, 70)), ("dark green", (60, 120, 50)), ("pale", (170, 210, 120))],
    "Bread": [("golden", (205, 150, 80)), ("rye", (120, 80, 50)), ("white", (230, 210, 170))],
    "Egg": [("white", (240, 236, 226)), ("brown", (200, 150, 110)), ("cream", (230, 210, 180))],
    "Sliced": [("apple flesh", (235, 225, 180)), ("tomato flesh", (220, 80, 60)), ("potato flesh", (235, 220, 170))],
}

FAMILIES = {}
for _name, _tex, _period, _rooms, _entries in (
        ("wood", "grain", 0.6, ANY, WOODS),
        ("floorwood", "grain", 1.2, ANY, WOODS),
        ("painted", "noise", 0.5, ANY, [(n, c, darker(c, 0.9)) for n, c in PAINTS]),
        ("wallpaint", "noise", 1.0, ANY, [(n, c, darker(c, 0.94)) for n, c in WALL_PAINTS]),
        ("wallpaper", "stripes", 0.25, SOFT, WALLPAPERS),
        ("tile", "tiles", 0.6, WET, TILES),
        ("carpet", "weave", 0.25, SOFT, CARPETS),
        ("stone", "noise", 0.3, ANY, STONES),
        ("ceramic", "noise", 0.4, ANY, CERAMICS),
        ("metal", "stripes", 0.4, ANY, METALS),
        ("fabric", "weave", 0.16, ANY, FABRICS),
        ("striped", "stripes", 0.12, ANY, STRIPED),
        ("plastic", "noise", 0.3, ANY, PLASTICS),
        ("glass", "noise", 0.5, ANY, GLASSES),
        ("paper", "stripes", 0.16, ANY, PAPERS),
        ("electronics", "noise", 0.5, ANY, ELECTRONICS),
        ("plant", "noise", 0.2, ANY, PLANTS),
        ("ceiling", "noise", 1.5, ANY, CEILINGS),
        *((f"produce:{t}", "noise", 0.06, ANY, e) for t, e in PRODUCE.items())):
    FAMILIES[_name] = family(_name, _tex, _period, _rooms, _entries)

MATERIALS = [m for members in FAMILIES.values() for m in members]
MATERIAL_INDEX = {m.name: i for i, m in enumerate(MATERIALS)}

# Which families each type may wear. THOR: "each object may only randomize to sensible materials from
# a similar material type"; materials are shared across types (one wood for a cabinet, a drawer, a table).
FURNITURE = ("wood", "painted")
UPHOLSTERED = ("fabric", "striped")
TYPE_FAMILIES = {
    "Floor": ("floorwood", "tile", "carpet"), "Wall": ("wallpaint", "wallpaper", "tile"), "Ceiling": ("ceiling",),
    "CounterTop": ("stone", "wood"), "Sofa": UPHOLSTERED, "ArmChair": UPHOLSTERED, "Bed": UPHOLSTERED,
    "Pillow": UPHOLSTERED, "Towel": UPHOLSTERED, "HandTowel": UPHOLSTERED, "Cloth": UPHOLSTERED,
    "Curtains": UPHOLSTERED, "ShowerCurtain": ("striped", "plastic"), "Footstool": UPHOLSTERED,
    "Ottoman": UPHOLSTERED, "DogBed": UPHOLSTERED, "TeddyBear": ("fabric",), "LaundryHamper": ("fabric", "plastic"),
    "Mug": ("ceramic",), "Cup": ("ceramic", "glass"), "Bowl": ("ceramic",), "Plate": ("ceramic",),
    "Vase": ("ceramic", "glass"), "Candle": ("ceramic",), "Statue": ("ceramic", "metal"),
    "Toilet": ("ceramic",), "Bathtub": ("ceramic",), "BathtubBasin": ("ceramic",),
    "Sink": ("metal", "ceramic"), "SinkBasin": ("metal", "ceramic"),
    "Pot": ("metal",), "Pan": ("metal",), "Kettle": ("metal",), "Faucet": ("metal",), "Knife": ("metal",),
    "ButterKnife": ("metal",), "Fork": ("metal",), "Spoon": ("metal",), "Spatula": ("metal", "plastic"),
    "Ladle": ("metal",), "StoveBurner": ("metal",), "StoveKnob": ("metal",), "Toaster": ("metal",),
    "CoffeeMachine": ("metal", "electronics"), "Microwave": ("electronics", "metal"), "Fridge": ("metal",),
    "GarbageCan": ("metal", "plastic"), "TowelHolder": ("metal",), "HandTowelHolder": ("metal",),
    "ToiletPaperHanger": ("metal",), "ShowerHead": ("metal",), "Safe": ("metal",), "Dumbbell": ("metal",),
    "ShowerDoor": ("glass",), "ShowerGlass": ("glass",), "Window": ("glass",), "Mirror": ("glass",),
    "Bottle": ("glass",), "WineBottle": ("glass",), "SprayBottle": ("plastic",), "SoapBottle": ("plastic", "glass"),
    "Book": ("paper",), "Newspaper": ("paper",), "Box": ("paper",), "TissueBox": ("paper",),
    "CreditCard": ("paper", "plastic"), "Painting": ("paper",), "Poster": ("paper",), "CD": ("electronics",),
    "Laptop": ("electronics",), "CellPhone": ("electronics",), "Television": ("electronics",),
    "RemoteControl": ("electronics", "plastic"), "Desktop": ("electronics",), "Watch": ("electronics", "metal"),
    "AlarmClock": ("electronics", "plastic"), "KeyChain": ("metal",), "HousePlant": ("plant",),
    "Apple": ("produce:Apple",), "Tomato": ("produce:Tomato",), "Potato": ("produce:Potato",),
    "Lettuce": ("produce:Lettuce",), "Bread": ("produce:Bread",), "Egg": ("produce:Egg",),
    "EggCracked": ("produce:Egg",),
}
for _t in ("Cabinet", "Drawer", "Dresser", "Shelf", "ShelvingUnit", "SideTable", "CoffeeTable", "DiningTable",
           "Desk", "TVStand", "Chair", "Stool", "Blinds", "Dishwasher", "Oven"):
    TYPE_FAMILIES.setdefault(_t, FURNITURE)
GENERIC_FAMILIES = ("plastic", "painted")  # every other type


def type_families(object_type):
    if object_type.endswith("Sliced"):
        base = object_type[: -len("Sliced")]
        return ("produce:Lettuce",) if base == "Lettuce" else ("produce:Bread",) if base == "Bread" else ("produce:Sliced",)
    return TYPE_FAMILIES.get(object_type, GENERIC_FAMILIES)


@lru_cache(maxsize=None)
def palette(object_type):
    """Indices (into MATERIALS) of every material the type may wear."""
    return tuple(MATERIAL_INDEX[m.name] for name in type_families(object_type) for m in FAMILIES[name])


def room_set(room):
    """The material set of a FloorPlan number: val for the dev rooms, test for ALFRED's unseen rooms,
    train for every other (training) room."""
    return "val" if room in DEV_ROOMS else "test" if room in UNSEEN_ROOMS else "train"


def room_type(room):
    """THOR's room type of a FloorPlan number (its hundreds: none, 2, 3, 4)."""
    return ROOM_TYPES[max(room // 100 - 1, 0)]


def candidates(object_type, sets, room_types):
    """The type's palette restricted to the material sets and room types; the room-type filter is dropped
    when it leaves nothing (a tile floor has no living-room material), never the set filter."""
    pal = [i for i in palette(object_type) if MATERIALS[i].set in sets]
    in_rooms = [i for i in pal if MATERIALS[i].rooms & room_types]
    return in_rooms or pal


def stable_key(*parts):
    """A seed from strings and numbers (crc32 of strings: Python's hash() changes between runs)."""
    return [zlib.crc32(p.encode()) if isinstance(p, str) else int(p) & 0xFFFFFFFF for p in parts]


@dataclass(frozen=True)
class MaterialDraw:
    """Which materials a room's objects wear: the room's own draw (redraw 0) or a RandomizeMaterials redraw."""
    seed: int
    room: int
    redraw: int = 0
    sets: tuple = ()
    room_types: frozenset = frozenset()

    @staticmethod
    def own(room, seed):
        """The room's own draw: its split's set, its room type."""
        return MaterialDraw(seed, room, 0, (room_set(room),), frozenset({room_type(room)}))


def draw_materials(draw: MaterialDraw, entity_types, same_p):
    """Material index per entity (entity_types: the type of each entity, in entity order). Per type the
    room first draws one material; each instance (the k-th of its type) wears it with probability
    same_p, else another candidate. Every draw is seeded by (seed, room, redraw, type, k), so adding an
    object (a sliced apple's pieces) leaves every other object's material as it was."""
    out, count = np.zeros(len(entity_types), np.int32), {}
    for e, object_type in enumerate(entity_types):
        pool = candidates(object_type, draw.sets, draw.room_types)
        k = count[object_type] = count.get(object_type, -1) + 1
        room_rng = np.random.default_rng(stable_key(draw.seed, draw.room, draw.redraw, object_type))
        chosen = pool[room_rng.integers(len(pool))]
        rng = np.random.default_rng(stable_key(draw.seed, draw.room, draw.redraw, object_type, k + 1))
        if rng.random() >= same_p:
            chosen = pool[rng.integers(len(pool))]
        out[e] = chosen
    return out


# ---------------------------------------------------------------------------------------------
# Textures: a periodic pattern of each material, tabulated once at TEXELS x TEXELS per period and looked
# up per pixel from the surface coordinates of the hit point (varied.shade).
TEXELS = 64


def tileable_noise(rng, cells, size=TEXELS):
    """Value noise that wraps around (size, size) in [-1, 1]: random values on a cells x cells lattice,
    interpolated with a smoothstep."""
    lattice = rng.uniform(-1, 1, (cells, cells))
    x = np.arange(size) * cells / size
    i0 = np.floor(x).astype(int)
    f = x - i0
    f = f * f * (3 - 2 * f)
    i1 = (i0 + 1) % cells
    rows = lattice[i0] * (1 - f)[:, None] + lattice[i1] * f[:, None]
    return rows[:, i0] * (1 - f)[None, :] + rows[:, i1] * f[None, :]


def fractal_noise(rng, size=TEXELS):
    return (tileable_noise(rng, 4, size) + 0.5 * tileable_noise(rng, 8, size) + 0.25 * tileable_noise(rng, 16, size)) / 1.75


def pattern(material, rng, size=TEXELS):
    """(size, size) mix weight in [0, 1] between the material's colour (0) and its second colour (1), and
    a brightness factor (size, size); u runs along axis 1, v along axis 0."""
    v, u = np.meshgrid(np.arange(size) / size, np.arange(size) / size, indexing="ij")
    noise = fractal_noise(rng, size)
    if material.texture == "grain":     # growth rings along u, bent by noise, over planks 1/4 period wide
        rings = 0.5 + 0.5 * np.sin(2 * math.pi * (6 * v + 1.5 * noise + 0.3 * np.sin(2 * math.pi * u)))
        plank = (np.floor(v * 4) % 2) * 0.06
        return rings ** 3, 1.0 - plank + 0.05 * noise
    if material.texture == "tiles":     # 2 x 2 tiles a period in the first colour, grout lines in the second
        cu, cv = (u * 2) % 1, (v * 2) % 1
        grout = (np.minimum(cu, 1 - cu) < 0.03) | (np.minimum(cv, 1 - cv) < 0.03)
        tile = rng.uniform(0.93, 1.07, (2, 2))[np.floor(v * 2).astype(int), np.floor(u * 2).astype(int)]
        return grout.astype(float), tile + 0.03 * noise
    if material.texture == "stripes":   # stripes across u, 4 a period, soft edges
        s = 0.5 + 0.5 * np.sin(2 * math.pi * 4 * u)
        return (s > 0.6).astype(float), 1.0 + 0.05 * noise
    if material.texture == "weave":     # two thread directions over and under each other
        w = np.sin(2 * math.pi * 8 * u) * np.sin(2 * math.pi * 8 * v)
        return 0.5 + 0.5 * noise, 1.0 + 0.12 * w
    return 0.5 + 0.5 * noise, np.ones_like(noise)   # noise: mottled between the two colours


@lru_cache(maxsize=1)
def texture_atlas():
    """(len(MATERIALS) * TEXELS * TEXELS,) uint32: every material's texture as packed RGBA texels, in
    material order, rows of v: texel (m, v, u) is at (m * TEXELS + v) * TEXELS + u."""
    out = np.zeros((len(MATERIALS), TEXELS, TEXELS, 4), np.uint8)
    for i, m in enumerate(MATERIALS):
        rng = np.random.default_rng(stable_key(m.name))
        mix, bright = pattern(m, rng)
        rgb = (np.array(m.color, float) * (1 - mix[..., None]) + np.array(m.color2, float) * mix[..., None]) * bright[..., None]
        out[i, ..., :3] = np.clip(rgb, 0, 255).astype(np.uint8)
        out[i, ..., 3] = 255
    return out.view(np.uint32).reshape(-1)


def texels_per_metre(material_indices):
    return np.array([TEXELS / MATERIALS[i].period for i in material_indices], np.float32)


# ---------------------------------------------------------------------------------------------
# Light: one key light (direction, intensity, colour) plus an ambient light, per room.

@dataclass(frozen=True)
class Light:
    direction: tuple     # unit vector towards the light
    key: tuple           # RGB multiplier of the key light
    ambient: tuple       # RGB multiplier of the ambient light


# Blackbody colours in sRGB (Mitchell Charity's blackbody colour table, D65 white point), by kelvin.
BLACKBODY = ((2700, (255, 169, 87)), (3000, (255, 180, 107)), (3500, (255, 196, 137)), (4000, (255, 209, 163)),
             (4500, (255, 219, 186)), (5000, (255, 228, 206)), (5500, (255, 236, 224)), (6000, (255, 243, 239)),
             (6500, (255, 249, 253)))


def kelvin_rgb(kelvin):
    ks = [k for k, _ in BLACKBODY]
    rgb = np.array([c for _, c in BLACKBODY], float) / 255.0
    return np.array([np.interp(kelvin, ks, rgb[:, j]) for j in range(3)])


def room_light(room, cfg: LookConfig):
    """A room's own light, drawn from (seed, room)."""
    rng = np.random.default_rng(stable_key(cfg.seed, room, "light"))
    azimuth = math.radians(rng.uniform(0, 360))
    elevation = math.radians(rng.uniform(*cfg.elevation))
    direction = (math.cos(elevation) * math.sin(azimuth), math.sin(elevation), math.cos(elevation) * math.cos(azimuth))
    colour = kelvin_rgb(rng.uniform(*cfg.temperature))
    colour = colour * (1 - cfg.white_balance) + cfg.white_balance
    colour = colour / colour.max()
    intensity = rng.uniform(*cfg.intensity)
    ambient = rng.uniform(*cfg.ambient)
    return Light(direction, tuple(colour * intensity * (1 - ambient) * 1.1), tuple(colour * intensity * ambient))


def hsv_rgb(hue, saturation):
    return np.array(colorsys.hsv_to_rgb(hue % 1.0, saturation, 1.0))


def randomized_light(light: Light, rng, brightness, randomize_color, hue, saturation, synchronized):
    """THOR's RandomizeLighting on the room's light: each light's intensity multiplied by a factor from
    `brightness`, its colour (when randomize_color) replaced by HSV(hue, saturation, 1) drawn from the
    ranges; synchronized: one factor and one colour for both lights."""
    lo, hi = sorted(brightness)

    def one():
        return rng.uniform(lo, hi), hsv_rgb(rng.uniform(*hue), rng.uniform(*saturation))

    factor, colour = one()
    out = []
    for rgb in (np.array(light.key), np.array(light.ambient)):
        if not synchronized:
            factor, colour = one()
        level = rgb.max()
        out.append(tuple((colour * level if randomize_color else rgb) * factor))
    return Light(light.direction, out[0], out[1])


# ---------------------------------------------------------------------------------------------
# THOR 5.0's argument checks of RandomizeMaterials and RandomizeLighting (its documentation's arguments
# and defaults; the messages are those THOR's agent throws). A TypeError is an argument THOR cannot convert
# (its dispatcher answers InvalidArgument); a ValueError is an ArgumentException THOR's action throws.

MATERIAL_SET_ARGUMENTS = {"useTrainMaterials": "train", "useValMaterials": "val", "useTestMaterials": "test"}
THOR_ROOM_TYPES = {"kitchen", "livingroom", "bedroom", "bathroom", "robothor"}


def optional_bool(action, name):
    value = action.get(name)
    if value is not None and not isinstance(value, bool):
        raise TypeError(f"{action['action']}: {name} must be true, false or null, got {value!r}")
    return value


def materials_request(action, room):
    """(sets, room types, THOR's actionReturn) of a RandomizeMaterials action in FloorPlan `room`. Each
    use*Materials defaults to whether the room belongs to that set; passing False for the room's own set
    is THOR's exception (it guarantees every object at least one material)."""
    flags = {name: optional_bool(action, name) for name in MATERIAL_SET_ARGUMENTS}
    in_room_types = action.get("inRoomTypes")
    if in_room_types is not None and (not isinstance(in_room_types, (list, tuple))
                                      or not all(isinstance(t, str) for t in in_room_types)):
        raise TypeError(f"RandomizeMaterials: inRoomTypes must be a list of strings or null, got {in_room_types!r}")
    chosen = set()
    if in_room_types is not None:
        if not in_room_types:
            raise ValueError("inRoomTypes must have a non-zero length!")
        for name in in_room_types:
            if name.lower() not in THOR_ROOM_TYPES:
                raise ValueError(f"inRoomTypes contains unknown room type: {name}.\nValid room types include "
                                 '{"Bedroom", "Bathroom", "LivingRoom", "Kitchen", "RoboTHOR"}')
            chosen.add(name.lower())
        own_type = room_type(room)
        if own_type not in chosen:
            raise ValueError(f'inRoomTypes must include "{own_type}" inside of a {own_type} scene: FloorPlan{room}_physics.')
    own_set = room_set(room)
    own_name = next(n for n, s in MATERIAL_SET_ARGUMENTS.items() if s == own_set)
    if flags[own_name] is False:
        raise ValueError(f"Inside of RandomizeMaterials, cannot set {own_name}=false inside of a {own_set} scene.")
    use = {name: (s == own_set) if flags[name] is None else flags[name] for name, s in MATERIAL_SET_ARGUMENTS.items()}
    sets = tuple(s for name, s in MATERIAL_SET_ARGUMENTS.items() if use[name])
    room_types = frozenset(chosen & ALL_ROOM_TYPES) or ALL_ROOM_TYPES
    considered = sum(1 for m in MATERIALS if m.set in sets and m.rooms & room_types)
    result = {"chosenRoomTypes": sorted(chosen or THOR_ROOM_TYPES), **use, "totalMaterialsConsidered": considered}
    return sets, room_types, result


def unit_range(action, name, default, upper=1.0):
    """The numbers of a (min, max) range argument (THOR takes a float array), or `default`."""
    value = action.get(name)
    if value is None:
        return default
    if not isinstance(value, (list, tuple)) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                       for v in value):
        raise TypeError(f"RandomizeLighting: {name} must be a list of numbers, got {value!r}")
    return tuple(float(v) for v in value)


def lighting_request(action):
    """The checked arguments of a RandomizeLighting action (THOR's defaults: brightness (0.5, 1.5),
    randomizeColor True, hue (0, 1), saturation (0.5, 1), synchronized False)."""
    synchronized, randomize_color = optional_bool(action, "synchronized"), optional_bool(action, "randomizeColor")
    randomize_color = True if randomize_color is None else randomize_color
    if not randomize_color:
        for name in ("hue", "saturation"):
            if action.get(name) is not None:
                raise ValueError(f"Cannot pass in randomizeColor=False while also providing {name}={action[name]}.")
    brightness = unit_range(action, "brightness", (0.5, 1.5))
    hue, saturation = unit_range(action, "hue", (0.0, 1.0)), unit_range(action, "saturation", (0.5, 1.0))
    if any(len(r) != 2 for r in (brightness, hue, saturation)):
        raise ValueError("Ranges for hue, saturation, and brightness must each have 2 values. You gave "
                         f"saturation={list(saturation)}, hue={list(hue)}, brightness={list(brightness)}.")
    if brightness[0] < 0 or brightness[1] < 0:
        raise ValueError(f"Each brightness must be >= 0, not brightness={list(brightness)}.")
    if not all(0 <= v <= 1 for v in hue):
        raise ValueError(f"hue range must be in [0:1], not {list(hue)}")
    if not all(0 <= v <= 1 for v in saturation):
        raise ValueError(f"saturation range must be in [0:1], not {list(saturation)}")
    return dict(brightness=brightness, randomize_color=randomize_color, hue=hue, saturation=saturation,
                synchronized=bool(synchronized))
