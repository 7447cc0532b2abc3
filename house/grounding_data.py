"""Referring expressions for cross-modal grounding, generated as MoViLan generates its LingUNet data
(Sec. 5, "cross modal grounding"): a frame of a room, up to 3 of the objects its ground-truth
segmentation shows, named as the house names them, each related to the target by the relative position
of their centre points (left of / right of / above / below / next to / on / in), every word with the
slot label the language module gives it (MoViLan's conventions, as house/instructions.py writes them).

An expression is kept only when it picks out its target among the instances of the target's type in
view: every relation holds for the target, and for every other instance of that type at least one
relation clearly fails. Frames are drawn to show 2+ instances of one type often (the generator's random
placements put up to 3 of a pickupable type in a room), so the task is not solved by the type alone.

    from house import grounding_data
    for ex in grounding_data.examples("training", 100, seed=0): ...
"""
import random
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from house import config, instructions, samples, scene, tasks
from house.materials import DEFAULT_LOOK

STUFF = ("Floor", "Wall", "Ceiling")


@dataclass
class GroundingDataConfig:
    frames_per_layout: int = 16
    """Frames rendered per random placement of the room's objects."""
    min_pixels: int = 25
    """An instance with fewer pixels (at 300x300) is neither a candidate nor a landmark."""
    max_objects: int = 3
    """Objects per expression: the target and up to 2 landmarks (the paper: up to 3)."""
    margin: float = 8.0
    """Pixels by which a centre must clear a box edge for left / right / above / below to clearly fail."""
    near: float = 0.25
    """Metres between two boxes under which 'next to' holds."""
    far: float = 0.6
    """Metres between two boxes over which 'next to' clearly fails."""
    tries: int = 24
    """Random expressions tried per target before it is given up."""
    per_frame: int = 6
    """At most this many expressions per frame (ambiguous targets first)."""
    receptacle_p: float = 0.35
    """Chance that the first landmark is the receptacle the target rests on or in, when it is in view."""
    attribute_p: float = 0.15
    """Chance of an annotator's colour or size word before a name (noise the model must ignore)."""


class GroundingExample(NamedTuple):
    rgb: np.ndarray            # (H, W, 3) uint8
    depth: np.ndarray          # (H, W) float32 metres
    instances: np.ndarray      # (H, W) int32 anonymous instance id per pixel (0: nothing)
    instance_types: dict       # instance id -> objectType (Floor, Wall, Ceiling included)
    words: list                # the expression, one word per entry
    slots: list                # a MoViLan slot label per word
    target: int                # the instance id the expression refers to
    candidates: list           # instance ids of the target's type in view (the target among them)
    relations: list            # (relation, landmark type) per landmark, for pictures and tests
    room: int


class Instance(NamedTuple):
    entity: int                # the house's entity index
    type: str
    pixels: int
    box: tuple                 # (x0, x1, y0, y1) of its pixels
    centre: tuple              # (x, y) mean of its pixels
    lo: np.ndarray             # 3D box
    hi: np.ndarray
    parents: tuple             # objectIds of its receptacles
    object_id: str


RELATION_WORDS = {
    "left": ["to the left/rr of", "left/rr of", "on the left/rr of"],
    "right": ["to the right/rr of", "right/rr of", "on the right/rr of"],
    "above": ["above/rr", "over/rr"],
    "below": ["below/rr", "under/rr", "beneath/rr"],
    "next": ["next/rr to", "beside/rr", "by/rr", "near/rr"],
    "on": ["on/rr", "on top/rr of"],
    "in": ["in/rr", "inside/rr"],
}
RELATIONS = tuple(RELATION_WORDS)


