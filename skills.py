"""The behaviours as skills (MoViLan Sec. 5, "Planning": the navigation and manipulation stacks).

A behaviour of the rule tree is a short list of operations (planner.Op, from planner.compose's table);
each operation is run by one skill: walk the sentence's own actions, go to / search for a type, pick up,
put, open, close, toggle, slice. A skill is `skill(agent, mem, op, view, stats) -> (action, mem)`: the
action to take now, or None when the operation finished or changed without acting (the agent then runs
the next one in the same step). Each skill's success test and recovery sit beside it: `after` reads
THOR's answer to the interaction a skill chose (THOR_FAILURES says what each failure text means).

The plan state (which behaviour, which operation, the path, the goals tried) is a record, `Plan`, changed
through the functions below (`advance`, `give_up`, `insert`, `set_op`). The agent's memory and its object
memory are in movilan.py and mapping.py; `agent` is the MoViLan instance (its configs and models).
"""
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

import planner
from mapping import agent_points, check_depth, forget_nearest, free_cells, known_rank, place_distance, rotate
from mapping import ObjectEntry, STRUCTURE
from planner import OPENABLE, Op

NAVIGATION = ("MoveAhead", "RotateLeft", "RotateRight", "LookUp", "LookDown")
INTERACTIONS = ("PickupObject", "PutObject", "OpenObject", "CloseObject", "ToggleObjectOn", "ToggleObjectOff",
                "SliceObject")
CLOSED_CONTAINERS = frozenset({"Fridge", "Microwave", "Cabinet", "Drawer", "Safe"})
"""Closed receptacles a small object may hide in: opened one after another when a search finds nothing."""
SINGLE_APPLIANCES = frozenset({"Fridge", "Microwave"})   # one per iTHOR kitchen
STATE_CHANGES = ("HeatObject", "CoolObject", "CleanObject")   # sub-goals that change the object they move
KNIVES = ("Knife", "ButterKnife")
SURFACES = ("CounterTop", "DiningTable", "SideTable", "Desk", "CoffeeTable", "Dresser", "Shelf", "Bed", "Sofa",
            "ArmChair")
"""Where the agent sets down what it holds when the hand must be freed (ours)."""

RULE_GROUPS = ("targeted_navigation", "search", "ranked_types", "placed", "slicing", "state_changes",
               "receptacle_state", "thor_answers", "segmentation_trust", "disambiguation")
"""The run-time rules in groups that share one cause (docs/agent_rules.md has each one's reason and its
worth on dev). AgentConfig.rules_off switches groups off to measure them; "disambiguation" (the paper's
call at run time) is off unless AgentConfig.rules_on names it."""


def rule(agent, group):
    """Whether the rule group `group` (RULE_GROUPS) is on for this agent."""
    cfg = agent.cfg
    return group in cfg.rules_on if group == "disambiguation" else group not in cfg.rules_off


# THOR's failure texts (errorMessage, compared in lower case) and what each means to a skill. Read in
# one place, `failure_kind`; the first matching substring counts.
IN_GOAL_STATE = "in goal state"       # the open, close or toggle it asked for already holds: done
CLOSED = "closed receptacle"          # a put into a receptacle that stands closed: open it first
CANNOT_PICK_UP = "cannot pick up"     # what the mask hit is not pickupable
WRONG_TYPE = "wrong type"             # what the mask hit cannot take the action at all
NOT_A_RECEPTACLE = "not a receptacle"  # what a put's mask hit holds nothing (a sink's rim, not its basin)
NOTHING_THERE = "nothing there"       # the mask hit no object (a false sighting)
THOR_FAILURES = (
    ("already open", IN_GOAL_STATE), ("already closed", IN_GOAL_STATE), ("already on", IN_GOAL_STATE),
    ("already off", IN_GOAL_STATE), ("not openable", IN_GOAL_STATE),
    ("is closed", CLOSED),
    ("canpickup", CANNOT_PICK_UP),
    ("not pickupable", WRONG_TYPE), ("not a receptacle", NOT_A_RECEPTACLE), ("not receptacle", NOT_A_RECEPTACLE),
    ("not an openable", WRONG_TYPE), ("not toggleable", WRONG_TYPE), ("canbesliced", WRONG_TYPE),
    ("not a valid object type to be placed", WRONG_TYPE),
    ("bad interact mask", NOTHING_THERE),
)


def failure_kind(message):
    """What a THOR failure text means (THOR_FAILURES), "" when it is none of those."""
    text = message.lower()
    return next((kind for part, kind in THOR_FAILURES if part in text), "")


def wrong_kind(message):
    """Whether a failure says the object cannot take the action at all ('must have the property
    CanPickup', 'NOT a receptacle', 'not an Openable object', ...): another ranked type is tried."""
    return failure_kind(message) in (CANNOT_PICK_UP, WRONG_TYPE, NOT_A_RECEPTACLE)


class Seen(NamedTuple):
    """An instance in view a skill acts on: its type, instance id and centre (metres, start frame)."""
    type: str
    id: int
    x: float
    z: float
    y: float


class Interaction(NamedTuple):
    """An interaction a skill chose: THOR's action, the pixel mask, and the object it is aimed at."""
    name: str
    mask: np.ndarray
    target: str
    x: float
    z: float
    y: float


