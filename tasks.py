"""The embedded benchmark: ALFRED-style episodes generated in the built-in house, with expert plans
and human-like, word-labelled instructions (issue 4).

ALFRED (Shridhar et al. 2020, askforalfred/alfred gen/) samples a task, re-places the room's
pickupable objects at random, plans with an expert and has people describe the plan. Here:
  1. sample_object_poses: every pickupable type of the room, 1-3 instances, each put at a random
     spot of a receptacle ALFRED allows for it (alfred.RECEPTACLE_OBJECTS), stored as ALFRED's
     scene.object_poses, so that alfred.restore_objects rebuilds exactly this state;
  2. sample_task: one of the 7 task types with ALFRED's constraints (HEATABLE, COOLABLE, ...);
  3. run_expert: the plan is *executed* in a sim.House while it is written: A* (planner.astar) to
     a pose from which the house shows the object visible within reach, then the interactions;
     a task the expert cannot finish is dropped and another one sampled;
  4. write_annotations: a task_desc and one high_desc per sub-goal, with a MoViLan slot label per
     word and an intent per sentence.

    python alfred.py generate --n 100 --split train --seed 0 --out gen_train.jsonl.gz
The instructions (step 4), their JointBERT export and realism figures are in instructions.py.
"""
import collections
import gzip
import io
import json
import random
import zlib
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

import alfred
import instructions
import planner
import sim


@dataclass
class GeneratorConfig:
    max_instances: int = 3        # ALFRED places up to 3 instances of a pickupable type
    extra_instance_p: float = 0.3  # chance of each further instance (1, then 2, then 3)
    sliced_p: float = 0.3          # share of sliceable-object tasks that slice it (ALFRED: ~25%)
    size: int = 300                # frame size the expert's visibility is checked at (= eval.py --expert)
    poses_tried: int = 12          # candidate poses screened per sub-goal location
    plans_tried: int = 4           # poses a sub-goal's interactions are tried from before the sample is dropped
    min_pixels: int = 4            # pixels of a target the expert's frame must show
    start_horizon: int = 30        # ALFRED's initial camera horizon
    annotations: int = 3           # turk_annotations.anns per episode (ALFRED has 3)
    max_tries: int = 40            # task samples per episode before giving up on a seed


# ---------------------------------------------------------------------------------------------
# Scenes and splits
def split_scenes(split):
    """ALFRED's 12 unseen scenes for 'unseen', the other 108 iTHOR rooms for 'train'."""
    numbers = [int(s[len("FloorPlan"):]) for s in sim.scene_names()]
    if split == "unseen":
        return [n for n in numbers if n in alfred.UNSEEN_SCENES]
    if split == "train":
        return [n for n in numbers if n not in alfred.UNSEEN_SCENES]
    raise ValueError(f"unknown split '{split}' (train or unseen)")


@lru_cache(maxsize=None)
def _scene(number):
    """The room's base objects and what placement needs, read once per scene."""
    name = f"FloorPlan{number}"
    base = sim.scene_objects(name)
    static = [o for o in base if not o.get("pickupable")]
    surfaces = {}
    for r in static:
        if r.get("receptacle") and r["objectType"] in alfred.RECEPTACLE_OBJECTS:
            boxes = sim.slab_columns(r, static) if r["objectType"] in sim.SLAB_TYPES else [sim.aabb(r)]
            surfaces[r["objectId"]] = [b for b in boxes if (b[1] - b[0])[[0, 2]].min() > 0.05]
    templates = {}
    for o in base:
        if o.get("pickupable"):
            templates.setdefault(o["objectType"], o)
    return base, static, surfaces, templates


def _coords(object_id):
    """ALFRED's planner coordinates of an object: type and position times 4 as x, x, z, z, y, y."""
    kind, p = alfred.parse_object_id(object_id)
    return [object_id.split("|")[0], [float(v) for v in (4 * p[0], 4 * p[0], 4 * p[2], 4 * p[2], 4 * p[1], 4 * p[1])]]


# ---------------------------------------------------------------------------------------------
# 1. Re-placing the pickupable objects (ALFRED's scene.object_poses)
def _spot(rng, template, surface, container):
    """A random box centre for `template` on (or, for a container, inside) a surface box."""
    lo, hi = surface
    t_lo, t_hi = sim.aabb(template)
    half = (t_hi - t_lo) / 2
    x = rng.uniform(lo[0] + half[0], hi[0] - half[0]) if hi[0] - lo[0] > 2 * half[0] else (lo[0] + hi[0]) / 2
    z = rng.uniform(lo[2] + half[2], hi[2] - half[2]) if hi[2] - lo[2] > 2 * half[2] else (lo[2] + hi[2]) / 2
    bottom = lo[1] + min(0.02, (hi[1] - lo[1]) / 4) if container else hi[1]
    return np.array([x, bottom + half[1] + 0.001, z])


