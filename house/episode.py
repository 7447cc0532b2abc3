"""ALFRED episodes in the built-in house: what ALFRED tracks beside THOR's metadata, the goal conditions
of the 7 task types, the metrics of `eval_task.py`, and `EpisodeEnv`, the wrapper the expert replay and
the agent act through (with `agent_view`, what the agent may see of an Event).
"""
import collections
import collections.abc
import copy
import re
import sys
import types
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from house import maps, scene, sim
from house.materials import DEFAULT_LOOK
from house.config import ALFRED_CAMERA
from house.alfred import (MAX_FAILS, MAX_STEPS, TASK_TYPES, BadRecord, _vec, resolve_object_id, restore_actions,
                          restore_objects)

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
            "scene": episode.floor_plan, "success": task_success(satisfied, total), "gc_satisfied": int(satisfied),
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
# ---------------------------------------------------------------------------------------------
# What the agent may see of an Event (docs/DESIGN.md, "What the agent sees, and why"): ALFRED's evaluation loop
# hands its model the frame only; here RGB, depth, lastActionSuccess and a failure reason with every
# objectId, instance name and number removed, plus, for the +GTSeg ablation, anonymous instances with
# their types.
OBJECT_ID = re.compile(r"[A-Za-z]+(?:\|[-+]?\d+(?:\.\d+)?){3}(?:\|[A-Za-z]+_\d+)?")
INSTANCE_NAME = re.compile(r"\b[A-Za-z]+_\w+")
"""THOR's object names: the type, an underscore and a suffix ('CounterTop_bafd4140', 'Mug_2')."""
NOT_TEXT = re.compile(r"[^A-Za-z !?'.,:-]")
"""What a failure reason may not contain once names are gone: digits, ids' bars, brackets, underscores."""


def failure_reason(message):
    """A failure message the agent may read: objectIds and instance names become 'the object', numbers
    (positions, angles, ranges) and every other character outside plain words are dropped.
    'Mug|+01.00|+00.90|-01.00 is not visible' -> 'the object is not visible';
    'CounterTop_bafd4140 is blocking Agent 0 from moving 0' -> 'the object is blocking Agent from moving'."""
    text = INSTANCE_NAME.sub("the object", OBJECT_ID.sub("the object", message or ""))
    return re.sub(r"\s+", " ", NOT_TEXT.sub(" ", text)).strip()


class Observation(collections.abc.Mapping):
    """What the agent is handed after a step: a read-only mapping with a fixed key set (eval.py's
    `observe` decides the keys of each ablation row). It cannot be written to, and every copy of it
    (`copy.copy`, `dict(obs)`) holds exactly the same keys."""

    __slots__ = ("_items",)

    def __init__(self, items):
        object.__setattr__(self, "_items", types.MappingProxyType(dict(items)))

    def __getitem__(self, key):
        return self._items[key]

    def __iter__(self):
        return iter(self._items)

    def __len__(self):
        return len(self._items)

    def __setattr__(self, name, value):
        raise AttributeError("an Observation is read-only")

    def __copy__(self):
        return self   # nothing in it can change

    def __deepcopy__(self, memo):
        return Observation(copy.deepcopy(dict(self._items), memo))

    def __repr__(self):
        return f"Observation({sorted(self._items)})"


def instance_type(name):
    """The type an instance name carries: 'Apple|..|..|..' -> Apple, 'Apple|..|AppleSliced_2' -> AppleSliced,
    and the house's 'Wall', 'Floor', 'Ceiling' as they are."""
    last = name.split("|")[-1]
    return last.split("_")[0] if "|" in name and not last[:1] in "+-0123456789" else name.split("|")[0]


def anonymous_instances(event):
    """(instances (H, W) int32, {id: type}): the ground-truth instance segmentation with its objectIds
    replaced by numbers 1..K in raster order of first appearance (0: a pixel of no known instance)."""
    seg = event.instance_segmentation_frame.astype(np.int64)
    keys = (seg[..., 0] << 16) | (seg[..., 1] << 8) | seg[..., 2]
    by_key = {(c[0] << 16) | (c[1] << 8) | c[2]: name for c, name in event.color_to_object_id.items()}
    uniq, first, inverse = np.unique(keys.ravel(), return_index=True, return_inverse=True)
    known = np.array([int(k) in by_key for k in uniq])
    order = np.argsort(np.where(known, first, np.iinfo(np.int64).max))
    number = np.zeros(len(uniq), np.int32)
    number[order[: known.sum()]] = np.arange(1, known.sum() + 1, dtype=np.int32)
    types = {int(number[u]): instance_type(by_key[int(uniq[u])]) for u in np.nonzero(known)[0]}
    return number[inverse].reshape(keys.shape), types