# --- the plan state ---------------------------------------------------------------------------
@dataclass
class Plan:
    """Where the agent is in its behaviours."""
    ops: list = field(default_factory=list)
    """The running behaviour's operations (planner.Op)."""
    index: int = -1
    """Which behaviour is running (-1: none yet)."""
    at: int = 0
    """Which of its operations is running."""
    behaviour_start: int = 0
    op_start: int = 0
    """The step the current operation began (a search's detour to a container is cut off after
    cfg.search_steps)."""
    retries: int = 0
    walked: int = 0
    """Actions of the current hard / arbitrary navigation already taken."""
    wide: bool = False
    """The current operation may take the lower-ranked types of its argument (Behaviour.close): its search
    for the types the name most likely means has failed, or took cfg.narrow_steps."""
    path: list = field(default_factory=list)
    tried: set = field(default_factory=set)
    """Planning goals ((cell, heading), entry key) already tried for the current operation."""
    searched: set = field(default_factory=set)
    """(type, x, z, y) of the containers opened in the current search (a door swung open moves the centre
    of what is seen of it: same_opened tells whether a sighting is one of them)."""
    hint: tuple = ()
    """The place types the last GotoLocation named: the first containers a search opens."""


@dataclass
class Survey:
    """The panoramas the agent has taken (Sec. 3.1: four views, rotated into one map)."""
    panoramas: list = field(default_factory=list)
    """(x, z) metres where it took a panorama looking down (horizon > 0: the floor, tables, counters)."""
    level_panoramas: list = field(default_factory=list)
    """(x, z) metres where it took one at horizon 0 (wall cabinets, a microwave over the stove, high
    shelves, which a downward view never shows)."""
    surveyed: bool = False
    """The first survey (both panoramas where the episode starts) is done."""
    turns: int = 0
    """Rotations of the panorama under way (0: none)."""


def note(mem, message):
    """Log what the agent decided (eval.py prints it)."""
    mem.log.append((mem.steps, mem.plan.index, message))


def current_op(mem):
    plan = mem.plan
    return plan.ops[plan.at] if 0 <= plan.at < len(plan.ops) else None


def advance(mem):
    """The current operation is done: the next one starts afresh."""
    plan = mem.plan
    plan.at += 1
    plan.path, plan.tried, plan.retries, plan.walked, plan.wide = [], set(), 0, 0, False
    plan.op_start = mem.steps
    return mem


def give_up(mem, reason):
    """The running behaviour is given up (its remaining operations are skipped)."""
    mem.failed_behaviours.append((mem.plan.index, reason))
    note(mem, f"gave up: {reason}")
    mem.plan.at = len(mem.plan.ops)
    return mem


def insert(mem, op):
    """Run `op` before the current operation (a precondition or a recovery)."""
    plan = mem.plan
    plan.ops = plan.ops[:plan.at] + [op] + plan.ops[plan.at:]
    return mem


def set_op(mem, op):
    """Replace the current operation (narrowed to a place, or to fewer types)."""
    plan = mem.plan
    plan.ops = plan.ops[:plan.at] + [op] + plan.ops[plan.at + 1:]
    return mem


# --- dispatch ---------------------------------------------------------------------------------
def run(agent, mem, view, stats):
    """The current operation's next action, or None when it finished or changed without acting."""
    op = current_op(mem)
    action = panorama_step(agent, mem)
    if action is not None:
        return action, mem
    if op.why == "search" and mem.steps - mem.plan.op_start > agent.cfg.search_steps:
        note(mem, f"the {op.types[0]} to open takes too long to reach: going on")
        return None, advance(mem)
    match op.kind:
        case "look":
            return walk(mem, op)
        case "goto":
            return go_to(agent, mem, op, view, stats)
        case "pickup":
            return pick_up(agent, mem, op, view, stats)
        case "put":
            return put(agent, mem, op, view, stats)
        case "open":
            return open_receptacle(agent, mem, op, view, stats)
        case "close":
            return close_receptacle(agent, mem, op, view, stats)
        case "toggle":
            return interact(agent, mem, op, op.types, view, stats)
        case "slice":
            return slice_object(agent, mem, op, view, stats)
    raise ValueError(f"unknown operation kind {op.kind!r}")


# --- the skills -------------------------------------------------------------------------------
def walk(mem, op):
    """Hard / arbitrary navigation: the sentence's own actions, in order."""
    moves = [a for a in op.moves if a in NAVIGATION]
    if mem.plan.walked >= len(moves):
        return None, advance(mem)
    mem.plan.walked += 1
    return moves[mem.plan.walked - 1], mem


def go_to(agent, mem, op, view, stats):
    """Targeted navigation: done once an instance of the types is in view within reach."""
    if in_reach(agent, stats, op.types, mem, "goto") is not None:
        return None, advance(mem)
    return approach(agent, mem, op.types, stats, view=view)


def pick_up(agent, mem, op, view, stats):
    """Pick up the best-ranked type in reach. Done at once when it is in hand ("... and take it out
    again" after a heat; a piece counts as its whole's type); a full hand is emptied first; the pieces
    of what the agent cut are looked for where it cut."""
    types = op.types
    if mem.held and (mem.held in types or mem.held.removesuffix("Sliced") in types):
        return None, advance(mem)
    if mem.held and rule(agent, "slicing"):   # a hand holds one thing: the knife after a slice goes down first
        note(mem, f"putting the {mem.held} down to free the hand")
        return None, insert(mem, Op("put", "PutObject", SURFACES))
    types = likely(agent, mem, types)
    cut = next((p for p in reversed(mem.objects.slice_points) if p[0] in types), None)
    if cut is not None and not op.why and rule(agent, "slicing"):   # its pieces lie where it cut: only there
        op = op._replace(why="pieces", place=(cut[1], cut[2], agent.cfg.piece_radius, cut[3]))
        set_op(mem, op)
    types = tuple(t + "Sliced" for t in types if t in mem.objects.sliced) + tuple(types)
    return interact(agent, mem, op, types, view, stats)