def _overlaps(centre, half, boxes, margin=0.01):
    """Whether a box (centre, half size) overlaps any of `boxes`, a list of (lo, hi)."""
    if not boxes:
        return False
    lo, hi = np.array(boxes).transpose(1, 0, 2)  # (N, 3) each
    return bool((np.abs(centre - (lo + hi) / 2) < half + (hi - lo) / 2 + margin).all(1).any())


@lru_cache(maxsize=None)
def _options(number, kind):
    """The receptacles of room `number` that accept `kind` and that its template fits (fixed per room)."""
    _, static, surfaces, templates = _scene(number)
    by_id = {o["objectId"]: o for o in static}
    return [rid for rid in sorted(surfaces) if surfaces[rid]
            and kind in alfred.RECEPTACLE_OBJECTS[by_id[rid]["objectType"]] and sim.fits(templates[kind], by_id[rid])]


def sample_object_poses(rng, number, cfg):
    """ALFRED-style object_poses for room `number`: each pickupable type 1..max_instances times, each
    instance at a random free spot of a random receptacle that accepts it and that it fits; a type
    no receptacle takes keeps the room's own poses. Returns (poses, {pose index: receptacle id})."""
    base, static, surfaces, templates = _scene(number)
    by_id = {o["objectId"]: o for o in static}
    poses, where, taken = [], {}, []
    for kind in sorted(templates):
        template = templates[kind]
        name = f"{kind}_{zlib.crc32(kind.encode()):08x}"
        options = _options(number, kind)
        if not options:
            for o in base:
                if o["objectType"] == kind:
                    poses.append({"objectName": name, "position": dict(o["position"]), "rotation": dict(o["rotation"])})
            continue
        count = 1
        while count < cfg.max_instances and rng.random() < cfg.extra_instance_p:
            count += 1
        t_lo, t_hi = sim.aabb(template)
        half, offset = (t_hi - t_lo) / 2, sim.vec(template["position"]) - (t_lo + t_hi) / 2
        for _ in range(count):
            for _ in range(6):
                rid = rng.choice(options)
                container = by_id[rid]["objectType"] in sim.CONTAINER_TYPES
                centre = _spot(rng, template, rng.choice(surfaces[rid]), container)
                if not _overlaps(centre, half, taken):
                    taken.append((centre - half, centre + half))
                    where[len(poses)] = rid
                    position = centre + offset
                    poses.append({"objectName": name, "position": dict(zip("xyz", map(float, position))),
                                  "rotation": dict(template["rotation"])})
                    break
    return poses, where


def _episode(number, poses, high_pddl=(), toggles=(), dirty=False):
    scene = {"scene_num": number, "floor_plan": f"FloorPlan{number}", "object_poses": poses,
             "object_toggles": list(toggles), "dirty_and_empty": dirty}
    return alfred.Episode("", alfred.TASK_TYPES[0], {}, scene, {"high_pddl": list(high_pddl), "low_actions": []},
                          [], "", "generated")


def placed_objects(rng, number, cfg, toggles=(), dirty=False):
    """Sampled poses that alfred.restore_objects puts on the receptacles they were sampled on
    (an instance it would put elsewhere is dropped), with the restored objects."""
    poses, where = sample_object_poses(rng, number, cfg)
    base = _scene(number)[0]
    for _ in range(3):
        objects = alfred.restore_objects(_episode(number, poses, toggles=toggles, dirty=dirty), base)
        placed = objects[len(objects) - len(poses):]
        bad = {i for i, rid in where.items() if (placed[i].get("parentReceptacles") or [None])[0] != rid}
        if not bad:
            return poses, objects
        keep = [i for i in range(len(poses)) if i not in bad]
        where = {keep.index(i): rid for i, rid in where.items() if i not in bad}
        poses = [poses[i] for i in keep]
    return poses, objects


# ---------------------------------------------------------------------------------------------
# 2. Tasks (ALFRED's pddl_params, with the instances the expert will use)
@dataclass
class Task:
    task_type: str
    object_id: str
    parent_id: str = ""         # receptacle instance of parent_target
    toggle_id: str = ""         # lamp of look_at_obj_in_light
    mrecep_id: str = ""         # movable receptacle
    second_id: str = ""         # the second object of pick_two_obj_and_place
    appliance_id: str = ""      # Microwave / Fridge / SinkBasin of heat / cool / clean
    faucet_id: str = ""
    knife_id: str = ""          # set when the object is sliced first
    sliced: bool = False

    def pddl_params(self):
        kind = lambda i: i.split("|")[0] if i else ""
        return {"object_target": kind(self.object_id), "parent_target": kind(self.parent_id),
                "toggle_target": kind(self.toggle_id), "mrecep_target": kind(self.mrecep_id),
                "object_sliced": self.sliced}


def _accepts(receptacle, obj, sliced=False):
    kind = obj["objectType"] + ("Sliced" if sliced else "")
    return kind in alfred.RECEPTACLE_OBJECTS.get(receptacle["objectType"], ()) and sim.fits(obj, receptacle)