def agent_view(event, ground_truth_segmentation=False):
    """The observation the agent is handed: {'rgb', 'depth', 'lastActionSuccess', 'errorMessage'}, and
    with `ground_truth_segmentation` (the +GTSeg ablation) 'instances' and 'instance_types'."""
    meta = event.metadata
    view = {"rgb": event.frame, "depth": event.depth_frame, "lastActionSuccess": bool(meta["lastActionSuccess"]),
            "errorMessage": failure_reason(meta.get("errorMessage", ""))}
    if ground_truth_segmentation:
        view["instances"], view["instance_types"] = anonymous_instances(event)
    return view


# ALFRED's plans are THOR 2.1 action dicts; THOR 5.0 (and the house, which answers as THOR 5.0 does)
# names some arguments differently and rejects the ones it does not know.
ALFRED_ONLY_ARGUMENTS = {"ToggleObjectOn": ("forceVisible", "cleanObjectId", "coordinateObjectId", "coordinateReceptacleObjectId"),
                         "ToggleObjectOff": ("forceVisible", "cleanObjectId", "coordinateObjectId", "coordinateReceptacleObjectId"),
                         "TeleportFull": ("rotateOnTeleport",), "Teleport": ("rotateOnTeleport",)}


def alfred_action(action, camera=ALFRED_CAMERA):
    """An ALFRED (THOR 2.1) action dict as THOR 5.0 takes it, with ALFRED's settings passed explicitly as
    ALFRED's env/thor_env.py passes them, whatever the simulator's own defaults are: LookUp / LookDown
    by its 15 degrees and RotateLeft / RotateRight by 90; TeleportFull standing, with forceAction (ALFRED
    starts some agents where THOR 5.0's checks would refuse, e.g. on a bathtub's rim); PutObject's
    receptacle as `objectId` (THOR 2.1's `receptacleObjectId`, the held object's id dropped); THOR 2.1's
    extra toggle arguments dropped. An action already in THOR 5.0's form passes unchanged."""
    name = action.get("action")
    out = {k: v for k, v in action.items() if k not in ALFRED_ONLY_ARGUMENTS.get(name, ())}
    step = {"LookUp": camera.look_step, "LookDown": camera.look_step,
            "RotateLeft": camera.rotate_step, "RotateRight": camera.rotate_step}.get(name)
    if step is not None and "degrees" not in out:
        out["degrees"] = step
    if name == "TeleportFull":
        out.setdefault("standing", True)
        out.setdefault("forceAction", True)
    if name == "PutObject" and "receptacleObjectId" in out:
        out["objectId"] = out.pop("receptacleObjectId")
    return out


def knife_check(action, held):
    """ALFRED's slice rule (env/thor_env.py): SliceObject needs a knife in hand (THOR 5.0 does not)."""
    if action.get("action") == "SliceObject" and "Knife" not in (held or ""):
        return "Agent should be holding a knife before slicing."
    return None