def relation(rel, a: Instance, b: Instance, cfg: GroundingDataConfig) -> int:
    """+1 when `a rel b` holds, -1 when it clearly fails, 0 in between (a centre within the margin of
    b's edge, a gap between `near` and `far`). Image relations compare a's centre point with b's
    pixel box; 'next to' the gap between the 3D boxes; 'on' / 'in' the receptacle a rests on."""
    m = cfg.margin
    (x, y), (x0, x1, y0, y1) = a.centre, b.box
    if rel == "left":
        return 1 if x < x0 else -1 if x > x0 + m else 0
    if rel == "right":
        return 1 if x > x1 else -1 if x < x1 - m else 0
    if rel in ("above", "below"):
        over = x0 - 2 * m <= x <= x1 + 2 * m                 # roughly over / under b, not beside it
        clear_side = x < x0 - 4 * m or x > x1 + 4 * m
        if rel == "above":
            return 1 if y < y0 and over else -1 if y > y0 + m or clear_side else 0
        return 1 if y > y1 and over else -1 if y < y1 - m or clear_side else 0
    if rel == "next":
        gap = float(np.linalg.norm(np.maximum(0.0, np.maximum(a.lo - b.hi, b.lo - a.hi))))
        return 1 if gap < cfg.near else -1 if gap > cfg.far else 0
    inside = b.type in instructions.INSIDE
    if rel in ("on", "in") and (rel == "in") != inside:
        return -1                                             # 'on' a table, 'in' a fridge
    return 1 if b.object_id in a.parents else -1


def holds(rel, a: Instance, landmarks: list, cfg) -> int:
    """`a rel <a landmark of that type>`: +1 if it holds for one of them, -1 if it clearly fails for all."""
    r = [relation(rel, a, b, cfg) for b in landmarks]
    return 1 if 1 in r else -1 if all(v == -1 for v in r) else 0


def frame_instances(house, entity, cfg: GroundingDataConfig) -> list[Instance]:
    """The objects of a frame with at least min_pixels pixels (not Floor, Wall, Ceiling)."""
    n = len(house.objects)
    flat = entity.ravel()
    counts = np.bincount(flat, minlength=n + 3)
    order = np.argsort(flat, kind="stable")                   # pixels grouped by entity
    starts = np.concatenate([[0], np.cumsum(counts)])
    out = []
    for k in np.nonzero(counts[:n] >= cfg.min_pixels)[0]:
        o = house.objects[k]
        if o["objectType"] in STUFF:
            continue
        ys, xs = np.divmod(order[starts[k]:starts[k + 1]], entity.shape[1])
        lo, hi = scene.aabb(o)
        out.append(Instance(int(k), o["objectType"], int(counts[k]), (int(xs.min()), int(xs.max()), int(ys.min()), int(ys.max())),
                            (float(xs.mean()), float(ys.mean())), lo, hi, tuple(o.get("parentReceptacles") or ()), o["objectId"]))
    return out


def expression(rng, target: Instance, instances: list[Instance], cfg: GroundingDataConfig):
    """A random expression that picks out `target` among the instances of its type, as
    (labelled words, [(relation, landmark type)]), or None when none was found in cfg.tries."""
    rivals = [i for i in instances if i.type == target.type and i.entity != target.entity]
    names = set(instructions.NAMES.get(target.type, ()))
    by_type = {}
    for i in instances:                     # landmarks: other types, not called by the target's names
        if i.type != target.type and not names & set(instructions.NAMES.get(i.type, ())):
            by_type.setdefault(i.type, []).append(i)
    parents = sorted({i.type for i in instances if i.object_id in target.parents} & set(by_type))
    for _ in range(cfg.tries):
        n_landmarks = rng.randrange(0 if not rivals else 1, cfg.max_objects)
        kinds = rng.sample(sorted(by_type), min(n_landmarks, len(by_type)))
        if kinds and parents and parents[0] not in kinds and rng.random() < cfg.receptacle_p:
            kinds[0] = parents[0]               # what it rests on or in is a common landmark
        rels = []
        for kind in kinds:
            true = [r for r in RELATIONS if holds(r, target, by_type[kind], cfg) == 1]
            if not true:
                break
            rels.append((rng.choice(true), kind))
        else:
            if all(any(holds(r, o, by_type[k], cfg) == -1 for r, k in rels) for o in rivals):
                return phrase(rng, target.type, rels, cfg), rels
    return None