def put(agent, mem, op, view, stats):
    """Put what is held into (onto) a receptacle of the ranked ones, the likely ones first; a closed
    openable one is opened first (`interact`)."""
    if not mem.held:
        return None, give_up(mem, "nothing held to put")
    return interact(agent, mem, op, likely(agent, mem, op.types), view, stats)


def open_receptacle(agent, mem, op, view, stats):
    """Open a receptacle; "open the fridge" once more is done when it stands open already."""
    if (not op.why and rule(agent, "receptacle_state")
            and any(o[0] in op.types and o[0] in SINGLE_APPLIANCES for o in mem.objects.opened)):
        return None, advance(mem)
    return interact(agent, mem, op, op.types, view, stats)


def close_receptacle(agent, mem, op, view, stats):
    """Close a receptacle: "close the door" means what the agent opened (of the ranked types, one it
    opened; none of them: the one it opened last); done when nothing stands open."""
    types = op.types
    if op.why == "after put":   # not resolved by a put (skills.after): nothing to close
        return None, advance(mem)
    if not op.why and rule(agent, "receptacle_state"):
        opened_list = mem.objects.opened
        if not opened_list:
            return None, advance(mem)
        opened = tuple(t for t in types if any(o[0] == t for o in opened_list))
        if opened and opened != tuple(types):   # "close it": of the ranked types, one the agent opened
            return None, set_op(mem, op._replace(types=opened))
        if not opened:
            last = opened_list[-1]
            op = Op("close", "CloseObject", (last[0],), "last opened",
                    (last[1], last[2], open_radius(agent.cfg, last[0])))
            set_op(mem, op)
            types = op.types
    return interact(agent, mem, op, types, view, stats)


def slice_object(agent, mem, op, view, stats):
    """Slice with a knife in hand (one is picked up first)."""
    if mem.held not in KNIVES and rule(agent, "slicing"):
        note(mem, "slicing needs a knife in hand: picking one up first")
        return None, insert(mem, Op("pickup", "PickupObject", KNIVES))
    return interact(agent, mem, op, op.types, view, stats)


def interact(agent, mem, op, types, view, stats):
    """The interaction step every manipulation skill ends in (Sec. 3.5): the best instance of `types` in
    view within reach gets THOR's action and its mask; none: walk towards one (`approach`)."""
    name, at = op.action, op.place or None
    stowed = name == "PickupObject" and op.why == "stowed"
    if stowed and any(t.endswith("Sliced") for t in types):   # a piece: what changed when it went in, first
        hit = where_put(agent, mem, types, op.place)                 # (a whole potato may lie in there too)
        if hit is not None:
            return hit, mem
    hit = in_reach(agent, stats, types, mem, name, at, view)
    if hit is None and stowed:
        hit = where_put(agent, mem, types, op.place)
        if hit is not None:
            return hit, mem
    if hit is None:
        return approach(agent, mem, types, stats, at, view)
    mask = view["instances"] == hit.id
    doors = rule(agent, "receptacle_state")
    if doors and op.kind == "put" and hit.type in OPENABLE and not is_open(agent, mem, hit.type, (hit.x, hit.z, hit.y)):
        name = "OpenObject"   # put into a closed receptacle: open it first
    if doors and name in ("OpenObject", "CloseObject") and hit.type in CLOSED_CONTAINERS:
        mask = face_mask(mask, np.asarray(view["depth"]), agent.cfg)
    return Interaction(name, mask, hit.type, hit.x, hit.z, hit.y), mem


# --- what THOR answered -----------------------------------------------------------------------
def after(agent, mem, success, message):
    """The memory after THOR's answer to the agent's last interaction: the skill's success test (the
    operation is done when THOR did what it asked) or its recovery."""
    last, op = mem.last, current_op(mem)
    if success:
        record_success(agent, mem, last)
        if op is not None and op.action == last.name:
            advance(mem)
            if last.name == "PutObject":
                resolve_after_put(agent, mem, last)
        return mem
    kind = failure_kind(message) if rule(agent, "thor_answers") else ""   # off: every failure is retried
    if kind == IN_GOAL_STATE and last.name in GOAL_STATES:
        return in_goal_state(agent, mem, last, op)
    note(mem, f"{last.name} on {last.target} failed: {message}")
    return recover(agent, mem, last, op, kind, message)


GOAL_STATES = {"OpenObject": "open", "CloseObject": "closed", "ToggleObjectOn": "on", "ToggleObjectOff": "off"}


