"""ALFRED episodes: loading `traj_data.json` records, restoring an episode's objects, goal
conditions and the benchmark's metrics, written from the facts of ALFRED's public code
(askforalfred/alfred: gen/constants.py, env/thor_env.py, env/tasks.py, models/eval/eval_task.py).

    episodes, skipped = load_episodes("../shared/data/alfred/valid_seen.jsonl.gz")
    objects = restore_objects(episode, base_objects)          # base_objects: the room's THOR metadata
    satisfied, total = goal_conditions(episode, objects, TaskState(held="Apple|+00.10|+00.95|-01.20"))
    summary = summarize([episode_record(episode, satisfied, total, agent_steps=57), ...])

Plain Python and numpy on THOR-style metadata dicts; no simulator is needed here.
`python alfred.py check-ids PATH` reports how many of the expert plans' objectIds resolve.
"""
import argparse
import gzip
import json
import math
import random
import sys
from dataclasses import dataclass, field
from decimal import ROUND_HALF_UP, Decimal
from pathlib import Path

import numpy as np

# ---------------------------------------------------------------------------------------------
# ALFRED's constants, re-typed as data (gen/constants.py unless said otherwise)
TASK_TYPES = (
    "pick_and_place_simple",
    "pick_two_obj_and_place",
    "look_at_obj_in_light",
    "pick_clean_then_place_in_recep",
    "pick_heat_then_place_in_recep",
    "pick_cool_then_place_in_recep",
    "pick_and_place_with_movable_recep",
)

MAX_STEPS = 1000  # an episode ends after this many agent steps (models/eval/eval.py --max_steps)
MAX_FAILS = 10    # ... or after this many failed actions (--max_fails)

# ALFRED's unseen scenes (valid_unseen and tests_unseen), as FloorPlan numbers.
UNSEEN_SCENES = frozenset({9, 10, 29, 215, 219, 226, 308, 315, 325, 404, 424, 425})


def _types(text):
    return frozenset(text.split())


# Which object types ALFRED lets go into (or onto) each receptacle type: VAL_RECEPTACLE_OBJECTS.
_COOKWARE_CONTENTS = _types("""Apple AppleSliced ButterKnife DishSponge Egg Fork Knife Ladle Lettuce
    LettuceSliced Potato PotatoSliced Spatula Spoon Tomato TomatoSliced""")
_SEAT_CONTENTS = _types("""BasketBall Book Box CellPhone Cloth CreditCard KeyChain Laptop Newspaper
    Pillow RemoteControl""")
_DRESSER_CONTENTS = _types("""AlarmClock BasketBall Book Bowl Box Candle CD CellPhone Cloth CreditCard
    Cup Glassbottle KeyChain Laptop Mug Newspaper Pen Pencil Plate RemoteControl SprayBottle Statue
    TennisRacket TissueBox ToiletPaper ToiletPaperRoll Vase Watch WateringCan WineBottle""")
_TABLE_CONTENTS = _types("""AlarmClock Apple AppleSliced BaseballBat BasketBall Book Bowl Box Bread
    BreadSliced ButterKnife Candle CD CellPhone Cloth CreditCard Cup DishSponge Egg Fork Glassbottle
    HandTowel Kettle KeyChain Knife Ladle Laptop Lettuce LettuceSliced Mug Newspaper Pan PaperTowel
    Pen Pencil PepperShaker Plate Pot Potato PotatoSliced RemoteControl SaltShaker SoapBar SoapBottle
    Spatula Spoon SprayBottle Statue TennisRacket TissueBox ToiletPaper ToiletPaperRoll Tomato
    TomatoSliced Vase Watch WateringCan WineBottle""")
RECEPTACLE_OBJECTS = {
    "Pot": _COOKWARE_CONTENTS,
    "Pan": _COOKWARE_CONTENTS,
    "Bowl": _COOKWARE_CONTENTS | _types("""Candle CD CellPhone Cloth CreditCard KeyChain Mug
        PaperTowel Pen Pencil RemoteControl Watch"""),
    "Plate": _COOKWARE_CONTENTS | _types("""AlarmClock Book Candle CD CellPhone Cloth CreditCard
        Glassbottle KeyChain Mug PaperTowel Pen Pencil TissueBox Watch"""),
    "Mug": _types("ButterKnife Fork Knife Pen Pencil Spoon KeyChain Watch"),
    "Cup": _types("ButterKnife Fork Spoon"),
    "CoffeeMachine": _types("Mug"),
    "Microwave": _types("""Apple AppleSliced Bowl Bread BreadSliced Cup Egg Glassbottle Mug Plate
        Potato PotatoSliced Tomato TomatoSliced"""),
    "StoveBurner": _types("Kettle Pan Pot"),
    "Fridge": _types("""Apple AppleSliced Bowl Bread BreadSliced Cup Egg Glassbottle Lettuce
        LettuceSliced Mug Pan Plate Pot Potato PotatoSliced Tomato TomatoSliced WineBottle"""),
    "Sofa": _SEAT_CONTENTS,
    "ArmChair": _SEAT_CONTENTS,
    "Ottoman": _SEAT_CONTENTS,
    "Box": _types("""AlarmClock Book Candle CD CellPhone Cloth CreditCard DishSponge Glassbottle
        KeyChain Mug PaperTowel Pen Pencil RemoteControl Statue TissueBox Vase Watch"""),
    "Dresser": _DRESSER_CONTENTS,
    "Desk": _DRESSER_CONTENTS | {"SoapBottle"},
    "LaundryHamper": _types("Cloth"),
    "Bed": _types("BaseballBat BasketBall Book CellPhone Laptop Newspaper Pillow TennisRacket"),
    "Toilet": _types("""Candle Cloth DishSponge HandTowel Newspaper PaperTowel SoapBar SoapBottle
        SprayBottle TissueBox ToiletPaper ToiletPaperRoll"""),
    "ToiletPaperHanger": _types("ToiletPaper ToiletPaperRoll"),
    "TowelHolder": _types("Towel"),
    "HandTowelHolder": _types("HandTowel"),
    "Cart": _types("""Candle Cloth DishSponge HandTowel Mug PaperTowel Plunger SoapBar SoapBottle
        SprayBottle Statue TissueBox ToiletPaper ToiletPaperRoll Vase"""),
    "BathtubBasin": _types("Cloth DishSponge HandTowel SoapBar"),
    "SinkBasin": _types("""Apple AppleSliced Bowl ButterKnife Cloth Cup DishSponge Egg Fork
        Glassbottle HandTowel Kettle Knife Ladle Lettuce LettuceSliced Mug Pan Plate Pot Potato
        PotatoSliced SoapBar Spatula Spoon Tomato TomatoSliced"""),
    "Cabinet": _types("""Book Bowl Box Candle CD Cloth Cup DishSponge Glassbottle HandTowel Kettle
        Ladle Mug Newspaper Pan PepperShaker Plate Plunger Pot SaltShaker SoapBar SoapBottle
        SprayBottle TissueBox ToiletPaper ToiletPaperRoll Vase WateringCan WineBottle"""),
    "CounterTop": _TABLE_CONTENTS,
    "DiningTable": _TABLE_CONTENTS,
    "CoffeeTable": _TABLE_CONTENTS,
    "SideTable": _TABLE_CONTENTS,
    "Shelf": _types("""AlarmClock Book Bowl Box Candle CD CellPhone Cloth CreditCard Cup DishSponge
        Glassbottle HandTowel Kettle KeyChain Mug Newspaper PaperTowel Pen Pencil PepperShaker Plate
        Pot RemoteControl SaltShaker SoapBar SoapBottle SprayBottle Statue TissueBox ToiletPaper
        ToiletPaperRoll Vase Watch WateringCan WineBottle"""),
    "Drawer": _types("""Book ButterKnife Candle CD CellPhone Cloth CreditCard DishSponge Fork
        HandTowel KeyChain Knife Ladle Newspaper Pen Pencil PepperShaker RemoteControl SaltShaker
        SoapBar SoapBottle Spatula Spoon SprayBottle TissueBox ToiletPaper ToiletPaperRoll Watch
        WateringCan"""),
    "GarbageCan": _types("""Apple AppleSliced Bread BreadSliced CD Cloth DishSponge Egg HandTowel
        Lettuce LettuceSliced Newspaper PaperTowel Pen Pencil Potato PotatoSliced SoapBar SoapBottle
        SprayBottle TissueBox ToiletPaper ToiletPaperRoll Tomato TomatoSliced WineBottle"""),
    "Safe": _types("CD CellPhone CreditCard KeyChain Statue Vase Watch"),
    "TVStand": _types("TissueBox"),
    "Toaster": _types("BreadSliced"),
}