def _parent_type(obj, by_id):
    parents = obj.get("parentReceptacles") or []
    return by_id[parents[0]]["objectType"] if parents and parents[0] in by_id else ""


def sample_task(rng, task_type, objects, cfg, tries=8):
    """A Task of `task_type` on the restored `objects` (`tries` object draws), or None."""
    for _ in range(tries):
        task = _sample_task(rng, task_type, objects, cfg)
        if task is not None:
            return task
    return None


def _sample_task(rng, task_type, objects, cfg):
    """A Task of `task_type` on the restored `objects`, or None when the room has no instance of it.
    ALFRED's rules: the object can undergo the task's change; the parent (a fixed receptacle, not
    the one holding the object now) accepts it; a movable receptacle accepts the object and the
    parent accepts the movable receptacle; a sliced object needs a knife in the room."""
    by_id = {o["objectId"]: o for o in objects}
    pickup = [o for o in objects if o.get("pickupable") and o.get("parentReceptacles")]
    fixed = [o for o in objects if o.get("receptacle") and not o.get("pickupable")
             and o["objectType"] in alfred.RECEPTACLE_OBJECTS and o["objectType"] not in ("Microwave", "Toaster")]
    knives = [o for o in pickup if o["objectType"] in ("Knife", "ButterKnife")]
    first = lambda kind: next((o for o in objects if o["objectType"] == kind), None)
    sliced = task_type != "look_at_obj_in_light" and bool(knives) and rng.random() < cfg.sliced_p
    wants = {"pick_clean_then_place_in_recep": alfred.CLEANABLE, "pick_heat_then_place_in_recep": alfred.HEATABLE,
             "pick_cool_then_place_in_recep": alfred.COOLABLE}.get(task_type)
    chosen = [o for o in pickup if (not sliced or o["objectType"] in alfred.SLICEABLE - {"Egg"})
              and (wants is None or o["objectType"] + ("Sliced" if sliced else "") in wants)]
    if task_type == "pick_two_obj_and_place" and not sliced:
        count = collections.Counter(o["objectType"] for o in chosen)
        chosen = [o for o in chosen if count[o["objectType"]] >= 2]
    if not chosen:
        return None
    obj = rng.choice(chosen)
    task = Task(task_type, obj["objectId"], sliced=sliced, knife_id=rng.choice(knives)["objectId"] if sliced else "")
    if task_type == "look_at_obj_in_light":
        lamps = [o for o in objects if o["objectType"] in alfred.TOGGLEABLE]
        if not lamps:
            return None
        task.toggle_id = rng.choice(lamps)["objectId"]
        return task
    if wants is not None:
        kind = {alfred.CLEANABLE: "SinkBasin", alfred.HEATABLE: "Microwave", alfred.COOLABLE: "Fridge"}[wants]
        appliance = first(kind)
        if appliance is None or (kind == "SinkBasin" and first("Faucet") is None):
            return None
        if kind == "SinkBasin":  # the water of a faucet runs into the basin nearest to it (sim, ALFRED)
            faucet = rng.choice([o for o in objects if o["objectType"] == "Faucet"])
            appliance = sim.nearest_of_type(objects, "SinkBasin", faucet)
            task.faucet_id = faucet["objectId"]
        task.appliance_id = appliance["objectId"]
    if task_type == "pick_two_obj_and_place" and not sliced:
        task.second_id = rng.choice([o for o in chosen if o["objectType"] == obj["objectType"] and o is not obj])["objectId"]
    carried = obj
    if task_type == "pick_and_place_with_movable_recep":
        movables = [m for m in pickup if m["objectType"] in alfred.MOVABLE_RECEPTACLES and m is not obj
                    and _accepts(m, obj, sliced) and not (m.get("receptacleObjectIds"))]
        if not movables:
            return None
        carried = rng.choice(movables)
        task.mrecep_id = carried["objectId"]
    here = {_parent_type(obj, by_id), _parent_type(carried, by_id)} | ({_parent_type(by_id[task.second_id], by_id)} if task.second_id else set())
    parents = [r for r in fixed if r["objectType"] not in here and _accepts(r, carried, sliced and carried is obj)
               and not (task_type == "pick_two_obj_and_place" and not _accepts(r, obj))]
    if not parents:
        return None
    kinds = sorted({r["objectType"] for r in parents})
    kind = rng.choice(kinds)
    task.parent_id = rng.choice([r for r in parents if r["objectType"] == kind])["objectId"]
    return task


# ---------------------------------------------------------------------------------------------
# 3. The expert: executes every action in a sim.House as it writes the plan
NAV_DISCRETE = {"MoveAhead": "MoveAhead_25", "RotateLeft": "RotateLeft_90", "RotateRight": "RotateRight_90",
                "LookUp": "LookUp_15", "LookDown": "LookDown_15"}


