"""Ground-truth samples of the built-in house, drawn the same way for training (train.py, in
rooms('training')) and for scoring (eval.py, in the dev and unseen rooms):

    perception_frames   frames at random reachable poses (or aimed at small objects) with the
                        generator's random object placements: RGB, depth and the true entity per pixel
    appearance_jitter   per-instance and per-frame colour changes, so that colour alone never names a class
    map_samples         4-view panoramas at random poses with the true egocentric map and a target type
    map_arrays          map_samples of the training rooms stacked into arrays and cached (train.py gcn)

The agent's own code never runs here: map_samples is handed the agent's projection as a function.
"""
import math
import random
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from house import maps, scene, sim, tasks
from house.cli import atomic_write
from house.config import ALFRED_CAMERA, rooms
from house.materials import DEFAULT_LOOK, LookConfig


# ---------------------------------------------------------------------------------------------
# Perception: the segmentation U-Net's classes, its frames, and appearance jitter
def segmentation_classes() -> tuple:
    """The U-Net's classes: every object type of the 120 rooms, the pieces slicing makes, Floor,
    Wall and Ceiling (the renderer's planes and wall boxes), sorted; and the pickupable ones."""
    objects = [o for name in scene.scene_names() for o in scene.scene_objects(name)]
    sliced = {("EggCracked" if o["objectType"] == "Egg" else o["objectType"] + "Sliced")
              for o in objects if o.get("sliceable")}
    types = {o["objectType"] for o in objects} | sliced | {"Floor", "Wall", "Ceiling"}
    small = {o["objectType"] for o in objects if o.get("pickupable")} | sliced
    return tuple(sorted(types)), tuple(sorted(small))


class PerceptionFrame(NamedTuple):
    rgb: np.ndarray            # (H, W, 3) uint8
    depth: np.ndarray          # (H, W) float32 metres
    entity: np.ndarray         # (H, W) int32: the house's entity per pixel (object, floor, ceiling, walls)
    entity_types: list         # entity index -> objectType ("Floor", "Ceiling", "Wall" for the planes)
    visible: np.ndarray        # entity indices THOR calls visible (within 1.5 m) in this frame
    room: int


def perception_frames(split: str, n: int, seed: int, frames_per_layout: int = 6, size: int | None = None,
                      aim_p: float = 0.0, look: str = DEFAULT_LOOK, randomize: bool = False):
    """Yield n PerceptionFrames from rooms(split): per layout a random room, the generator's
    random placement of the pickupable objects (tasks.placed_objects), then frames_per_layout
    random reachable positions, headings (0/90/180/270) and ALFRED horizons (-30..60 by 15).
    With probability aim_p (training only; 0 for the evaluation) a frame is aimed at a random
    pickupable object instead: from a reachable position 0.5-1.5 m away, the heading and horizon
    nearest to it (random poses mostly face walls and show few small objects).
    Frames are ALFRED's (300x300, fov 60) unless `size` says otherwise (tests), in the house's `look`,
    with `randomize` each layout's look drawn anew (drawn_house)."""
    rng = random.Random(f"perception:{split}:{seed}")
    numbers = rooms(split)
    cfg = tasks.GeneratorConfig()
    horizons = [h for h in range(-30, 61, int(ALFRED_CAMERA.look_step))]
    made = 0
    while made < n:
        room = numbers[rng.randrange(len(numbers))]
        _, objects = tasks.placed_objects(rng, room, cfg)
        house = drawn_house(room, objects, size, look, randomize, rng)
        types = [o["objectType"] for o in house.objects] + ["Floor", "Ceiling", "Wall"]
        small = [o["position"] for o in house.objects if o.get("pickupable")]
        for _ in range(min(frames_per_layout, n - made)):
            x, z = house.reachable[rng.randrange(len(house.reachable))]
            rotation, horizon = rng.choice([0, 90, 180, 270]), rng.choice(horizons)
            if aim_p and small and rng.random() < aim_p:
                x, z, rotation, horizon = aimed_pose(house.reachable, small[rng.randrange(len(small))],
                                                     scene.AGENT_Y + house.camera_height, horizons, rng)
            house.apply({"action": "TeleportFull", "x": float(x), "y": scene.AGENT_Y, "z": float(z),
                         "rotation": rotation, "horizon": horizon})
            depth, entity, rgb = house.frames()
            near = house.visibility(entity, depth)
            yield PerceptionFrame(rgb, depth, entity.astype(np.int32), types, np.nonzero(near > 0)[0], room)
            made += 1