OPENABLE_RECEPTACLES = _types("Fridge Cabinet Microwave Drawer Safe Box")  # OPENABLE_CLASS_LIST
MOVABLE_RECEPTACLES = _types("Bowl Box Cup Mug Plate Pan Pot")             # MOVABLE_RECEPTACLES

# VAL_ACTION_OBJECTS: what each ALFRED state change or task can use.
HEATABLE = _types("""Apple AppleSliced Bread BreadSliced Cup Egg Mug Plate Potato PotatoSliced
    Tomato TomatoSliced""")
COOLABLE = _types("""Apple AppleSliced Bowl Bread BreadSliced Cup Egg Lettuce LettuceSliced Mug Pan
    Plate Pot Potato PotatoSliced Tomato TomatoSliced WineBottle""")
CLEANABLE = _types("""Apple AppleSliced Bowl ButterKnife Cloth Cup DishSponge Egg Fork Kettle Knife
    Ladle Lettuce LettuceSliced Mug Pan Plate Pot Potato PotatoSliced SoapBar Spatula Spoon Tomato
    TomatoSliced""")
TOGGLEABLE = _types("DeskLamp FloorLamp")  # the light sources of look_at_obj_in_light
SLICEABLE = _types("Apple Bread Egg Lettuce Potato Tomato")

# ALFRED's trajectories were recorded in THOR 2.1; the metadata this project reads is a later
# THOR's, which renamed one pickupable type. ALFRED's name is kept on restored objects.
NEWER_THOR_TYPE = {"Glassbottle": "Bottle"}


# ---------------------------------------------------------------------------------------------
# Episodes: one ALFRED traj_data.json record each
@dataclass
class Episode:
    task_id: str        # trial name, e.g. 'trial_T20190909_044715_250790'
    task_type: str      # one of TASK_TYPES
    pddl_params: dict   # object_target, parent_target, toggle_target, mrecep_target, object_sliced
    scene: dict         # scene_num, floor_plan, object_poses, object_toggles, dirty_and_empty, init_action
    plan: dict          # high_pddl, low_actions (each with api_action and discrete_action)
    annotations: list   # turk_annotations.anns: [{task_desc, high_descs, votes}, ...]
    path: str           # '<task dir>/<trial dir>' as in ALFRED's json_2.1.0/<split>/
    source: str         # where it was read: 'file:line' or the traj_data.json path

    @property
    def expert_length(self):
        """L*, the expert's number of low-level actions (models/eval/eval_task.py)."""
        return len(self.plan["low_actions"])

    @property
    def floor_plan(self):
        return f"FloorPlan{self.scene['scene_num']}"

    @property
    def init_action(self):
        """The TeleportFull (x, y, z, rotation, horizon) that places the agent at the start."""
        return self.scene["init_action"]


class BadRecord(ValueError):
    """A traj_data record that cannot be used: `field` names the offending key (dotted path)."""

    def __init__(self, field, reason):
        super().__init__(f"{field}: {reason}")
        self.field = field


def _get(record, dotted, kind):
    """record['a']['b'] for dotted='a.b', checked to be of `kind`, else BadRecord naming it."""
    value = record
    for key in dotted.split("."):
        if not isinstance(value, dict) or key not in value:
            raise BadRecord(dotted, "missing")
        value = value[key]
    if not isinstance(value, kind):
        raise BadRecord(dotted, f"expected {kind.__name__}, got {type(value).__name__}")
    return value