class Expert:
    """Writes plan.high_pddl / plan.low_actions while acting in `house`. Actions are applied without
    rendering (A* keeps moves on reachable cells); a frame is rendered, at the house's own size, only
    when visibility matters: before an interaction, the house then holds the frame the replay will
    have at that moment, so what the expert sees is what `alfred.EpisodeEnv` will see. `notes` keep, per sub-goal, what the
    instruction writer needs (path, names, relations)."""

    def __init__(self, house, cfg):
        self.house, self.cfg = house, cfg
        self.high, self.low, self.notes = [], [], []
        self.state = alfred.TaskState()
        self.left_open = {}  # movable receptacle id -> the closed receptacle opened to put into it
        self.stale = True
        self.frame()

    def frame(self):
        """THOR metadata and entity index of the current frame, rendered when the state changed."""
        if self.stale:
            self.meta, self.index = planner.look(self.house)
            self.stale = False
        return self.meta

    # -- bookkeeping -----------------------------------------------------------------------------
    def pose(self):
        h = self.house
        return (int(round(h.position[0] / sim.GRID)), int(round(h.position[2] / sim.GRID))), int(h.rotation) % 360, int(round(h.horizon))

    def snapshot(self):
        h = self.house
        # The geometry's attributes are replaced, never changed in place, when objects move (refresh)
        # or are sliced (a new SceneGeometry): a shallow copy keeps what it drew from these objects.
        return (_copy_state(h.objects), h.held, h.position.copy(), h.rotation, h.horizon, len(self.high),
                len(self.low), len(self.notes), alfred._copy({k: sorted(v) for k, v in vars(self.state).items() if k != "held"}),
                dict(self.left_open), h.geometry, dict(vars(h.geometry)))

    def restore(self, snap):
        h = self.house
        objects, h.held, position, h.rotation, h.horizon, n_high, n_low, n_notes, sets, left_open, geometry, drawn = snap
        h.position = position.copy()
        h.objects[:] = _copy_state(objects)  # the snapshot may be restored again later
        h.geometry = geometry
        vars(geometry).update(drawn)  # as refresh() would recompute it from the restored objects
        del self.high[n_high:], self.low[n_low:], self.notes[n_notes:]
        self.state = alfred.TaskState(**{k: set(v) for k, v in sets.items()}, held=h.held)
        self.left_open = dict(left_open)
        self.stale = True

    def add_high(self, action, args, planner_action, note):
        self.high.append({"discrete_action": {"action": action, "args": args}, "high_idx": len(self.high),
                          "planner_action": dict(planner_action, action=planner_action.get("action", action))})
        self.notes.append(note)

    # -- acting ----------------------------------------------------------------------------------
    def move(self, name):
        api = {"action": name, "forceAction": True}
        if name == "MoveAhead":
            api["moveMagnitude"] = sim.GRID
        self.house.apply(api)
        self.low.append({"api_action": api, "discrete_action": {"action": NAV_DISCRETE[name], "args": {}},
                         "high_idx": len(self.high) - 1})

    def interact(self, api):
        """One interaction (api_action dict); False when the house refuses it."""
        self.frame()
        target = api.get("receptacleObjectId") or api["objectId"]
        k = next((j for j, o in enumerate(self.house.objects) if o["objectId"] == target), -1)
        rows, cols = np.nonzero(self.index == k)
        box = [int(cols.min()), int(rows.min()), int(cols.max()), int(rows.max())] if len(rows) else [0, 0, 0, 0]
        point = [int(cols.mean()), int(rows.mean())] if len(rows) else [0, 0]
        self.house.apply(api)
        self.stale = self.stale or not api["action"].startswith("Toggle")  # a switch moves no box
        if not self.house.last_success:
            return False
        alfred.record_state_change(self.state, api, self.house.objects)
        self.state.held = self.house.held
        self.low.append({"api_action": api, "discrete_action": {"action": api["action"], "args": {"bbox": box, "point": point}},
                         "high_idx": len(self.high) - 1})
        return True

    def obj(self, object_id):
        return self.house.object(object_id)

    def parent(self, object_id):
        parents = self.obj(object_id).get("parentReceptacles") or []
        return self.obj(parents[0]) if parents else None

    def closed(self, receptacle):
        return receptacle is not None and receptacle["objectType"] in sim.CLOSING_TYPES and not receptacle.get("isOpen")

    def holder(self, object_id):
        """The closed receptacle hiding a pickupable object (a fridge, or a drawer holding the mug
        a pen is in), or None: its receptacle chain up to the first piece of furniture."""
        if not self.obj(object_id).get("pickupable"):
            return None
        for pid in self.obj(object_id).get("parentReceptacles") or []:
            p = self.obj(pid)
            if self.closed(p):
                return p
            if not p.get("pickupable"):
                return None
        return None

    def look_target(self, object_id):
        """What the expert must see to start: a closed receptacle rather than what it hides."""
        p = self.holder(object_id)
        return p["objectId"] if p is not None else object_id

    # -- sub-goals -------------------------------------------------------------------------------
    def goto(self, target_id, plan, aim=None, also=(), accept=None):
        """GotoLocation to a pose from which `target_id` is visible, then the interaction sub-goals of
        `plan` (callables returning bool) from there. Candidate poses are tried cheapest first; a pose
        from which a later interaction fails is undone. Staying put is tried first when it works.
        `aim`: the object the poses must be near and face, when not the target (what a closed
        receptacle hides must be within reach once it is opened); `also`: objects the plan touches
        from the same pose, which must be visible there too (the faucet of a sink basin); `accept`: a
        further test of the house at a candidate pose (see reaches_after_put, sees_when_open)."""
        house = self.house
        snap = self.snapshot()
        origin = self.pose()
        k = next(j for j, o in enumerate(house.objects) if o["objectId"] == target_id)
        self.frame()
        stay = (target_id in house.visible_ids and int((self.index == k).sum()) >= self.cfg.min_pixels
                and all(i in house.visible_ids for i in also) and (accept is None or accept(house)))
        options = planner.interaction_poses(house, target_id, origin[:2], origin[2], self.cfg.poses_tried,
                                            self.cfg.min_pixels, aim=aim, also=also, accept=accept)
        failed = 0
        for n, (pose, meta, index) in enumerate(_chain([(origin, self.meta, self.index)] if stay else [], options)):
            if not (stay and n == 0):  # otherwise the agent already sees the target: no GotoLocation
                actions = planner.astar(house.reachable_cells, origin[:2], {pose[:2]})
                if actions is None:
                    continue
                house.position[0], house.position[2] = origin[0][0] * sim.GRID, origin[0][1] * sim.GRID
                house.rotation, house.horizon = float(origin[1]), float(origin[2])
                target = house.object(target_id)
                self.add_high("GotoLocation", [self.location_name(target)],
                              {"location": f"loc|{pose[0][0]}|{pose[0][1]}|{pose[1] // 90}|{pose[2]}"},
                              {"kind": "goto", "target": target["objectType"], "start": origin, "end": pose,
                               "outer": instructions.outer_kind(house, target) if target.get("pickupable") else "",
                               "centre": sim.vec(target["axisAlignedBoundingBox"]["center"]),
                               "actions": actions + planner.horizon_actions(origin[2], pose[2])})
                for name in self.notes[-1]["actions"]:
                    self.move(name)
                if self.pose() != pose:
                    raise RuntimeError(f"expert navigation ended at {self.pose()}, not {pose}")
                self.meta, self.index = meta, index  # the frame interaction_poses rendered from here
                self.stale = False
            if all(step() for step in plan):
                return True
            self.restore(snap)
            failed += 1
            if failed == self.cfg.plans_tried:
                break  # what failed from this many poses (a flat thing deep in a drawer) rarely works from the next
        return False

    def sees_when_open(self, object_id):
        """A test for candidate poses: the house would show `object_id` once the closed receptacle
        hiding it is opened (OpenObject from the pose changes only that receptacle's drawn boxes, so
        the geometry is opened once and swapped in per pose)."""
        house, holder = self.house, self.holder(object_id)
        if holder is None:
            return None
        closed = dict(vars(house.geometry))
        holder["isOpen"], holder["openness"] = True, 1.0
        house.geometry.refresh()
        opened = dict(vars(house.geometry))
        holder["isOpen"], holder["openness"] = False, 0.0
        vars(house.geometry).update(closed)

        def accept(h):
            vars(h.geometry).update(opened)
            try:
                return h.sees(object_id, self.cfg.min_pixels)
            finally:
                vars(h.geometry).update(closed)
        return accept

    def reaches_after_put(self, receptacle_id):
        """A test for candidate poses: the held object, put in `receptacle_id` from the pose (at the
        spot sim.place_spot picks for that view), is within reach to be picked up again."""
        def accept(h):
            held, r = h.object(h.held), h.object(receptacle_id)
            spot = sim.place_spot(h.objects, held, r, h.eye(), h.rotation, h.horizon, h.camera)
            lo, hi = sim.aabb(held)
            eye = h.eye()[[0, 2]]
            nearest = np.clip(eye, (spot - (hi - lo) / 2)[[0, 2]], (spot + (hi - lo) / 2)[[0, 2]])
            return float(np.hypot(*(nearest - eye))) <= h.visibility_distance
        return accept

    def location_name(self, target):
        """ALFRED's GotoLocation argument: the receptacle an object lies in, else the object."""
        p = self.parent(target["objectId"]) if target.get("pickupable") else None
        while p is not None and p.get("pickupable") and self.parent(p["objectId"]) is not None:
            p = self.parent(p["objectId"])
        return (p or target)["objectType"].lower()

    def _high(self, action, args, object_id, note, receptacle_id=None, **extra):
        planner_action = {"action": action, "objectId": object_id, "coordinateObjectId": _coords(object_id),
                          "forceVisible": True, **extra}
        if receptacle_id:
            planner_action["coordinateReceptacleObjectId"] = _coords(receptacle_id)
        self.add_high(action, args, planner_action, note)

    def _open(self, r):
        return not self.closed(r) or self.interact({"action": "OpenObject", "objectId": r["objectId"]})

    def _close(self, r, opened):
        return not opened or self.interact({"action": "CloseObject", "objectId": r["objectId"]})

    def pickup(self, object_id):
        """PickupObject: opens the closed receptacle hiding the object first and closes it after,
        also one the expert opened for the preceding PutObject (ALFRED: Open, Put | Pickup, Close)."""
        p = self.parent(object_id)
        hidden = self.holder(object_id)
        left_open = self.left_open.pop(object_id, None)
        note = {"kind": "pickup", "object": _kind(object_id), "from": (hidden or p)["objectType"] if p else "",
                "opened": hidden is not None, "relation": instructions.relation(self.house, object_id, self.frame())}
        self._high("PickupObject", [_kind(object_id).lower()], object_id, note, p["objectId"] if p else None)
        shut = hidden or (self.obj(left_open) if left_open else None)
        return ((hidden is None or self._open(hidden)) and self.interact({"action": "PickupObject", "objectId": object_id})
                and (shut is None or self._close(shut, True)))

    def put(self, receptacle_id):
        held = self.house.held
        r = self.obj(receptacle_id)
        outer = self.holder(receptacle_id)  # a movable receptacle inside a closed cabinet
        note = {"kind": "put", "object": _kind(held), "to": r["objectType"], "opened": self.closed(r)}
        self._high("PutObject", [_kind(held).lower(), r["objectType"].lower()], held, note, receptacle_id,
                   receptacleObjectId=receptacle_id)
        if outer is not None:
            if not self._open(outer):
                return False
            self.left_open[receptacle_id] = outer["objectId"]
        opened = note["opened"]
        return (self._open(r) and self.interact({"action": "PutObject", "forceAction": True, "objectId": held,
                                                  "placeStationary": True, "receptacleObjectId": receptacle_id})
                and self._close(r, opened))

    def change(self, kind, appliance_id, faucet_id=""):
        """HeatObject / CoolObject / CleanObject: ALFRED's action sequences (gen/planner)."""
        held = self.house.held
        a = self.obj(appliance_id)
        self._high(kind, [_kind(held).lower()], appliance_id, {"kind": kind, "object": _kind(held), "appliance": a["objectType"]})
        put = {"action": "PutObject", "forceAction": True, "objectId": held, "placeStationary": True,
               "receptacleObjectId": appliance_id}
        take = {"action": "PickupObject", "objectId": held}
        if kind == "CleanObject":
            steps = [put, {"action": "ToggleObjectOn", "objectId": faucet_id},
                     {"action": "ToggleObjectOff", "objectId": faucet_id}, take]
            return all(self.interact(s) for s in steps)
        opened = self.closed(a)
        if not self._open(a) or not self.interact(put):
            return False
        middle = [{"action": "CloseObject", "objectId": appliance_id}]
        if kind == "HeatObject":
            middle += [{"action": "ToggleObjectOn", "objectId": appliance_id},
                       {"action": "ToggleObjectOff", "objectId": appliance_id}]
        steps = middle + [{"action": "OpenObject", "objectId": appliance_id}, take]
        return all(self.interact(s) for s in steps) and self._close(a, opened)

    def slice(self, object_id):
        self._high("SliceObject", [_kind(object_id).lower()], object_id, {"kind": "slice", "object": _kind(object_id),
                   "tool": _kind(self.house.held), "on": instructions.outer_kind(self.house, self.obj(object_id))})
        return self.interact({"action": "SliceObject", "objectId": object_id})

    def toggle(self, object_id):
        self._high("ToggleObject", [_kind(object_id).lower()], object_id, {"kind": "toggle", "object": _kind(object_id),
                   "held": _kind(self.house.held) if self.house.held else ""},
                   object_id)
        return self.interact({"action": "ToggleObjectOn", "objectId": object_id})

    def end(self):
        self.add_high("NoOp", [], {"action": "End", "value": 1}, {"kind": "end"})