def in_goal_state(agent, mem, last, op):
    """THOR refused an open, close or toggle because its goal state already holds ("can't toggle object
    on if it's already on!"): the operation is done, not failed, and the object memory learns the
    state (an object found open is open; one found closed is not among the opened)."""
    note(mem, f"the {last.target} is {GOAL_STATES[last.name]} already: done")
    at = (last.x, last.z, last.y)
    if last.name == "OpenObject":
        mem.objects.opened.append((last.target, *at))
        return advance(mem) if op is not None and op.action == "OpenObject" else mem
    if last.name == "CloseObject":
        mem.objects.opened = [o for o in mem.objects.opened if not same_opened(agent.cfg, o, last.target, at)]
    return advance(mem)


def record_success(agent, mem, last):
    """What a successful interaction changed: the hand, the object memory, what stands open."""
    objects, at = mem.objects, (last.x, last.z, last.y)
    if last.name == "PickupObject":
        mem.held = last.target
        near = [o for o in objects.entries if o.kind == last.target]
        if near:
            gone = min(near, key=lambda o: math.hypot(o.x - last.x, o.z - last.z))
            objects.entries = [o for o in objects.entries if o is not gone]
    elif last.name == "PutObject":
        behaviour = mem.behaviours[mem.plan.index]
        if behaviour.subgoal in STATE_CHANGES and rule(agent, "state_changes"):   # taken out where it went in
            mem.plan.ops = [stowed_at(o, last, agent.cfg) for o in mem.plan.ops]
        if behaviour.subgoal == "PutObject" and mem.held and rule(agent, "placed"):
            objects.placing = (mem.held, *at)   # marked where the next frame shows it (mark_placed)
        mem.held = ""
    elif last.name == "SliceObject":
        objects.sliced = objects.sliced + (last.target,)
        objects.slice_points = objects.slice_points + ((last.target, *at),)
    elif last.name == "OpenObject":
        objects.opened.append((last.target, *at))
    elif last.name == "CloseObject":   # a kitchen has one fridge and one microwave: closed is closed
        objects.opened = [o for o in objects.opened if not same_opened(agent.cfg, o, last.target, at)
                          and not (o[0] == last.target and last.target in SINGLE_APPLIANCES)]


def stowed_at(op, last, cfg):
    """An operation of a heat / cool / clean after its put: the pickup takes the thing where it went in;
    the faucet is the one of that basin, which runs water into it, not another."""
    if op.kind == "pickup":
        return op._replace(why="stowed", place=(last.x, last.z, cfg.stowed_search))
    if op.kind not in ("look", "goto", "put") and op.types == ("Faucet",):
        return op._replace(why="by the basin", place=(last.x, last.z, cfg.basin_radius))
    return op


def resolve_after_put(agent, mem, last):
    """The close after a successful put (planner.AFTER_PUT): close what it went into when that stands
    open (a fridge or a microwave always does), else drop the step."""
    kind = last.target
    needs = rule(agent, "receptacle_state") and (
        kind in SINGLE_APPLIANCES or kind in OPENABLE and is_open(agent, mem, kind, (last.x, last.z, last.y)))
    op = current_op(mem)
    if op is not None and op.why == "after put":
        mem.plan.ops = mem.plan.ops[:mem.plan.at] + mem.plan.ops[mem.plan.at + 1:]
    if needs:
        insert(mem, Op("close", "CloseObject", (kind,)))


def recover(agent, mem, last, op, kind, message):
    """A failed interaction whose goal state does not hold already (`kind`: what THOR_FAILURES says the
    message means): a closed receptacle is opened; a wrong type is ruled out there and the next ranked
    type tried; otherwise retried from elsewhere, and given up after cfg.max_retries."""
    name = last.name
    where = (last.target, last.x, last.z, last.y)
    objects = mem.objects
    if name == "PutObject" and kind == CLOSED:   # taken for one opened beside it: open it now
        objects.opened = [o for o in objects.opened if not same_opened(agent.cfg, o, last.target, where[1:])]
        return insert(mem, Op("open", "OpenObject", (last.target,), "closed", (last.x, last.z)))
    if mask_missed(agent, name, kind, last.target):
        # the mask hit something else (the U-Net's "Pot" on a microwave's door, a sink's rim around its
        # basin). That sighting is ruled out and forgotten; the type stays, retried below.
        rule_out(mem, where)
        mem.plan.path = []
    elif op is not None and op.kind not in ("look", "goto") and kind in (CANNOT_PICK_UP, WRONG_TYPE, NOT_A_RECEPTACLE):
        rule_out(mem, where)
        rest = tuple(t for t in op.types if t != last.target)   # the wrong one of the ranked types
        if rest:
            set_op(mem, op._replace(types=rest))
            mem.plan.path, mem.plan.tried = [], set()
            return mem
        if op.kind != "put" and name == "PickupObject":   # nothing else to try (a wrong mask retries below)
            return give_up(mem, f"{name}: no ranked type takes it ({message})")
    return retry(agent, mem, last, kind, message)


def mask_missed(agent, name, kind, target):
    """Whether THOR's refusal says the mask missed `target` rather than that the type cannot take the
    action: a pickup refused as not pickupable, or a put refused as "NOT a receptacle", of a type the
    knowledge graph has seen picked up, or seen things put into."""
    lies_on = (agent.graph or {}).get("lies_on", {})
    if name == "PickupObject" and kind == CANNOT_PICK_UP:
        return target in lies_on
    return name == "PutObject" and kind == NOT_A_RECEPTACLE and any(target in r for r in lies_on.values())