def episode_from_record(record, source, path=None):
    """Check one traj_data record and wrap it in an Episode; raises BadRecord on the first problem."""
    if not isinstance(record, dict):
        raise BadRecord("record", f"expected a JSON object, got {type(record).__name__}")
    task_type = _get(record, "task_type", str)
    if task_type not in TASK_TYPES:
        raise BadRecord("task_type", f"unknown task type '{task_type}'")
    for key in ("object_target", "parent_target", "toggle_target", "mrecep_target"):
        _get(record, f"pddl_params.{key}", str)
    _get(record, "scene.scene_num", int)
    _get(record, "scene.init_action", dict)
    _get(record, "scene.object_toggles", list)
    for i, pose in enumerate(_get(record, "scene.object_poses", list)):
        for key, kind in (("objectName", str), ("position", dict), ("rotation", dict)):
            if not isinstance(pose, dict) or not isinstance(pose.get(key), kind):
                raise BadRecord(f"scene.object_poses[{i}].{key}", "missing or malformed")
    _get(record, "plan.high_pddl", list)
    for i, action in enumerate(_get(record, "plan.low_actions", list)):
        if not isinstance(action, dict) or not isinstance(action.get("api_action"), dict) \
                or "action" not in action["api_action"]:
            raise BadRecord(f"plan.low_actions[{i}].api_action", "missing or malformed")
    return Episode(
        task_id=_get(record, "task_id", str),
        task_type=task_type,
        pddl_params=record["pddl_params"],
        scene=record["scene"],
        plan=record["plan"],
        annotations=_get(record, "turk_annotations.anns", list),
        path=path or record.get("path") or record["task_id"],
        source=source,
    )


def _records(path):
    """Yield (source, text or exception) for every record under `path`."""
    path = Path(path)
    if path.is_dir():
        for file in sorted(path.rglob("traj_data.json")):
            try:
                yield str(file), file.read_text(), f"{file.parent.parent.name}/{file.parent.name}"
            except (OSError, UnicodeDecodeError) as err:
                yield str(file), err, None
        return
    if path.name.endswith(".json"):
        yield str(path), path.read_text(), None
        return
    if not (path.name.endswith(".jsonl") or path.name.endswith(".jsonl.gz")):
        raise ValueError(f"{path}: expected a directory, a .json, .jsonl or .jsonl.gz file")
    opener = gzip.open if path.name.endswith(".gz") else open
    with opener(path, "rt") as lines:
        number = 0
        try:
            for number, line in enumerate(lines, start=1):
                if line.strip():
                    yield f"{path}:{number}", line, None
        except (OSError, EOFError, UnicodeDecodeError) as err:  # a truncated or corrupt file
            yield f"{path}:{number + 1}", err, None


def load_episodes(path, quiet=False):
    """All episodes under `path`: a directory holding ALFRED's `<task>/<trial>/traj_data.json`
    (searched recursively), a single traj_data.json, or a .jsonl / .jsonl.gz of records.

    Returns (episodes, skipped). A broken record is left out and reported as one line
    'file[:line]: field: reason; skipped', printed to stderr unless quiet."""
    episodes, skipped = [], []
    for source, text, trial_path in _records(path):
        try:
            if isinstance(text, Exception):
                raise BadRecord("file", f"unreadable ({text})")
            try:
                record = json.loads(text)
            except json.JSONDecodeError as err:
                raise BadRecord("json", f"malformed JSON ({err.msg} at character {err.pos})") from None
            episodes.append(episode_from_record(record, source, trial_path))
        except BadRecord as err:
            skipped.append(f"{source}: {err}; skipped")
            if not quiet:
                print(skipped[-1], file=sys.stderr)
    return episodes, skipped


def fixed_sample(episodes, n, seed=0):
    """A reproducible sample of n episodes (all if fewer), independent of the input order."""
    ordered = sorted(episodes, key=lambda e: (e.path, e.task_id))
    if n >= len(ordered):
        return ordered
    chosen = random.Random(seed).sample(range(len(ordered)), n)
    return [ordered[i] for i in sorted(chosen)]


# ---------------------------------------------------------------------------------------------
# THOR objectIds: 'Type|+xx.xx|+yy.yy|+zz.zz' from the position where the object was created
def thor_coordinate(value):
    """One coordinate of a THOR objectId: 2.6856 -> '+02.69', -1.965 -> '-01.97', -0.004 -> '00.00'.

    THOR (C#) prints the float32 position with 7 significant digits, rounds halves away from zero
    and writes '+' before positives; a negative value that rounds to zero is printed without a sign.
    (Checked against the ids of procthor's iTHOR metadata.)"""
    rounded = Decimal(f"{value:.7g}").quantize(Decimal("0.01"), rounding=ROUND_HALF_UP)
    if rounded == 0:
        return "00.00" if math.copysign(1.0, value) < 0 else "+00.00"
    return f"{rounded:+06.2f}"


def thor_object_id(object_type, position):
    return "|".join([object_type] + [thor_coordinate(position[axis]) for axis in "xyz"])


def parse_object_id(object_id):
    """(type, xyz) of an objectId. Parts of objects carry their own type after the position:
    'Sink|-01.90|+00.97|-01.50|SinkBasin' is a SinkBasin, 'Apple|..|..|..|AppleSliced_2' an AppleSliced."""
    parts = object_id.split("|")
    if len(parts) < 4:
        raise ValueError(f"not a THOR objectId: '{object_id}'")
    kind = parts[4].split("_")[0] if len(parts) > 4 else parts[0]
    return kind, np.array([float(p) for p in parts[1:4]])


RENAMED_DISTANCE = 0.1  # m (x, z): a static object this close to an id of a type the room lacks is that object


def resolve_object_id(object_id, objects, max_distance=1.0):
    """The objectId in `objects` that `object_id` means, or None: itself when present; else the
    object of the same type whose id position is nearest (within max_distance metres, or at any
    distance when it is the room's only one of that type); else, when the room has no object of that
    type, a static object of another type within RENAMED_DISTANCE of it on the floor plan (x, z).

    Why: ALFRED's plans name static objects (counters, cabinets, sinks) by THOR 2.1's ids; the
    metadata read here is a later THOR's, where some pivots moved (tables: the top became the
    floor), a few objects moved, and a few were renamed (FloorPlan305's Dresser is a SideTable)."""
    if any(o["objectId"] == object_id for o in objects):
        return object_id
    try:
        kind, xyz = parse_object_id(object_id)
    except (ValueError, IndexError):
        return None
    candidates = [o for o in objects if o["objectType"] == kind]
    limit, axes = (math.inf if len(candidates) == 1 else max_distance), [0, 1, 2]
    if not candidates:  # a renamed object: same place on the floor plan (its pivot height may differ)
        candidates = [o for o in objects if not o.get("pickupable")]
        limit, axes = RENAMED_DISTANCE, [0, 2]
    best, best_distance = None, limit
    for o in candidates:
        distance = float(np.linalg.norm((parse_object_id(o["objectId"])[1] - xyz)[axes]))
        if distance <= best_distance:
            best, best_distance = o["objectId"], distance
    return best