def _copy_state(objects):
    """A copy of the objects deep enough for what sim.House changes: top-level keys, the position
    and box-centre dicts (moved in place) and the receptacle lists; the rest is shared."""
    out = []
    for o in objects:
        c = dict(o)
        c["position"] = dict(o["position"])
        box = o["axisAlignedBoundingBox"]
        c["axisAlignedBoundingBox"] = dict(box, center=dict(box["center"]))
        for key in ("parentReceptacles", "receptacleObjectIds"):
            if o.get(key) is not None:
                c[key] = list(o[key])
        out.append(c)
    return out


def _chain(first, rest):
    yield from first
    yield from rest


def _kind(object_id):
    """The type of an objectId, pieces included ('Apple|..|AppleSliced_2' -> AppleSliced)."""
    return alfred.parse_object_id(object_id)[0]


def knife_place(ex, object_id):
    """Where the expert sets the knife down after slicing: the sliced object's receptacle when it
    takes knives, else the nearest table or counter that does."""
    knife = ex.obj(ex.house.held)
    p = ex.parent(object_id)
    if p is not None and not p.get("pickupable") and not ex.closed(p) and _accepts(p, knife):
        return p["objectId"], True
    where = sim.vec(ex.obj(object_id)["position"])
    spots = [o for o in ex.house.objects if o["objectType"] in ("CounterTop", "DiningTable", "SideTable", "Desk",
                                                                 "CoffeeTable") and _accepts(o, knife)]
    if not spots:
        return None, False
    best = min(spots, key=lambda o: float(np.linalg.norm(sim.vec(o["position"]) - where)))
    return best["objectId"], False