def rule_out(mem, where):
    """THOR said the thing the mask hit at `where` (type, x, z, y) cannot take the action: what the
    segmentation calls that type there is something else; that sighting is forgotten and ignored."""
    objects = mem.objects
    objects.ruled_out = objects.ruled_out + [where]
    objects.entries = forget_nearest(objects.entries, *where)


def retry(agent, mem, last, kind, message):
    """Try again from another pose (not from here); give the behaviour up after cfg.max_retries."""
    plan = mem.plan
    plan.retries += 1
    plan.tried.add(("here", xz(agent, mem.pose), mem.pose.heading))
    if kind == NOTHING_THERE:   # nothing there: a false sighting of the segmentation
        mem.objects.entries = forget_nearest(mem.objects.entries, last.target, last.x, last.z, last.y)
    if plan.retries > agent.cfg.max_retries:
        return give_up(mem, f"{last.name} failed {plan.retries} times: {message}")
    return mem


# --- what the skills look for -----------------------------------------------------------------
def xz(agent, pose):
    """The agent's (x, z) in metres of the start frame, rounded to the centimetre."""
    return (round(pose.x_cell * agent.map_cfg.cell, 2), round(pose.z_cell * agent.map_cfg.cell, 2))


def open_radius(cfg, kind):
    """Metres within which a sighting of `kind` is the instance the agent opened: a fridge's or a
    microwave's centre moves with its door when it opens, a drawer's or a cabinet's little (ours)."""
    return cfg.appliance_open_radius if kind in SINGLE_APPLIANCES else cfg.open_radius


def same_opened(cfg, entry, kind, at):
    """Whether an entry (type, x, z, y) of the receptacles the agent opened is the instance of `kind` seen
    at `at` (x, z[, y]): near enough across the floor (open_radius) and, for drawers and cabinets stacked
    one over another, at the same height (within cfg.stack_gap)."""
    if entry[0] != kind or math.hypot(entry[1] - at[0], entry[2] - at[1]) >= open_radius(cfg, kind):
        return False
    return len(at) < 3 or kind in SINGLE_APPLIANCES or abs(entry[3] - at[2]) < cfg.stack_gap


def is_open(agent, mem, kind, at):
    return any(same_opened(agent.cfg, o, kind, at) for o in mem.objects.opened)


def face_mask(mask, depth, cfg):
    """A door's mask without what stands in front of it: the pixels no nearer than cfg.face_margin metres
    before the mask's median depth (a pepper shaker on the counter below a wall cabinet, taken by the
    learned segmentation for part of it, would otherwise win ALFRED's mask protocol: 'not an Openable
    object')."""
    d = depth[mask]
    if d.size == 0:
        return mask
    face = mask & (depth >= float(np.median(d)) - cfg.face_margin)
    return face if face.sum() >= cfg.face_pixels else mask


def likely(agent, mem, types):
    """The ranked types of a behaviour's argument (a pickup's object, a put's receptacle) the agent looks
    for first: those its name most likely means (Behaviour.close), until the search for them fails
    (plan.wide) or takes cfg.narrow_steps; a lower-ranked type in view ("toilet paper" for "the box of
    tissues", the toilet for "the toilet paper holder") is no reason to stop looking."""
    b = mem.behaviours[mem.plan.index]
    close = getattr(b, "close", ())
    arg = next((i for i, ranked in enumerate(b.objects) if tuple(ranked) == tuple(types)), None)
    if (mem.plan.wide or arg is None or arg >= len(close) or not rule(agent, "ranked_types")
            or mem.steps - mem.plan.behaviour_start >= agent.cfg.narrow_steps):
        return types
    return tuple(types[:close[arg]])


def set_aside(agent, mem, there, kind, x, z, y):
    """Whether a sighting or entry of `kind` at (x, z, y) is not to be acted on: it lies in one of the
    receptacles `there` (destination), or THOR has refused an action on a `kind` the segmentation saw
    within cfg.ruled_out_radius of it (objects.ruled_out)."""
    cfg = agent.cfg
    return (any(math.hypot(x - dx, z - dz) < cfg.destination_radius for dx, dz in there)
            or any(w[0] == kind and math.dist(w[1:], (x, z, y)) < cfg.ruled_out_radius
                   for w in mem.objects.ruled_out))


def widen(mem, likely_types, ranked):
    """Let the operation take the lower-ranked of its `ranked` types (its search for the likely ones
    failed); None, mem for the act loop to run it again."""
    mem.plan.wide = True
    note(mem, f"no {likely_types} found: trying {ranked}")
    return None, mem


def destination(agent, mem, name):
    """(x, z) of the remembered receptacles the pickup's object is to be put into by the next put
    (its best-ranked known type): an object already lying there is not the one to fetch (a pick-two
    task's first object, or one that was there from the start), until the search fails (plan.wide).
    A heat, cool or clean before that put changes the object: a pot on the stove that goes back there
    cooled is the one to fetch."""
    if name != "PickupObject" or mem.plan.wide or not rule(agent, "placed"):
        return []
    later = next((b for b in mem.behaviours[mem.plan.index + 1:]
                  if b.subgoal in ("PutObject", "PickupObject") + STATE_CHANGES), None)
    if later is None or later.subgoal != "PutObject" or len(later.objects) < 2:
        return []
    entries = mem.objects.entries
    kinds = known_rank(tuple(later.objects[1]), entries, placed=True)[:1]
    return [(o.x, o.z) for o in entries if o.kind in kinds and o.kind not in SURFACES]