def adopt_plan_ids(episode, objects):
    """Give the static objects that the expert plan names by another id (see resolve_object_id)
    the plan's id, everywhere they are referenced, so that the plan's ids resolve exactly; and give
    renamed ones back their THOR 2.1 type, also when only plan_supports names them. An object
    claimed by two plan ids keeps the first. Modifies and returns `objects`."""
    named = [i for i in plan_object_ids(episode) if "Sliced" not in i.split("|")[-1]]
    supports = list(plan_supports(episode).values())
    present = {o["objectId"]: o for o in objects}
    rename = {}
    for object_id in dict.fromkeys(named + supports):
        found = resolve_object_id(object_id, objects) if object_id not in present else None
        if found is None or found in rename or found in named or present[found].get("pickupable"):
            continue
        if object_id in named or present[found]["objectType"] != parse_object_id(object_id)[0]:
            rename[found] = object_id
    for o in objects:
        if o["objectId"] in rename:
            o["objectId"] = rename[o["objectId"]]
            o["objectType"] = parse_object_id(o["objectId"])[0]
            if o["objectType"] in RECEPTACLE_OBJECTS and not o.get("receptacle"):
                o["receptacle"], o["receptacleObjectIds"] = True, o.get("receptacleObjectIds") or []
        for key in ("parentReceptacles", "receptacleObjectIds"):
            if o.get(key):
                o[key] = [rename.get(i, i) for i in o[key]]
    return objects


# ---------------------------------------------------------------------------------------------
# Restoring a scene: ALFRED's ThorEnv.restore_scene (env/thor_env.py) as a pure function
def _vec(d):
    return np.array([d["x"], d["y"], d["z"]], dtype=np.float64)


def _xyz(v):
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _unity_rotation(euler):
    """3x3 rotation of Unity's Euler angles in degrees (applied z, then x, then y)."""
    x, y, z = (math.radians(euler[k]) for k in "xyz")
    rx = np.array([[1, 0, 0], [0, math.cos(x), -math.sin(x)], [0, math.sin(x), math.cos(x)]])
    ry = np.array([[math.cos(y), 0, math.sin(y)], [0, 1, 0], [-math.sin(y), 0, math.cos(y)]])
    rz = np.array([[math.cos(z), -math.sin(z), 0], [math.sin(z), math.cos(z), 0], [0, 0, 1]])
    return ry @ rx @ rz