def visible_piece(ex, object_id, skip=()):
    pieces = [o["objectId"] for o in ex.house.objects if o["objectId"].startswith(object_id + "|")
              and o["objectId"] not in skip]
    seen = [p for p in pieces if p in ex.house.visible_ids]
    return (seen or pieces or [None])[0]


def run_expert(ex, task):
    """Plan and act a Task to its end, ALFRED's sub-goal order per type; False when it fails."""
    obj, go = task.object_id, ex.goto
    if task.sliced:
        if not go(ex.look_target(task.knife_id), [lambda: ex.pickup(task.knife_id)], aim=task.knife_id,
                  accept=ex.sees_when_open(task.knife_id)):
            return False
        spot, here = knife_place(ex, obj)
        if spot is None:
            return False
        if here:
            plan = [lambda: ex.slice(obj), lambda: ex.put(spot), lambda: ex.pickup(visible_piece(ex, obj))]
            if not go(obj, plan):
                return False
        elif not (go(obj, [lambda: ex.slice(obj)]) and go(spot, [lambda: ex.put(spot)])
                  and go(visible_piece(ex, obj), [lambda: ex.pickup(visible_piece(ex, obj))])):
            return False
        obj = ex.house.held
    elif not go(ex.look_target(obj), [lambda: ex.pickup(obj)], aim=obj, accept=ex.sees_when_open(obj)):
        return False
    kind = task.task_type
    if kind == "look_at_obj_in_light":
        ok = go(task.toggle_id, [lambda: ex.toggle(task.toggle_id)])
    elif kind == "pick_and_place_with_movable_recep":
        ok = (go(ex.look_target(task.mrecep_id), [lambda: ex.put(task.mrecep_id), lambda: ex.pickup(task.mrecep_id)],
                 aim=task.mrecep_id, accept=ex.sees_when_open(task.mrecep_id))
              and go(task.parent_id, [lambda: ex.put(task.parent_id)]))
    else:
        if kind in ("pick_clean_then_place_in_recep", "pick_heat_then_place_in_recep", "pick_cool_then_place_in_recep"):
            change = {"pick_clean_then_place_in_recep": "CleanObject", "pick_heat_then_place_in_recep": "HeatObject",
                      "pick_cool_then_place_in_recep": "CoolObject"}[kind]
            if not go(task.appliance_id, [lambda: ex.change(change, task.appliance_id, task.faucet_id)],
                      also=(task.faucet_id,) if task.faucet_id else (), accept=ex.reaches_after_put(task.appliance_id)):
                return False
        ok = go(task.parent_id, [lambda: ex.put(task.parent_id)])
        if ok and kind == "pick_two_obj_and_place":
            second = task.second_id or visible_piece(ex, task.object_id, skip={obj})
            if task.sliced:
                ok = go(second, [lambda: ex.pickup(second)])
            else:
                ok = go(ex.look_target(second), [lambda: ex.pickup(second)], aim=second,
                        accept=ex.sees_when_open(second))
            ok = ok and go(task.parent_id, [lambda: ex.put(task.parent_id)])
    if ok:
        ex.end()
    return ok