def phrase(rng, kind, rels, cfg: GroundingDataConfig):
    """'the mug to the left of the coffeemachine on the countertop', labelled word by word."""
    ctx = {}
    out = instructions.words("the {t}", t=instructions.name(rng, kind, "target_obj", ctx, cfg.attribute_p))
    for rel, landmark in rels:
        nb = instructions.name(rng, landmark, "refinement_obj", ctx, cfg.attribute_p)
        out += instructions.words(f"{rng.choice(RELATION_WORDS[rel])} the {{n}}", n=nb)
    return out


def examples(split: str, n: int, seed: int = 0, cfg: GroundingDataConfig = GroundingDataConfig(),
             size: int | None = None, look: str = DEFAULT_LOOK, randomize: bool = False):
    """Yield n GroundingExamples from frames of rooms(split): per layout a random room with the
    generator's random placement of its pickupable objects, then random reachable poses, headings and
    ALFRED horizons. Each frame gives up to cfg.per_frame expressions, targets with same-type rivals
    first. Frames are ALFRED's 300x300 (fov 60) unless `size` says otherwise (tests), in the house's
    `look` (`randomize`: each layout's look drawn anew, for training; house.samples.drawn_house)."""
    rng = random.Random(f"grounding:{split}:{seed}")
    camera = config.ALFRED_CAMERA
    numbers = config.rooms(split)
    gen = tasks.GeneratorConfig()
    horizons = [0, 15, 30, 30, 45, 60]
    scale = (size or camera.width) / camera.width
    cfg_px = GroundingDataConfig(**{**cfg.__dict__, "min_pixels": max(4, int(cfg.min_pixels * scale ** 2)),
                                    "margin": cfg.margin * scale})
    made = 0
    while made < n:
        room = numbers[rng.randrange(len(numbers))]
        _, objects = tasks.placed_objects(rng, room, gen)
        house = samples.drawn_house(room, objects, size, look, randomize, rng)
        for _ in range(cfg.frames_per_layout):
            if made >= n:
                return
            x, z = house.reachable[rng.randrange(len(house.reachable))]
            house.apply({"action": "TeleportFull", "x": float(x), "y": scene.AGENT_Y, "z": float(z),
                         "rotation": rng.choice([0, 90, 180, 270]), "horizon": rng.choice(horizons)})
            depth, entity, rgb = house.frames()
            instances = frame_instances(house, entity, cfg_px)
            if len(instances) < 2:
                continue
            types = [i.type for i in instances]
            ambiguous = [i for i in instances if types.count(i.type) > 1]
            single = [i for i in instances if types.count(i.type) == 1]
            rng.shuffle(ambiguous)
            rng.shuffle(single)
            ids, inst_types = anonymous_instances(rng, house, entity)
            kept = 0
            for target in ambiguous + single[:1]:
                if kept >= cfg.per_frame or made >= n:
                    break
                found = expression(rng, target, instances, cfg_px)
                if found is None:
                    continue
                labelled, rels = found
                cand = [int(ids[i.entity]) for i in instances if i.type == target.type]
                yield GroundingExample(rgb, depth, ids[entity], inst_types, [w for w, _ in labelled],
                                       [s for _, s in labelled], int(ids[target.entity]), cand, rels, room)
                kept += 1
                made += 1


def anonymous_instances(rng, house, entity):
    """A random instance id (1..) per entity index, as the simulator's anonymous ground-truth
    segmentation gives them, and id -> type; entities not in the frame keep id 0."""
    present = np.unique(entity)
    order = list(present)
    rng.shuffle(order)
    ids = np.zeros(len(house.objects) + 3, dtype=np.int32)
    types = {}
    names = [o["objectType"] for o in house.objects] + list(("Floor", "Ceiling", "Wall"))
    for new, k in enumerate(order, 1):
        ids[k] = new
        types[new] = names[k]
    return ids, types