def in_reach(agent, stats, types, mem, name="", at=None, view=None):
    """The best instance (Seen) of the first type (in rank order) in view within reach: most pixels
    within reach; for a pickup not one the agent placed itself, for an open not one it opened, for a
    close the one it opened; `at` (x, z[, radius]): only the instance there. None when there is none."""
    if ("here", xz(agent, mem.pose), mem.pose.heading) in mem.plan.tried:
        return None
    cfg, entries = agent.cfg, mem.objects.entries
    placed = [(o.kind, o.x, o.z) for o in entries if o.placed]
    there = destination(agent, mem, name)
    need = cfg.receptacle_pixels if name in ("PutObject", "OpenObject", "CloseObject") else cfg.min_pixels
    for kind in known_rank(types, entries, placed=name != "PickupObject"):
        fits = list(candidates(agent, mem, stats, kind, name, at, need, there, placed))
        best = max(fits, default=None, key=lambda f: f[0])
        if len(fits) > 1 and name == "PickupObject" and view is not None:
            best = agent.grounded(mem, view, kind, fits) or best
        if best is not None:
            return Seen(kind, *best[1:])
    if name == "PickupObject" and at is not None and rule(agent, "slicing"):
        return piece(agent, mem, stats, types, at)
    return None


def candidates(agent, mem, stats, kind, name, at, need, there, placed):
    """(score, id, x, z, y) of each instance of `kind` in view that the interaction `name` may take, in
    the frame's order: enough pixels within reach, not set aside, at the operation's place, and for a
    pickup not a thing the agent placed, for an open not one it opened, for a put into what it set down
    itself (a movable receptacle) that one; a close scores the one it opened first."""
    radius = agent.cfg.placed_radius
    for s in stats:
        if s.type != kind or s.near < need or set_aside(agent, mem, there, kind, s.x, s.z, s.y):
            continue
        if at is not None and place_distance(at, s.x, s.z, s.y) > (at[2] if len(at) > 2 else agent.cfg.place_radius):
            continue
        mine = [math.hypot(p[1] - s.x, p[2] - s.z) < radius for p in placed if p[0] == kind]
        if name == "PickupObject" and any(mine):
            continue
        was_opened = is_open(agent, mem, kind, (s.x, s.z, s.y))
        if name == "OpenObject" and was_opened:
            continue
        if name == "PutObject" and mine and not any(mine):
            continue   # into the bowl it set down itself, not another one
        yield (s.near + (10 ** 6 if name == "CloseObject" and was_opened else 0), s.id, s.x, s.z, s.y)


def piece(agent, mem, stats, types, at):
    """A piece (Seen) of what the agent sliced, lying where it cut, whatever class the learned
    segmentation gives it: a sliced potato's pieces are a few pixels each and come out as "Shelf" or
    "Bowl". The instance nearest the place, small, not a knife (the one that cut often lies beside
    them), not a door; None when the operation has no such place or nothing there. Where it put a piece
    into a fridge or a microwave (the centre of the pixels that put changed), only within
    cfg.stowed_radius: the next small thing in there is as often a lettuce or a loaf."""
    cfg, op = agent.cfg, current_op(mem)
    cut = [t for t in types if t in mem.objects.sliced]
    if not cut or not op.place or op.why not in ("pieces", "stowed") or len(at) < 4:
        return None   # (a place with a height: where it cut, or the centre of what its put changed)
    radius = at[2] if op.why == "pieces" else cfg.stowed_radius
    near = [(place_distance(at, s.x, s.z, s.y), s.id, s.x, s.z, s.y) for s in stats
            if s.near >= cfg.min_pixels and s.pixels <= cfg.piece_pixels and s.type not in KNIVES
            and s.type not in OPENABLE and s.type not in STRUCTURE and place_distance(at, s.x, s.z, s.y) <= radius
            and not any(math.dist(w[1:], (s.x, s.z, s.y)) < cfg.piece_ruled_out for w in mem.objects.ruled_out)]
    if not near:
        return None
    _, k, x, z, y = min(near)
    note(mem, f"taking the instance where the {cut[0]} was cut for a piece")
    return Seen(cut[0] + "Sliced", k, x, z, y)


def remember_put(agent, mem, mask, depth):
    """After a put: the pixels it changed, and their centre; a later pickup of the thing (after a heat
    or a cool: its operation is "stowed") looks for it there, not anywhere near the receptacle."""
    cfg, objects = agent.cfg, mem.objects
    objects.put_mask = ()
    if mask.sum() < cfg.put_pixels:
        return mem
    X, Z, Y = agent_points(check_depth(depth), mem.pose.horizon, agent.map_cfg)
    if math.hypot(float(X[mask].mean()), float(Z[mask].mean())) < cfg.reach - cfg.reach_margin:
        objects.put_mask = (mask, mem.pose)   # within reach: that mask can take it out again from here
    wx, wz = rotate(float(X[mask].mean()), float(Z[mask].mean()), mem.pose.heading)
    x, z = mem.pose.x_cell * agent.map_cfg.cell + wx, mem.pose.z_cell * agent.map_cfg.cell + wz
    y = float(Y[mask].mean())
    mem.plan.ops = [o._replace(place=(x, z, cfg.piece_radius, y)) if o.why == "stowed" else o
                    for o in mem.plan.ops]
    if objects.placing:   # the thing is marked placed where it changed the frame, not near the receptacle
        objects.placing = (objects.placing[0], x, z, y, True)
    return mem