def drawn_house(room: int, objects, size, look: str, randomize: bool, rng):
    """An ALFRED-camera house of one layout in the house's `look`. With `randomize` (training frames of
    the varied look), its look is drawn anew (its own LookConfig seed from `rng`), then THOR's
    RandomizeMaterials over the training rooms' materials and RandomizeLighting: a network must not
    learn one room's colours as its types."""
    house = sim.alfred_house(f"FloorPlan{room}", objects=objects, size=size, look=look,
                             look_config=LookConfig(seed=rng.randrange(2 ** 31)) if randomize else LookConfig())
    if randomize:
        house.apply({"action": "RandomizeMaterials", "useTrainMaterials": True})
        house.apply({"action": "RandomizeLighting", "brightness": [0.6, 1.4], "saturation": [0.0, 0.4]})
    return house


def aimed_pose(reachable, target: dict, eye_y: float, horizons: list, rng):
    """A reachable (x, z) 0.5-1.5 m from `target` (a position {x, y, z}; the nearest 8 positions if
    none is), the heading of 0/90/180/270 nearest to the target's bearing and the horizon of
    `horizons` nearest to its elevation: (x, z, rotation, horizon)."""
    dx, dz = target["x"] - reachable[:, 0], target["z"] - reachable[:, 1]
    dist = np.hypot(dx, dz)
    near = np.nonzero((dist >= 0.5) & (dist <= 1.5))[0]
    if not len(near):
        near = np.argsort(dist)[:8]
    i = int(near[rng.randrange(len(near))])
    bearing = math.degrees(math.atan2(dx[i], dz[i]))                  # 0 looks along +z, 90 along +x
    pitch = math.degrees(math.atan2(eye_y - target["y"], max(dist[i], 1e-3)))  # positive looks down
    horizon = min(horizons, key=lambda h: abs(h - pitch))
    return float(reachable[i, 0]), float(reachable[i, 1]), int(round(bearing / 90.0)) % 4 * 90, horizon


@dataclass
class JitterConfig:
    """Appearance jitter (ours): the house colours each type from a palette, so colour alone
    nearly names the class; jittered frames make the model use shape and context."""
    hue: float = 30.0
    """Per instance: hue rotated by up to +-hue degrees (about the grey axis)."""
    instance_brightness: float = 0.15
    """Per instance: brightness scaled by 1 +- this."""
    contrast: float = 0.25
    """Per frame: contrast scaled by 1 +- this about the frame's mean."""
    brightness: float = 20.0
    """Per frame: up to +-this added to every channel (0..255)."""
    noise: float = 6.0
    """Per frame: Gaussian pixel noise with a standard deviation drawn from [0, noise]."""


def appearance_jitter(rgb, entity, rng, cfg: JitterConfig = JitterConfig()):
    """(H, W, 3) uint8 -> jittered (H, W, 3) uint8; `entity` (H, W) says which pixels are one
    instance; rng: numpy Generator. One 3x3 colour matrix per instance, gathered per pixel."""
    k = int(entity.max()) + 1
    theta = np.radians(rng.uniform(-cfg.hue, cfg.hue, k))
    cos, sin = np.cos(theta)[:, None, None], np.sin(theta)[:, None, None]
    skew = np.array([[0, -1, 1], [1, 0, -1], [-1, 1, 0]]) / np.sqrt(3)
    rot = cos * np.eye(3) + (1 - cos) / 3 * np.ones((3, 3)) + sin * skew        # (K, 3, 3)
    rot *= 1 + rng.uniform(-cfg.instance_brightness, cfg.instance_brightness, k)[:, None, None]
    x = np.einsum("hwij,hwj->hwi", rot.astype(np.float32)[entity], rgb.astype(np.float32))
    mean = x.mean()
    x = (x - mean) * (1 + rng.uniform(-cfg.contrast, cfg.contrast)) + mean
    x += rng.uniform(-cfg.brightness, cfg.brightness)
    x += rng.normal(0.0, rng.uniform(0, cfg.noise), x.shape)
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)


def class_labels(frame: PerceptionFrame, classes: tuple):
    """(H, W) int64 class ids of a frame (its entities' types looked up in `classes`)."""
    lookup = np.array([classes.index(t) for t in frame.entity_types], dtype=np.int64)
    return lookup[frame.entity]