# ---------------------------------------------------------------------------------------------
# Episodes: sample, execute, check, describe
def toggles_for(objects):
    """object_toggles: lamps, microwaves and faucets start switched off."""
    kinds = sorted({o["objectType"] for o in objects if o.get("toggleable")
                    and o["objectType"] in ("DeskLamp", "FloorLamp", "Microwave", "Faucet")})
    return [{"objectType": k, "isOn": False} for k in kinds]


def generate_episode(rng, number, task_type, cfg, index=0, seed=0):
    """One traj_data record of `task_type` in room `number`, or None when this sample fails."""
    dirty = task_type == "pick_clean_then_place_in_recep"
    toggles = toggles_for(_scene(number)[1])
    poses, objects = placed_objects(rng, number, cfg, toggles, dirty)
    task = sample_task(rng, task_type, objects, cfg)
    if task is None:
        return None
    start = _state_key(objects)
    house = sim.House(f"FloorPlan{number}", cfg.size, cfg.size, objects=objects)
    cells = sorted(house.reachable_cells)
    cell = cells[rng.randrange(len(cells))]
    init = {"action": "TeleportFull", "horizon": cfg.start_horizon, "rotateOnTeleport": True,
            "rotation": rng.choice([0, 90, 180, 270]), "x": cell[0] * sim.GRID, "y": sim.AGENT_Y, "z": cell[1] * sim.GRID}
    house.apply(init)
    ex = Expert(house, cfg)
    if not run_expert(ex, task):
        return None
    p = task.pddl_params()
    record = {
        "task_id": f"trial_G{seed:08d}_{index:06d}",
        "task_type": task_type,
        "pddl_params": p,
        "scene": {"dirty_and_empty": dirty, "floor_plan": f"FloorPlan{number}", "init_action": init,
                  "object_poses": poses, "object_toggles": toggles, "random_seed": rng.getrandbits(31),
                  "scene_num": number},
        "plan": {"high_pddl": ex.high, "low_actions": ex.low},
        "turk_annotations": {"anns": []},
    }
    final = alfred.episode_from_record(record, "generated")
    seen = ex.house.visible_ids  # still the frame after the last action: a switch moves nothing
    objects = [dict(o, visible=o["objectId"] in seen) for o in ex.house.objects]
    satisfied, total = alfred.goal_conditions(final, objects, ex.state)
    if satisfied != total:
        return None
    if _state_key(alfred.restore_objects(final, _scene(number)[0])) != start:
        return None  # the plan's receptacle coordinates would restore another state
    record["turk_annotations"] = {"anns": [instructions.annotate(rng, record, ex.notes) for _ in range(cfg.annotations)]}
    parts = [p["object_target"] + ("Sliced" if p["object_sliced"] else ""), p["mrecep_target"] or "None",
             p["parent_target"] or p["toggle_target"] or "None", str(number)]
    record["path"] = f"{task_type}-{'-'.join(parts)}/{record['task_id']}"
    return record