def where_put(agent, mem, types, at):
    """The pickup of what the agent put into a fridge or a microwave to cool or heat it, when the
    segmentation names nothing of its types in there: the pixels that changed when it put the thing
    down, if it still stands where it did (an interaction by ALFRED's mask protocol, the mask its own
    observation); None otherwise. Used once."""
    cfg, objects = agent.cfg, mem.objects
    if not objects.put_mask or objects.put_mask[1] != mem.pose:
        return None
    mask, objects.put_mask = objects.put_mask[0], ()
    kind = next((t + "Sliced" for t in types if t in objects.sliced), types[0])
    note(mem, f"taking what changed where it put the {kind}")
    return Interaction("PickupObject", mask, kind, at[0], at[1], cfg.stowed_height)


# --- go to / search ---------------------------------------------------------------------------
def approach(agent, mem, types, stats, at=None, view=None):
    """One action towards a pose from which an instance of `types` is in view within reach: follow
    the current path, or plan one with A* to the goals around the remembered instances (4 sides of
    each, nearest first), or search (panorama, unexplored places, closed containers)."""
    plan = mem.plan
    if plan.path:
        return plan.path.pop(0), mem   # a MoveAhead that fails registers a collision and drops the path
    cells = free_cells(mem.nav, mem.amap, mem.pose)
    state = ((mem.pose.x_cell, mem.pose.z_cell), int(mem.pose.heading) % 360)
    op = current_op(mem)
    entries = approach_entries(agent, mem, op, types, at)
    goals = goal_poses(agent, mem, entries, cells)
    if state in goals:   # at a goal: turn the camera towards the object, then look
        action = face(agent, mem, goals[state], state)
        if action is not None:
            return action, mem
        plan.tried.add((state, goals[state].key))
        return approach(agent, mem, types, stats, at, view)
    path = planner.astar(cells, state, set(goals)) if goals else None   # over the seen floor (Sec. 3.4)
    if path:
        plan.path = path[1:]
        return path[0], mem
    for g in goals:
        plan.tried.add((g, goals[g].key))
    return search(agent, mem, known_rank(types, mem.objects.entries, placed=op.kind != "pickup"), cells, state, view)


def approach_entries(agent, mem, op, types, at):
    """The remembered instances an approach may walk to, best-ranked first: of the types the memory
    knows (known_rank), not set aside, at the operation's place; a put goes to what it set down itself;
    a stowed thing or a piece not seen yet: where it should be."""
    cfg, pick = agent.cfg, op.kind == "pickup"
    types = known_rank(types, mem.objects.entries, placed=not pick)   # as in_reach
    there = destination(agent, mem, "PickupObject" if pick else "")
    entries = [o for o in mem.objects.entries if o.kind in types and not (pick and o.placed)
               and (at is None or place_distance(at, o.x, o.z, o.y) < (at[2] if len(at) > 2 else cfg.place_radius))
               and not set_aside(agent, mem, there, o.kind, o.x, o.z, o.y)]
    entries.sort(key=lambda o: types.index(o.kind))
    if op.kind == "put" and any(o.placed for o in entries):   # into the bowl it set down itself
        entries = [o for o in entries if o.placed]
    if not entries and op.place and op.why in ("stowed", "pieces"):   # not seen there yet: go to where
        p = op.place
        entries = [ObjectEntry(types[0], p[0], p[1], p[3] if len(p) > 3 else cfg.unseen_height, key=-1)]
    return entries


def face(agent, mem, o, state):
    """LookUp / LookDown until the camera points at the entry `o` from the goal cell; None when it does."""
    cfg, r = agent.cfg, agent.map_cfg.cell
    dist = math.hypot(o.x - state[0][0] * r, o.z - state[0][1] * r)
    want = math.degrees(math.atan2(agent.map_cfg.camera_height - o.y, max(dist, 0.1)))
    want = min(max(round(want / cfg.look_step) * cfg.look_step, cfg.horizons[0]), cfg.max_face_down)
    return look_to(mem, want)


def goal_poses(agent, mem, entries, cells):
    """Planning goal -> object entry: the untried goals of each entry (4 sides, `goals`), best-ranked first."""
    out = {}
    for o in entries:
        for g in goals_around(agent, o, cells):
            if (g, o.key) not in mem.plan.tried and g not in out:
                out[g] = o
    return out


def goals_around(agent, o, cells):
    """Planning goals for an object entry: (cell, heading) with the cell free, cfg.stand_min to
    cfg.stand_max metres from the object and the heading the one of four that faces it."""
    cfg, r = agent.cfg, agent.map_cfg.cell
    reach = int(math.ceil(cfg.stand_max / r))
    ci, ck = round(o.x / r), round(o.z / r)
    out = []
    for i in range(ci - reach, ci + reach + 1):
        for k in range(ck - reach, ck + reach + 1):
            if (i, k) not in cells:
                continue
            dx, dz = o.x - i * r, o.z - k * r
            if not cfg.stand_min <= math.hypot(dx, dz) <= cfg.stand_max:
                continue
            heading = int(round(math.degrees(math.atan2(dx, dz)) / 90.0)) % 4 * 90
            off = abs((math.degrees(math.atan2(dx, dz)) - heading + 180) % 360 - 180)
            if off <= cfg.max_off:
                out.append(((i, k), heading))
    return out