# ---------------------------------------------------------------------------------------------
# Mapping: panoramas and the true map around the agent
def mapping_target(rng, kinds, size_groups):
    """A navigation target present in the room: a size group first (uniformly among those with a
    type here), then a type of it. `size_groups`: group -> types. Returns (type, group) or None."""
    groups = {g: [t for t in types if t in kinds] for g, types in size_groups.items()}
    groups = {g: ts for g, ts in groups.items() if ts}
    if not groups:
        return None
    group = sorted(groups)[rng.integers(len(groups))]
    return groups[group][rng.integers(len(groups[group]))], group


def map_samples(split, n, seed, size, size_groups, project, placements=False, horizons=(30.0,), progress=None,
                keep_views=0, look=DEFAULT_LOOK):
    """n (projection, true map) pairs at random reachable poses of the rooms of `split` (a
    house.config split name), one 4-view panorama each, on an s x s window (`size`). Yields dicts with
    p (s, s, C), truth (s, s), target, group, room, pose. `project(views, target_type)` is the agent's
    projection of a panorama (mapping.project_panorama); `size_groups` (group -> types) picks the
    targets (mapping_target). `placements`: re-place the pickupable objects per room (the generator's
    object placements) rather than the room's own. The first `keep_views` samples also keep their
    views (with RGB), for pictures. `horizons`: a panorama at each (4 views apiece), all averaged
    into one projection. `look`: the house's (the varied one changes the shapes inside the boxes, so the
    depth the projection reads; the true map stays the boxes' footprints)."""
    numbers = rooms(split)
    rng = np.random.default_rng(seed)
    per_room = [n // len(numbers) + (1 if i < n % len(numbers) else 0) for i in range(len(numbers))]
    done, t0 = 0, time.perf_counter()
    for number, count in zip(rng.permutation(numbers), per_room):
        if count == 0:
            continue
        objects = None
        if placements:
            _, objects = tasks.placed_objects(random.Random(f"map:{seed}:{number}"), int(number), tasks.GeneratorConfig())
        house = sim.alfred_house(f"FloorPlan{number}", objects=objects, look=look)
        kinds = {o["objectType"] for o in house.objects}
        for _ in range(count):
            choice = mapping_target(rng, kinds, size_groups)
            if choice is None:
                break
            x, z = house.reachable[rng.integers(len(house.reachable))]
            pose = (float(x), float(z), float(90 * rng.integers(4)))
            views = [v for h in horizons for v in maps.panorama(house, pose, h, rgb=done < keep_views)]
            yield {"p": project(views, choice[0]),
                   "truth": maps.true_map(house, pose, choice[0], size),
                   "target": choice[0], "group": choice[1], "room": int(number), "pose": pose,
                   **({"views": views} if done < keep_views else {})}
            done += 1
            if progress and (done % progress == 0 or done == n):
                print(f"  {done}/{n} panoramas ({time.perf_counter() - t0:.0f} s)", flush=True)


def map_arrays(path, n, seed, size, size_groups, project, channels: int, look: str = DEFAULT_LOOK) -> dict:
    """n map_samples of rooms('training') as arrays, the GCN's training data, cached in the .npz at `path`:
    p (n, s, s, C) float16, truth (n, s, s) int8, group (n,) int8 (0 big, 1 medium, 2 small), room (n,) int16.
    A cache whose projection has other than `channels` channels (an older projection) is rendered again."""
    if path.exists():
        data = dict(np.load(path))
        if data["p"].shape[-1] == channels:
            print(f"data: {len(data['p'])} cached panoramas from {path}", flush=True)
            return data
    print(f"data: rendering {n} panoramas in the training rooms -> {path}", flush=True)
    rows = list(map_samples("training", n, seed, size, size_groups, project, progress=max(n // 10, 1), look=look))
    groups = {"big": 0, "medium": 1, "small": 2}
    data = {"p": np.stack([r["p"] for r in rows]).astype(np.float16),
            "truth": np.stack([r["truth"] for r in rows]).astype(np.int8),
            "group": np.array([groups[r["group"]] for r in rows], dtype=np.int8),
            "room": np.array([r["room"] for r in rows], dtype=np.int16)}
    def save(tmp):
        with open(tmp, "wb") as f:   # a file object: np.savez would append ".npz" to a path
            np.savez(f, **data)
    atomic_write(path, save)
    return data