class EpisodeEnv:
    """Restores `episode` through a THOR controller, then counts steps and failed actions, tracks ALFRED's
    cleaned / heated / cooled sets, and scores the goal conditions, all from the Events it gets back.
    `step(action_dict)` takes THOR actions with objectIds (the expert's plan); `interact(action, mask)`
    takes ALFRED's mask protocol (the agent's way: it never sees objectIds).

    `controller`: None (an in-process sim.House, the fastest), or anything with THOR's
    `reset(scene)` and `step(dict) -> Event`: an `ai2thor.controller.Controller` running the built-in
    house over FIFO or Unity AI2-THOR (built with ALFRED's camera, see house.controller.open_backend).
    The scene is restored with THOR's own actions as ALFRED's env/thor_env.py does (reset, SetObjectToggles,
    SetStateOfAllObjects, SetObjectPoses, then the episode's TeleportFull); `hints` adds the built-in
    house's receptacle and id hints to SetObjectPoses (False for Unity, which is sent THOR's plain action).
    `house` is the in-process sim.House (None behind a Controller); `look` its look ("plain" or "varied";
    a Controller's look is set by its own Initialize)."""

    def __init__(self, episode, width=None, height=None, camera=ALFRED_CAMERA, controller=None, hints=True,
                 look=DEFAULT_LOOK):
        self.episode, self.camera = episode, camera
        if controller is None:  # a new House starts reset to its room
            self.house = controller = sim.House(episode.floor_plan, width or camera.width, height or camera.height,
                                                camera.fov, camera_height=camera.camera_height, look=look)
        else:
            self.house = None
            controller.reset(episode.floor_plan)
        self.controller = controller
        for action in restore_actions(episode, hints):
            meta = controller.step(action).metadata
            if not meta["lastActionSuccess"]:
                raise ValueError(f"{action['action']}: {meta['errorMessage']}")
        self.event = controller.step(alfred_action(dict(episode.init_action), camera))
        if not self.event.metadata["lastActionSuccess"]:
            raise BadRecord("scene.init_action", self.event.metadata["errorMessage"])
        self.ids = {}  # plan objectId -> the scene's (THOR 2.1 ids onto a newer THOR's scene, by type)
        self.state = TaskState()
        self.steps, self.failures, self.stopped = 0, 0, False
        self.failed = []  # (action name, error message) of every failed action

    @property
    def held(self):
        """The objectId in the agent's hand (THOR's inventoryObjects), None when it is empty."""
        inventory = self.event.metadata.get("inventoryObjects") or []
        return inventory[0]["objectId"] if inventory else None

    @property
    def done(self):
        return self.stopped or episode_over(self.steps, self.failures)

    def scene_ids(self, action):
        """`action` with its objectIds as the scene names them: a plan id the scene lacks is matched by
        type and position (resolve_object_id), as the restore matches ALFRED's THOR 2.1 ids."""
        out = dict(action)
        for key in ("objectId", "receptacleObjectId"):
            object_id = out.get(key)
            if not object_id:
                continue
            if object_id not in self.ids:
                objects = self.event.metadata["objects"]
                self.ids[object_id] = object_id if any(o["objectId"] == object_id for o in objects) else \
                    resolve_object_id(object_id, objects) or object_id
            out[key] = self.ids[object_id]
        return out

    def step(self, action):
        """One low-level action (a THOR action dict); 'Stop' ends the episode without a step."""
        if action.get("action") == "Stop":
            self.stopped = True
            return self.event
        refused = knife_check(action, self.held)
        self.steps += 1
        if refused:
            self.failures += 1
            self.failed.append((action.get("action"), refused))
            return self.event
        try:
            self.event = self.controller.step(alfred_action(self.scene_ids(action), self.camera))
        except ValueError as err:  # the Controller raises for THOR's argument errors: a failed action
            self.failures += 1
            self.failed.append((action.get("action"), str(err)))
            return self.event
        meta = self.event.metadata
        if meta["lastActionSuccess"]:
            record_state_change(self.state, self.scene_ids(action), meta["objects"])
        else:
            self.failures += 1
            self.failed.append((action.get("action"), meta["errorMessage"]))
        self.state.held = self.held
        return self.event

    def interact(self, action, mask):
        """ALFRED's va_interact: the instance with the highest IoU with `mask` (H, W bool) in the
        instance segmentation, skipping the held object and things nothing can be done with (floor,
        walls), receives `action`. No candidate: a failed step."""
        target = mask_target(self.event, mask, self.held)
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
    return goal_conditions(episode, restore_objects(episode, scene.scene_objects(episode.floor_plan)), TaskState())[1]


def failure_cause(action, message):
    """A failure reason with objectIds reduced to their types, so causes can be counted."""
    words = [w.split("|")[0] if "|" in w else w for w in message.split()]
    return f"{action}: {' '.join(words)}"


def replay_one(episode, width=None, height=None, controller=None, hints=True, look=DEFAULT_LOOK):
    """Replay one episode's plan.low_actions through EpisodeEnv (on `controller` when given, see
    EpisodeEnv). Its record says where the episode was read ('source') and, as 'failure', the cause of
    the first failed action (or 'goal conditions not met (type)'; None on success). An episode the house
    cannot restore raises ValueError or KeyError; one whose start pose it refuses is a failed episode."""
    try:
        env = EpisodeEnv(episode, width, height, controller=controller, hints=hints, look=look)
    except BadRecord as err:     # the house cannot start the episode: a failed episode
        record = episode_record(episode, 0, goal_total(episode), 0)
        return {**record, "source": episode.source,
                "failure": failure_cause("TeleportFull (init_action)", str(err))}
    for a in episode.plan["low_actions"]:
        env.step(dict(a["api_action"]))
        if env.failed or env.done:
            break
    record = env.record()
    failure = (failure_cause(*env.failed[0]) if env.failed else
               None if record["success"] else f"goal conditions not met ({episode.task_type})")
    return {**record, "source": episode.source, "failure": failure}