def _state_key(objects):
    """What must round-trip through the record: every objectId and where it lies."""
    return [(o["objectId"], tuple(o.get("parentReceptacles") or ())) for o in objects]


def generate(n, split, seed, cfg=None, log=None):
    """n records for a split, deterministic in (n, split, seed): episode i draws from its own
    random stream, its task type cycles through the 7 types and its room is drawn among the
    split's rooms that can hold that type (retries stay in that room for 3 samples,
    then draw rooms again). Episodes are generated room by room (the house caches rooms) and
    returned in index order; an episode that fails max_tries times is left out."""
    cfg = cfg or GeneratorConfig()
    scenes = split_scenes(split)
    jobs = []
    for i in range(n):
        rng = random.Random(f"{seed}:{split}:{i}")
        task_type = alfred.TASK_TYPES[i % len(alfred.TASK_TYPES)]
        options = [s for s in scenes if possible(task_type, s)]
        jobs.append((rng.choice(options), i, rng, task_type, options))
    records = {}
    for done, (room, i, rng, task_type, options) in enumerate(sorted(jobs, key=lambda j: j[:2])):
        for attempt in range(cfg.max_tries):
            number = room if attempt < 3 else rng.choice(options)
            record = generate_episode(rng, number, task_type, cfg, index=i, seed=seed)
            if record is not None:
                records[i] = record
                break
        if log is not None and (done + 1) % 50 == 0:
            print(f"  {done + 1}/{n} episodes", file=log, flush=True)
    return [records[i] for i in sorted(records)]


@lru_cache(maxsize=None)
def possible(task_type, number):
    """Whether a room has the fixtures a task type needs (microwave, fridge, sink, lamp), by the
    object types alfworld lists for it (FloorPlanN-objects.json; cheaper than loading the room)."""
    path = sim.package_dir("alfworld") / "gen" / "layouts" / f"FloorPlan{number}-objects.json"
    kinds = set(json.loads(path.read_text()))
    need = {"pick_heat_then_place_in_recep": {"Microwave"}, "pick_cool_then_place_in_recep": {"Fridge"},
            "pick_clean_then_place_in_recep": {"SinkBasin", "Faucet"}}.get(task_type, set())
    if task_type == "look_at_obj_in_light":
        return bool(kinds & alfred.TOGGLEABLE)
    if task_type == "pick_and_place_with_movable_recep":
        return bool(kinds & alfred.MOVABLE_RECEPTACLES)
    return need <= kinds


def write_jsonl_gz(records, path):
    """Byte-identical for identical records: sorted keys, no gzip timestamp or file name."""
    buffer = io.BytesIO()
    with gzip.GzipFile(filename="", mode="wb", fileobj=buffer, mtime=0) as f:
        for r in records:
            f.write((json.dumps(r, sort_keys=True) + "\n").encode())
    Path(path).write_bytes(buffer.getvalue())