def look_to(mem, horizon):
    """LookUp / LookDown towards `horizon` degrees, None when there."""
    if mem.pose.horizon < horizon:
        return "LookDown"
    if mem.pose.horizon > horizon:
        return "LookUp"
    return None


def panorama_step(agent, mem):
    """The next rotation of a panorama under way, or of the first survey where the episode starts
    (both panoramas: the room's first map); None when neither is under way."""
    s = mem.survey
    if s.turns:
        s.turns -= 1
        if s.turns == 0:
            (s.level_panoramas if mem.pose.horizon <= 0 else s.panoramas).append(xz(agent, mem.pose))
            mem.plan.path = []
        return "RotateRight"
    if not s.surveyed:
        action = survey(agent, mem)
        if action is not None:
            return action
        s.surveyed = True
    return None


def survey(agent, mem, types=()):
    """The next action of the panoramas where the agent stands (None when both are taken and the camera
    is back at the walking horizon): four views looking down (cfg.start_horizon), then four at
    horizon 0, since a view 30 degrees down never shows what stands above the camera."""
    cfg, s = agent.cfg, mem.survey
    here = xz(agent, mem.pose)
    levels = ((s.panoramas, cfg.start_horizon), (s.level_panoramas, 0.0))
    for done, horizon in levels if rule(agent, "search") else levels[:1]:
        if all(math.hypot(here[0] - px, here[1] - pz) > cfg.panorama_spacing for px, pz in done):
            action = look_to(mem, horizon)
            if action is None:
                s.turns = 3
                note(mem, f"panorama at horizon {horizon:.0f}" + (f", searching for {types}" if types else ""))
                action = "RotateRight"
            return action
    return look_to(mem, cfg.start_horizon)


def open_to_search(mem, types, containers, here):
    """Insert an operation that opens the nearest of `containers` (then the search goes on)."""
    o = min(containers, key=lambda o: math.hypot(o.x - here[0], o.z - here[1]))
    mem.plan.searched.add((o.kind, round(o.x, 2), round(o.z, 2), round(o.y, 2)))
    note(mem, f"searching for {types}: opening a {o.kind}")
    insert(mem, Op("open", "OpenObject", (o.kind,), "search", (o.x, o.z)))
    mem.plan.op_start, mem.plan.path = mem.steps, []
    return None, mem


def search(agent, mem, types, cells, state, view=None):
    """Nothing to plan to: a panorama here, then the nearest unexplored free place, then the closed
    containers (opened in turn), then (when it is on) the paper's disambiguation; nothing left: give the
    operation up."""
    here, op = xz(agent, mem.pose), current_op(mem)
    if op.why == "search":
        note(mem, f"the {types[0]} to open is out of reach: going on")
        return None, advance(mem)
    action = survey(agent, mem, types)
    if action is not None:
        return action, mem
    containers = [o for o in mem.objects.entries if o.kind in CLOSED_CONTAINERS
                  and not any(same_opened(agent.cfg, w, o.kind, (o.x, o.z, o.y)) for w in mem.plan.searched)
                  and not is_open(agent, mem, o.kind, (o.x, o.z, o.y))]
    if not rule(agent, "search"):
        containers = []
    hinted = [o for o in containers if o.kind in mem.plan.hint]
    if hinted and op.kind != "goto":   # the place the instruction named, opened first
        return open_to_search(mem, types, hinted, here)
    action = explore(agent, mem, types, cells, state)
    if action is not None:
        return action, mem
    if not mem.plan.wide and op.kind == "put" and likely(agent, mem, op.types) != tuple(op.types):
        return widen(mem, types, op.types)   # no likely receptacle in the room: the others before opening doors
    if containers and op.kind != "goto":
        return open_to_search(mem, types, containers, here)
    if op.kind == "goto":
        note(mem, f"no {types} found: going on")
        return None, advance(mem)
    if not mem.plan.wide and op.kind == "pickup" and (
            likely(agent, mem, op.types) != tuple(op.types) or destination(agent, mem, "PickupObject")):
        return widen(mem, types, op.types)   # the likelier types are nowhere: the lower-ranked ones now count
    other = agent.disambiguated(mem, op, view) if rule(agent, "disambiguation") and op.why != "disambiguated" else None
    if other is not None:   # the words name a type the agent has seen by another name
        note(mem, f"no {types} found: the words mean the {other} (disambiguation)")
        mem.plan.tried, mem.plan.wide = set(), False
        return None, set_op(mem, op._replace(types=(other,), why="disambiguated"))
    return None, give_up(mem, f"no {types} found")


def explore(agent, mem, types, cells, state):
    """The first action of a path to the nearest free place no panorama was taken near, or None."""
    cfg, r = agent.cfg, agent.map_cfg.cell
    cost = planner.path_costs(cells, state)
    far = [(c, s) for s, c in cost.items() if ("explore", s[0]) not in mem.plan.tried and all(
        math.hypot(s[0][0] * r - px, s[0][1] * r - pz) > cfg.explore_spacing for px, pz in mem.survey.panoramas)]
    if not far:
        return None
    _, goal = min(far)
    path = planner.astar(cells, state, {goal})
    mem.plan.tried.add(("explore", goal[0]))
    if not path:
        return None
    mem.plan.path = path[1:]
    note(mem, f"searching for {types}: exploring {goal[0]}")
    return path[0]