def replay_expert(episodes, width=None, height=None, log=sys.stderr, backend="inprocess", look=DEFAULT_LOOK):
    """Replay each episode's plan.low_actions through EpisodeEnv (replay_one) on `backend` ('inprocess',
    'fifo': the built-in house behind the real Controller, 'unity': Unity AI2-THOR;
    house.controller.open_backend). Returns (records, failures, skipped): failures counts the cause of the
    first failed action of each failed episode (or 'goal conditions not met'); an episode that cannot be
    restored is reported in one line and skipped."""
    controller, hints = None, True
    if backend != "inprocess":
        from house.controller import open_backend
        controller, hints = open_backend(backend, width or ALFRED_CAMERA.width, height or ALFRED_CAMERA.height,
                                         look=look)
    try:
        return _replay(episodes, width, height, log, controller, hints, look)
    finally:
        if controller is not None:
            controller.stop()


def _replay(episodes, width, height, log, controller, hints, look=DEFAULT_LOOK):
    records, failures, skipped = [], collections.Counter(), []
    for n, episode in enumerate(episodes):
        try:
            record = replay_one(episode, width, height, controller, hints, look)
        except (ValueError, KeyError) as err:
            skipped.append(f"{episode.source}: {err}; skipped")
            print(skipped[-1], file=log)
            continue
        records.append(record)
        if record["failure"]:
            failures[record["failure"]] += 1
        if log is not None and (n + 1) % 25 == 0:
            done = sum(r["success"] for r in records)
            print(f"  {n + 1}/{len(episodes)} episodes, {done} succeeded", file=log, flush=True)
    return records, failures, skipped


# ---------------------------------------------------------------------------------------------
# What each ablation row's agent is handed (eval.py's rows; docs/DESIGN.md, "What the agent may see").
# `flags` is a row's: where its segmentation comes from and which map it plans on.
OBSERVATION_KEYS = frozenset({"rgb", "depth", "lastActionSuccess", "errorMessage"})
"""What every row's agent sees (docs/DESIGN.md: the frame, depth, success and a scrubbed failure reason)."""


def observation_keys(flags):
    """The exact key set a row's agent is handed: + GTSeg adds the anonymous instances, + PerfectMap the
    true egocentric map."""
    keys = set(OBSERVATION_KEYS)
    if flags["segmentation"] == "ground truth":
        keys |= {"instances", "instance_types"}
    if flags["map"] == "true":
        keys.add("true_map")
    return frozenset(keys)


class BoundaryError(RuntimeError):
    """An observation whose keys are not its row's: a bug in the evaluation, never one episode's failure."""


def check_observation(view, flags):
    """Raise BoundaryError naming the first key the row's agent may not be handed (or is missing)."""
    keys, allowed = set(view), observation_keys(flags)
    extra, missing = sorted(keys - allowed), sorted(allowed - keys)
    if extra:
        raise BoundaryError(f"the observation holds '{extra[0]}', which this row's agent may not see")
    if missing:
        raise BoundaryError(f"the observation lacks '{missing[0]}'")


def observe(env, flags, failed_before):
    """What the agent is handed after a step of `env` (an EpisodeEnv): agent_view, a failed mask made visible: a
    read-only Observation with exactly the row's keys (observation_keys)."""
    view = agent_view(env.event, flags["segmentation"] == "ground truth")
    if len(env.failed) > failed_before:
        view["lastActionSuccess"] = False
        view["errorMessage"] = failure_reason(env.failed[-1][1])
    if flags["map"] == "true":
        view["true_map"] = maps.true_map(env.house, None, map_anchor(env.house))
    return Observation(view)


def map_anchor(house):
    """house.maps.true_map needs a target type; the agent plans only on navigable / obstacle, so the
    static type of the smallest footprint is asked for (its cells count as obstacle)."""
    def area(o):
        lo, hi = scene.aabb(o)
        return float((hi - lo)[0] * (hi - lo)[2])
    return min((o for o in house.objects if not o.get("pickupable")), key=area)["objectType"]


class Step(NamedTuple):
    """What eval.run_episode's trace hook is handed after every action (the report, the figures and the
    one-instruction log read it): the observation the action was chosen on, the action, the observation
    it led to, and the agent's memory after choosing it, which holds its own segmentation of the frame,
    its map and its believed pose. `env` is the house, for pictures of the truth; the agent never sees it."""
    index: int
    """The episode's step count after the action (ALFRED does not count Stop)."""
    view: object
    action: object
    result: object
    memory: object
    env: object

    @property
    def success(self):
        return bool(self.result["lastActionSuccess"])

    @property
    def segmentation(self):
        return self.memory.segmentation

    @property
    def agent_map(self):
        return self.memory.nav