def _copy(value):
    """A deep copy of JSON-like data (dicts, lists, scalars), several times faster than copy.deepcopy."""
    if isinstance(value, dict):
        return {k: _copy(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_copy(v) for v in value]
    return value


def _box(lo, hi):
    """THOR's axisAlignedBoundingBox dict from its min and max corners."""
    corners = [[x, y, z] for x in (hi[0], lo[0]) for y in (hi[1], lo[1]) for z in (hi[2], lo[2])]
    return {"center": _xyz((lo + hi) / 2), "size": _xyz(hi - lo),
            "cornerPoints": [[float(c) for c in corner] for corner in corners]}


def _bounds(obj):
    corners = np.asarray(obj["axisAlignedBoundingBox"]["cornerPoints"], dtype=np.float64)
    return corners.min(0), corners.max(0)


def pose_type(object_name):
    """ALFRED matches object poses to objects by type: the part of objectName before '_'."""
    return object_name.split("_")[0]


def place_instance(template, pose):
    """A copy of `template` (a pickupable object of the base scene) moved to an ALFRED object pose.

    The box keeps the template's shape: its corners (oriented box when THOR gives one) are turned by
    the pose's rotation relative to the template's and moved with the position, so the box centre's
    offset from the position (THOR's pivot is not the centre) is kept."""
    obj = _copy(template)
    old_position, new_position = _vec(template["position"]), _vec(pose["position"])
    turn = _unity_rotation(pose["rotation"]) @ _unity_rotation(template["rotation"]).T
    oriented = template.get("objectOrientedBoundingBox")
    source = oriented if oriented else template["axisAlignedBoundingBox"]
    corners = np.asarray(source["cornerPoints"], dtype=np.float64)
    corners = (corners - old_position) @ turn.T + new_position
    kind = pose_type(pose["objectName"])
    obj.update(
        objectId=thor_object_id(kind, pose["position"]),
        objectType=kind,
        name=pose["objectName"],
        position=_xyz(new_position),
        rotation=_xyz(_vec(pose["rotation"])),
        axisAlignedBoundingBox=_box(corners.min(0), corners.max(0)),
        parentReceptacles=[],
        receptacleObjectIds=[] if obj.get("receptacle") else None,
        isPickedUp=False,
        visible=False,
    )
    if oriented:
        obj["objectOrientedBoundingBox"] = {"cornerPoints": corners.tolist()}
    return obj


SUPPORT_MARGIN = 0.02  # m: how far an object's centre may lie outside a receptacle's footprint
SUPPORT_GAP = 0.10     # m: how far above a receptacle's top an object's bottom may rest
GAP_STEP = 0.025       # m: vertical gaps closer than this count as equally good supports


def support_of(obj, receptacles, bounds=None):
    """The receptacle that holds `obj`, or None. Candidates either hold it up (their xz footprint
    contains the object's centre and their box contains the object's bottom, as a drawer or a bowl
    does, or ends just below it, as a counter does) or merely overlap its box (a towel hanging from
    its holder). Preferred, in order: a type ALFRED lets hold the object (RECEPTACLE_OBJECTS), one
    that holds it up, the smallest vertical gap, the smallest box (a bowl on a counter, a drawer in
    a dresser), or for mere overlaps the largest overlap. `bounds`: {objectId: (min, max)}, optional."""
    bounds = bounds or {}
    lo, hi = _bounds(obj)
    centre, bottom = (lo + hi) / 2, lo[1]
    best, best_key = None, None
    for r in receptacles:
        if r["objectId"] == obj["objectId"]:
            continue
        rlo, rhi = bounds[r["objectId"]] if r["objectId"] in bounds else _bounds(r)
        overlap = np.minimum(hi, rhi) - np.maximum(lo, rlo)
        holds = all(rlo[a] - SUPPORT_MARGIN <= centre[a] <= rhi[a] + SUPPORT_MARGIN for a in (0, 2)) \
            and rlo[1] - SUPPORT_MARGIN <= bottom <= rhi[1] + SUPPORT_GAP
        if not holds and not (overlap > 0).all():
            continue
        refuses = obj["objectType"] not in RECEPTACLE_OBJECTS.get(r["objectType"], ())
        if holds:
            gap = max(0.0, bottom - (rhi[1] - GAP_STEP)) if bottom > rlo[1] else 0.0
            key = (refuses, 0, int(gap / GAP_STEP), float(np.prod(rhi - rlo)))
        else:
            key = (refuses, 1, 0, -float(np.prod(overlap)))
        if best_key is None or key < best_key:
            best, best_key = r, key
    return best


def plan_supports(episode):
    """{objectId: receptacle id} for the objects the expert picks up: where its plan says each was
    when first picked up (high_pddl PickupObject's coordinateReceptacleObjectId, a type and the
    receptacle's position times 4 in the order x, x, z, z, y, y), as a THOR 2.1 objectId."""
    found = {}
    for step in episode.plan["high_pddl"]:
        action = step.get("planner_action") or {}
        where = action.get("coordinateReceptacleObjectId")
        if action.get("action") != "PickupObject" or not where or action.get("objectId") in found:
            continue
        kind, c = where[0], where[1]
        found[action["objectId"]] = thor_object_id(kind, {"x": c[0] / 4, "y": c[4] / 4, "z": c[2] / 4})
    return found


def _chain(object_id, support):
    """The receptacles holding object_id, innermost first, following `support` (id -> object)."""
    chain, parent = [], support.get(object_id)
    while parent is not None and parent["objectId"] not in chain and parent["objectId"] != object_id:
        chain.append(parent["objectId"])
        parent = support.get(parent["objectId"])  # static receptacles end the chain
    return chain


def _link_receptacles(static, placed, known=None):
    """Fill parentReceptacles / receptacleObjectIds of the re-placed objects: each is in its support
    and in every movable receptacle's support below it (an apple on a plate on a counter is in both,
    as THOR reports); static receptacles forget the removed pickupables. `known` ({objectId:
    receptacle id}, see plan_supports) overrides the geometry when its receptacle is not in the chain."""
    static_ids = {o["objectId"] for o in static}
    for r in static:
        if r.get("receptacleObjectIds") is not None:
            r["receptacleObjectIds"] = [i for i in r["receptacleObjectIds"] if i in static_ids]
    objects = static + placed
    by_id = {o["objectId"]: o for o in objects}
    receptacles = [o for o in objects if o.get("receptacle")]
    bounds = {r["objectId"]: _bounds(r) for r in receptacles}
    support = {o["objectId"]: support_of(o, receptacles, bounds) for o in placed}
    for object_id, receptacle_id in (known or {}).items():
        found = resolve_object_id(receptacle_id, receptacles) if object_id in support else None
        if found is not None and found != object_id and found not in _chain(object_id, support):
            support[object_id] = by_id[found]
    for obj in placed:
        obj["parentReceptacles"] = _chain(obj["objectId"], support)
        for rid in obj["parentReceptacles"]:
            if by_id[rid].get("receptacleObjectIds") is None:
                by_id[rid]["receptacleObjectIds"] = []
            by_id[rid]["receptacleObjectIds"].append(obj["objectId"])


def restore_objects(episode, scene_objects, plan_ids=True):
    """The objects of `episode` at its start, from the base room's THOR metadata `scene_objects`
    (not modified). What ALFRED's ThorEnv.restore_scene asks of THOR:

    - SetObjectPoses: every pickupable object of the room is removed, then one instance per entry
      of scene.object_poses is created (matched by type; repeated types are extra instances), with
      the shape of the room's first object of that type and an objectId from its new position;
    - SetObjectToggles: scene.object_toggles [{objectType, isOn}] sets isToggled by type;
    - dirty_and_empty: SetStateOfAllObjects CanBeDirty (forced on: every dirtyable object becomes
      dirty) and CanBeFilled (not forced: every fillable object is emptied).
    With plan_ids, the objects the expert picks up are put where its plan says they were
    (plan_supports) and static objects take the ids the plan knows them by (adopt_plan_ids).
    The agent's start pose is episode.init_action (TeleportFull), not part of the objects."""
    static = [_copy(o) for o in scene_objects if not o.get("pickupable")]
    templates = {}
    for o in scene_objects:
        if o.get("pickupable"):
            templates.setdefault(o["objectType"], o)
    placed = []
    for pose in episode.scene["object_poses"]:
        kind = pose_type(pose["objectName"])
        template = templates.get(kind) or templates.get(NEWER_THOR_TYPE.get(kind, ""))
        if template is None:
            raise ValueError(f"{episode.source}: scene.object_poses: no '{kind}' in {episode.floor_plan}")
        placed.append(place_instance(template, pose))
    _link_receptacles(static, placed, plan_supports(episode) if plan_ids else None)
    objects = static + placed
    for toggle in episode.scene.get("object_toggles") or []:
        for o in objects:
            if o["objectType"] == toggle.get("objectType") and o.get("toggleable"):
                o["isToggled"] = bool(toggle.get("isOn"))
    if episode.scene.get("dirty_and_empty"):
        for o in objects:
            if o.get("dirtyable"):
                o["isDirty"] = True
            if o.get("canFillWithLiquid"):
                o["isFilledWithLiquid"], o["fillLiquid"] = False, None
    return adopt_plan_ids(episode, objects) if plan_ids else objects


# ---------------------------------------------------------------------------------------------
# What ALFRED tracks beside THOR's metadata, and the goal conditions of the 7 task types
@dataclass
class TaskState:
    """ALFRED's ThorEnv keeps these sets of objectIds over an episode (env/thor_env.py); `held` is
    the objectId in the agent's hand (THOR's inventoryObjects[0]), None when the hand is empty."""
    cleaned: set = field(default_factory=set)
    heated: set = field(default_factory=set)
    cooled: set = field(default_factory=set)
    held: str | None = None


def _contents(obj):
    return list(obj.get("receptacleObjectIds") or [])


def record_state_change(state, action, objects):
    """After a *successful* action {'action', 'objectId'}, add what ALFRED marks (ThorEnv.update_states):
    Faucet on -> the nearest SinkBasin's contents are cleaned; Microwave on -> the (first) Microwave's
    contents are heated; Fridge closed -> the (first) Fridge's contents are cooled."""
    name, target = action.get("action"), action.get("objectId") or ""
    if name == "ToggleObjectOn" and "Faucet" in target:
        faucet = next((o for o in objects if o["objectId"] == target), None)
        sinks = [o for o in objects if o["objectType"] == "SinkBasin"]
        if faucet is not None and sinks:
            where = _vec(faucet["position"])
            sink = min(sinks, key=lambda o: float(np.linalg.norm(_vec(o["position"]) - where)))
            state.cleaned |= set(_contents(sink))
    elif name == "ToggleObjectOn" and "Microwave" in target:
        microwave = next((o for o in objects if o["objectType"] == "Microwave"), None)
        state.heated |= set(_contents(microwave or {}))
    elif name == "CloseObject" and "Fridge" in target:
        fridge = next((o for o in objects if o["objectType"] == "Fridge"), None)
        state.cooled |= set(_contents(fridge or {}))
    return state


def task_targets(episode):
    """ALFRED's BaseTask.get_targets: the object, parent, toggle and movable-receptacle type names;
    a sliced task's object becomes e.g. 'AppleSliced'."""
    p = episode.pddl_params
    target = p["object_target"] + ("Sliced" if p.get("object_sliced") else "")
    return {"object": target, "parent": p["parent_target"], "toggle": p["toggle_target"],
            "mrecep": p["mrecep_target"], "sliced": bool(p.get("object_sliced"))}


def _named(objects, name, flag):
    """ALFRED's get_objects_with_name_and_prop: `name` is a *substring* of the objectId (so 'Pen'
    also finds Pencils and 'Apple' also finds AppleSliced pieces) and the flag is set."""
    return [o for o in objects if name in o["objectId"] and o.get(flag)]


def _slice_conditions(pickupables, needed):
    """(satisfied, total) of the extra 'is sliced' conditions of a sliced task."""
    return min(sum("Sliced" in p["objectId"] for p in pickupables), needed), needed


def _in_any(object_ids, receptacles):
    """The ids of object_ids that lie in one of the receptacles."""
    inside = {i for r in receptacles for i in _contents(r)}
    return [i for i in object_ids if i in inside]


def goal_conditions(episode, objects, state):
    """(satisfied, total) goal conditions of `episode` on a final state, counted as ALFRED's
    env/tasks.py counts them. `objects`: THOR metadata dicts with objectId, pickupable, receptacle,
    toggleable, isToggled, receptacleObjectIds (everything inside, at any depth, as THOR lists it),
    parentReceptacles, and `visible` set as THOR sets it (in view and within 1.5 m: the lamp of
    look_at_obj_in_light must be); `state`: the episode's TaskState. Sliced tasks count one
    (pick_two: two) extra 'is sliced' conditions."""
    t = task_targets(episode)
    pickupables = _named(objects, t["object"], "pickupable")
    picked_ids = [p["objectId"] for p in pickupables]
    receptacles = _named(objects, t["parent"], "receptacle")
    kind = episode.task_type
    s, ts = _slice_conditions(pickupables, 2 if kind == "pick_two_obj_and_place" else 1) \
        if t["sliced"] else (0, 0)

    if kind == "pick_and_place_simple":
        s += bool(_in_any(picked_ids, receptacles))
        ts += 1
    elif kind == "pick_two_obj_and_place":
        per_receptacle = [len(_in_any(picked_ids, [r])) for r in receptacles]
        s += min(max(per_receptacle, default=0), 2)
        ts += 2
    elif kind == "look_at_obj_in_light":
        lamps = _named(objects, t["toggle"], "toggleable")
        s += state.held is not None and state.held in picked_ids
        s += any(lamp.get("isToggled") and lamp.get("visible") for lamp in lamps)
        ts += 2
    elif kind in ("pick_clean_then_place_in_recep", "pick_heat_then_place_in_recep",
                  "pick_cool_then_place_in_recep"):
        changed = {"pick_clean_then_place_in_recep": state.cleaned,
                   "pick_heat_then_place_in_recep": state.heated,
                   "pick_cool_then_place_in_recep": state.cooled}[kind]
        in_place = _in_any(picked_ids, receptacles)
        s += bool(in_place)                               # the object is in the receptacle
        s += any(i in changed for i in picked_ids)        # some such object was cleaned/heated/cooled
        s += any(i in changed for i in in_place)          # ... and it is the one in the receptacle
        ts += 3
    elif kind == "pick_and_place_with_movable_recep":
        movables = _named(objects, t["mrecep"], "pickupable")
        receptacle_ids = {r["objectId"] for r in receptacles}
        s += bool(_in_any(picked_ids, movables))          # the object is in a movable receptacle
        s += bool(_in_any([m["objectId"] for m in movables], receptacles))  # which is in the parent
        s += any(_in_any(picked_ids, [m]) and receptacle_ids & set(m.get("parentReceptacles") or [])
                 for m in movables)                       # both at once, in one stack
        ts += 3
    else:
        raise ValueError(f"unknown task type '{kind}'")
    return int(s), ts


def task_success(satisfied, total):
    """ALFRED's goal_satisfied: every goal condition holds."""
    return satisfied == total


# ---------------------------------------------------------------------------------------------
# Metrics: models/eval/eval_task.py
def episode_over(steps, failures):
    """ALFRED's evaluation stops an episode at MAX_STEPS steps or MAX_FAILS failed actions."""
    return steps >= MAX_STEPS or failures >= MAX_FAILS


def episode_record(episode, satisfied, total, agent_steps):
    """One evaluated episode, the fields eval_task.py logs (T = agent_steps, L* = expert_length)."""
    return {"task_id": episode.task_id, "task_type": episode.task_type, "path": episode.path,
            "success": task_success(satisfied, total), "gc_satisfied": int(satisfied),
            "gc_total": int(total), "expert_len": episode.expert_length,
            "agent_steps": int(agent_steps)}


def path_weight(expert_len, agent_steps):
    """min(1, L*/T), the path-length weight of SPL; an episode of 0 steps counts as 1 step."""
    return min(1.0, expert_len / max(agent_steps, 1))


def _rates(records):
    n = len(records)
    satisfied = sum(r["gc_satisfied"] for r in records)
    total = sum(r["gc_total"] for r in records)
    weights = sum(r["expert_len"] for r in records)
    plw_s = sum(r["success"] * path_weight(r["expert_len"], r["agent_steps"]) * r["expert_len"]
                for r in records)
    plw_gc = sum(r["gc_satisfied"] / r["gc_total"] * path_weight(r["expert_len"], r["agent_steps"])
                 * r["expert_len"] for r in records if r["gc_total"])
    return {"episodes": n,
            "successes": sum(bool(r["success"]) for r in records),
            "success_rate": sum(bool(r["success"]) for r in records) / n if n else 0.0,
            "gc_satisfied": satisfied,
            "gc_total": total,
            "goal_condition_rate": satisfied / total if total else 0.0,
            "plw_success_rate": plw_s / weights if weights else 0.0,
            "plw_goal_condition_rate": plw_gc / weights if weights else 0.0}


def summarize(records):
    """ALFRED's get_metrics over episode records, overall and per task type: SR = successes /
    episodes; GC = sum satisfied / sum total (micro); PLW-SR = sum s*min(1,L*/T)*L* / sum L*;
    PLW-GC = sum (sat/total)*min(1,L*/T)*L* / sum L*."""
    summary = _rates(records)
    summary["per_type"] = {kind: _rates([r for r in records if r["task_type"] == kind])
                           for kind in TASK_TYPES if any(r["task_type"] == kind for r in records)}
    return summary


# ---------------------------------------------------------------------------------------------
# An episode in the built-in house: the wrapper both the expert replay and the agent act through.
class EpisodeEnv:
    """Restores `episode` in a sim.House, then counts steps and failed actions, tracks ALFRED's
    cleaned / heated / cooled sets, and scores the goal conditions. `step(action_dict)` takes THOR
    actions with objectIds (the expert's plan); `interact(action, mask)` takes ALFRED's mask protocol
    (the agent's way: it never sees objectIds)."""

    def __init__(self, episode, width=300, height=300):
        import sim
        self.episode = episode
        objects = restore_objects(episode, sim.scene_objects(episode.floor_plan))
        self.house = sim.House(episode.floor_plan, width, height, objects=objects)
        self.event = self.house.step(dict(episode.init_action))
        if not self.event.metadata["lastActionSuccess"]:
            raise BadRecord("scene.init_action", self.event.metadata["errorMessage"])
        self.state = TaskState()
        self.steps, self.failures, self.stopped = 0, 0, False
        self.failed = []  # (action name, error message) of every failed action

    @property
    def done(self):
        return self.stopped or episode_over(self.steps, self.failures)

    def step(self, action):
        """One low-level action (a THOR action dict); 'Stop' ends the episode without a step."""
        if action.get("action") == "Stop":
            self.stopped = True
            return self.event
        self.event = self.house.step(action)
        self.steps += 1
        meta = self.event.metadata
        if meta["lastActionSuccess"]:
            record_state_change(self.state, action, meta["objects"])
        else:
            self.failures += 1
            self.failed.append((action.get("action"), meta["errorMessage"]))
        self.state.held = self.house.held
        return self.event

    def interact(self, action, mask):
        """ALFRED's va_interact: the instance with the highest IoU with `mask` (H, W bool) in the
        instance segmentation, skipping the held object and things nothing can be done with (floor,
        walls), receives `action`. No candidate: a failed step."""
        target = mask_target(self.event, mask, self.house.held)
        if target is None:
            self.steps += 1
            self.failures += 1
            self.failed.append((action, "Bad interact mask. Couldn't locate target object"))
            return self.event
        return self.step({"action": action, "objectId": target})

    def goal_conditions(self):
        return goal_conditions(self.episode, self.event.metadata["objects"], self.state)

    def record(self):
        satisfied, total = self.goal_conditions()
        return episode_record(self.episode, satisfied, total, self.steps)


def mask_target(event, mask, held=None):
    """The objectId a pixel mask means: instances ranked by IoU with the mask, the held object and
    non-interactable instances left out (env/thor_env.py va_interact and prune_by_any_interaction)."""
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != event.instance_segmentation_frame.shape[:2] or not mask.any():
        return None
    seg = event.instance_segmentation_frame.astype(np.uint32)
    keys = (seg[..., 0] << 16) | (seg[..., 1] << 8) | seg[..., 2]
    by_key = {(c[0] << 16) | (c[1] << 8) | c[2]: name for c, name in event.color_to_object_id.items()}
    objects = {o["objectId"]: o for o in event.metadata["objects"]}
    flags = ("pickupable", "receptacle", "openable", "toggleable", "sliceable")
    best, best_iou = None, 0.0
    for key, inter in zip(*np.unique(keys[mask], return_counts=True)):
        object_id = by_key.get(int(key))
        o = objects.get(object_id)
        if o is None or object_id == held or not any(o.get(f) for f in flags):
            continue
        iou = inter / np.logical_or(keys == key, mask).sum()
        if iou > best_iou:
            best, best_iou = object_id, iou
    return best


def goal_total(episode):
    """How many goal conditions an episode has (counted on its restored start state)."""
    import sim
    return goal_conditions(episode, restore_objects(episode, sim.scene_objects(episode.floor_plan)), TaskState())[1]


def failure_cause(action, message):
    """A failure reason with objectIds reduced to their types, so causes can be counted."""
    words = [w.split("|")[0] if "|" in w else w for w in message.split()]
    return f"{action}: {' '.join(words)}"


def replay_expert(episodes, width=300, height=300, log=sys.stderr):
    """Replay each episode's plan.low_actions through EpisodeEnv. Returns (records, failures, skipped):
    failures counts the cause of the first failed action of each failed episode (or 'goal conditions
    not met'); an episode that cannot be restored is reported in one line and skipped."""
    import collections
    records, failures, skipped = [], collections.Counter(), []
    for n, episode in enumerate(episodes):
        try:
            env = EpisodeEnv(episode, width, height)
        except BadRecord as err:     # the house cannot start the episode: a failed episode
            failures[failure_cause("TeleportFull (init_action)", str(err))] += 1
            records.append(episode_record(episode, 0, goal_total(episode), 0))
            continue
        except (ValueError, KeyError) as err:
            skipped.append(f"{episode.source}: {err}; skipped")
            print(skipped[-1], file=log)
            continue
        for a in episode.plan["low_actions"]:
            env.step(dict(a["api_action"]))
            if env.failed or env.done:
                break
        record = env.record()
        records.append(record)
        if env.failed:
            failures[failure_cause(*env.failed[0])] += 1
        elif not record["success"]:
            failures[f"goal conditions not met ({episode.task_type})"] += 1
        if log is not None and (n + 1) % 25 == 0:
            done = sum(r["success"] for r in records)
            print(f"  {n + 1}/{len(episodes)} episodes, {done} succeeded", file=log, flush=True)
    return records, failures, skipped


# ---------------------------------------------------------------------------------------------
# python alfred.py check-ids PATH: do the expert plans' objectIds resolve in the restored scenes?
def plan_object_ids(episode):
    """Every objectId / receptacleObjectId the expert's low-level actions name, in order."""
    return [a["api_action"][key] for a in episode.plan["low_actions"]
            for key in ("objectId", "receptacleObjectId") if a["api_action"].get(key)]


def check_ids(episodes):
    """How the expert plans' objectIds resolve in the restored scenes: counts of 'exact', 'nearest'
    and 'unresolved' (by resolve_object_id, before adopt_plan_ids), 'adopted_exact' (exact after it)
    and 'sliced' (pieces made during the episode, not checked), plus the unresolved ids."""
    counts = dict.fromkeys(("exact", "nearest", "unresolved", "adopted_exact", "sliced"), 0)
    unresolved = []
    for episode in episodes:
        import sim
        objects = restore_objects(episode, sim.scene_objects(episode.floor_plan), plan_ids=False)
        adopted = {o["objectId"] for o in adopt_plan_ids(episode, _copy(objects))}
        for object_id in plan_object_ids(episode):
            if "Sliced" in object_id.split("|")[-1]:
                counts["sliced"] += 1
                continue
            found = resolve_object_id(object_id, objects)
            how = "exact" if found == object_id else "unresolved" if found is None else "nearest"
            counts[how] += 1
            counts["adopted_exact"] += object_id in adopted
            if found is None:
                unresolved.append(f"{episode.source}: {object_id}")
    return counts, unresolved


def main(argv=None):
    parser = argparse.ArgumentParser(description="ALFRED episode checks and the generated benchmark.")
    sub = parser.add_subparsers(dest="command", required=True)
    check = sub.add_parser("check-ids", help="resolve every expert plan objectId in the restored scenes")
    check.add_argument("path", help="directory of traj_data.json, or .jsonl / .jsonl.gz")
    check.add_argument("--sample", type=int, default=0, help="check a fixed sample of this many episodes")
    check.add_argument("--seed", type=int, default=0)
    gen = sub.add_parser("generate", help="generate ALFRED-style episodes in the built-in house (tasks.py)")
    gen.add_argument("--n", type=int, required=True, help="number of episodes")
    gen.add_argument("--split", choices=("train", "unseen"), required=True,
                     help="unseen: ALFRED's 12 unseen rooms; train: the other 108")
    gen.add_argument("--seed", type=int, default=0)
    gen.add_argument("--out", required=True, help="output .jsonl.gz")
    export = sub.add_parser("export-slots", help="write generated instructions in the JointBERT layout")
    export.add_argument("path", help="generated .jsonl.gz")
    export.add_argument("--out", required=True, help="directory for {train,dev,test}/seq.in, seq.out, label")
    export.add_argument("--split", help="write everything to this one split (default: train/dev/test by episode)")
    export.add_argument("--with-task-desc", action="store_true", help="also export the task_desc sentences")
    export.add_argument("--limit", type=int, default=0,
                        help="keep this many sentences per split, evenly spread over the episodes (default: all)")
    args = parser.parse_args(argv)
    if args.command == "generate":
        import tasks
        records = tasks.generate(args.n, args.split, args.seed, log=sys.stderr)
        tasks.write_jsonl_gz(records, args.out)
        print(f"{len(records)} episodes ({args.split}, seed {args.seed}) written to {args.out}")
        return
    if args.command == "export-slots":
        import instructions
        opener = gzip.open if args.path.endswith(".gz") else open
        with opener(args.path, "rt") as f:
            records = [json.loads(line) for line in f if line.strip()]
        counts = instructions.export_slots(records, args.out, args.split, with_task_desc=args.with_task_desc,
                                            limit=args.limit)
        print(", ".join(f"{k}: {v} sentences" for k, v in sorted(counts.items())) + f" written under {args.out}")
        return
    episodes, skipped = load_episodes(args.path)
    if args.sample:
        episodes = fixed_sample(episodes, args.sample, args.seed)
    counts, unresolved = check_ids(episodes)
    named = counts["exact"] + counts["nearest"] + counts["unresolved"]
    print(f"{len(episodes)} episodes ({len(skipped)} skipped): {named} plan objectIds, "
          f"{counts['sliced']} more name slices made during the episode")
    for key in ("exact", "nearest", "unresolved", "adopted_exact"):
        print(f"  {key:14s} {counts[key]:6d}  {counts[key] / max(named, 1):7.2%}")
    for line in unresolved:
        print(f"  unresolved {line}")


if __name__ == "__main__":
    main()
