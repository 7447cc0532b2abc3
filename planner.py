"""The paper's planning module (Sec. 3.5) on the agent's own map and words, in three parts:

1. A* over (cell, heading) states, and the breadth-first costs the expert uses to choose a pose. A state
   is ((i, k), heading): the reachable 0.25 m cell (x = 0.25 i, z = 0.25 k) and the yaw in degrees (0 looks
   along +z, 90 along +x, as THOR's `rotation.y`). Actions are THOR's MoveAhead, RotateLeft and
   RotateRight, one unit of cost each (ALFRED's expert counts low-level actions).

       actions = astar(house.reachable_cells, ((0, 0), 90), {((4, 2), 0)})  # ['MoveAhead', ..., 'RotateLeft']

2. From instructions to behaviours: object names -> ranked house types (with the knowledge graph of
   Sec. "Semantic object priors", mined from slot-labelled instructions by `python train.py graph`) and
   the rule tree of high-level behaviours (Sec. "Planning"). Pure functions of the parse (models.parse),
   the mined tables and the words.

       model, tokenizer = models.load_joint_bert("checkpoints/lang.pt")
       graph = load_graph("checkpoints/graph.json")
       for sentence_behaviours in behaviours_for_annotation(model, tokenizer, task_desc, high_descs, graph):
           ...   # one list of Behaviour per sentence, in order

3. The composition table: `compose(b)` gives the operations the agent's skills run (skills.py), e.g. heat =
   open the microwave, put, close, toggle on, toggle off, open, pick up, close.
"""
import heapq
import json
import math
from collections import deque
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import NamedTuple

import numpy as np

from tokenizer import (ALL_VERBS, CARRY_VERBS, DETERMINERS, FROM_WORDS, LINKS, LOOK_DOWN, LOOK_UP, LOOK_VERBS, NO_THING,
                       NUMBERS, OPEN_VERBS, PART_OF_PLACE, PART_WORDS, PUT_RELATIONS, THING_PARTS, VAGUE, VERB_OF, VERBS,
                       metadata_types, normalise, singular, split_camel)

HEADING_STEP = {0: (0, 1), 90: (1, 0), 180: (0, -1), 270: (-1, 0)}  # one MoveAhead in cells (di, dk)
HORIZONS = (-30, -15, 0, 15, 30, 45, 60)  # THOR camera horizons (positive looks down), 15 degree steps


def successors(cells, state):
    """(action, next state) pairs of a state; MoveAhead only into a reachable cell."""
    (i, k), heading = state
    yield "RotateLeft", ((i, k), (heading - 90) % 360)
    yield "RotateRight", ((i, k), (heading + 90) % 360)
    di, dk = HEADING_STEP[heading]
    if (i + di, k + dk) in cells:
        yield "MoveAhead", ((i + di, k + dk), heading)


def astar(cells, start, goals):
    """Shortest list of actions ('MoveAhead', 'RotateLeft', 'RotateRight') from `start` to any state
    in `goals`, or None when none can be reached. `cells`: the reachable (i, k) cells.

    Unit costs; the heuristic is the Manhattan distance in cells to the nearest goal cell, admissible
    because one MoveAhead changes it by at most 1 and a rotation not at all (Hart, Nilsson and
    Raphael 1968). Ties are broken by insertion order, so the result is deterministic."""
    goals = set(goals)
    if not goals:
        return None
    goal_cells = np.array(sorted({cell for cell, _ in goals}))

    def h(state):
        return int(np.abs(goal_cells - state[0]).sum(1).min())

    frontier = [(h(start), 0, 0, start)]
    came_from = {start: None}
    cost = {start: 0}
    pushed = 1
    while frontier:
        _, g, _, state = heapq.heappop(frontier)
        if state in goals:
            return _unwind(came_from, state)
        if g > cost[state]:
            continue  # a stale entry: a cheaper way here was found after it was pushed
        for action, nxt in successors(cells, state):
            if nxt not in cost or g + 1 < cost[nxt]:
                cost[nxt] = g + 1
                came_from[nxt] = (state, action)
                heapq.heappush(frontier, (g + 1 + h(nxt), g + 1, pushed, nxt))
                pushed += 1
    return None


def _unwind(came_from, state):
    actions = []
    while came_from[state] is not None:
        state, action = came_from[state]
        actions.append(action)
    return actions[::-1]


def path_costs(cells, start):
    """The number of actions from `start` to every reachable state (breadth-first search over the
    states as integers, 4 * cell number + heading number, with their successors listed once per room)."""
    order, successor = _state_graph(frozenset(cells))
    number = {cell: n for n, cell in enumerate(order)}
    if start[0] not in number:  # off the grid: search the (cell, heading) states themselves
        return _breadth_first(start, lambda state: [nxt for _, nxt in successors(cells, state)])
    cost = _breadth_first(4 * number[start[0]] + start[1] // 90, lambda s: [t for t in successor[s] if t >= 0])
    return {(order[s // 4], 90 * (s % 4)): c for s, c in sorted(cost.items())}


def _breadth_first(first, neighbours):
    """{state: number of steps from `first`} for every state reachable through `neighbours(state)`."""
    cost, queue = {first: 0}, deque([first])
    while queue:
        state = queue.popleft()
        for nxt in neighbours(state):
            if nxt not in cost:
                cost[nxt] = cost[state] + 1
                queue.append(nxt)
    return cost


@lru_cache(maxsize=8)
def _state_graph(cells):
    """The cells in order and, per state 4 * cell number + heading / 90, its RotateLeft, RotateRight
    and MoveAhead successor (-1: no reachable cell ahead)."""
    order = sorted(cells)
    number = {cell: n for n, cell in enumerate(order)}
    successor = []
    for n, (i, k) in enumerate(order):
        for j in range(4):
            di, dk = HEADING_STEP[90 * j]
            ahead = number.get((i + di, k + dk), -1)
            successor.append((4 * n + (j - 1) % 4, 4 * n + (j + 1) % 4, 4 * ahead + j if ahead >= 0 else -1))
    return order, successor


def horizon_actions(current, target):
    """LookUp / LookDown actions (15 degrees each) from one camera horizon to another."""
    steps = int(round((target - current) / 15))
    return ["LookDown"] * steps if steps > 0 else ["LookUp"] * -steps


# --- from instructions to behaviours -------------------------------------------------------
SUBGOALS = ("GotoLocation", "PickupObject", "PutObject", "ToggleObject", "HeatObject", "CoolObject",
            "CleanObject", "SliceObject")
NAVIGATION_ONLY = ("Navigate", "Look")  # scored as GotoLocation (ALFRED has no such sub-goal)


@dataclass(frozen=True)
class Behaviour:
    """One high-level behaviour of the rule tree: what the agent does for (part of) a sentence."""
    subgoal: str
    """One of ALFRED's SUBGOALS, OpenObject / CloseObject, the navigation-only "Navigate" (hard /
    arbitrary: `actions` says what) and "Look", or "NoOp" when the sentence says nothing doable (`note` says why)."""
    branch: str
    """The rule-tree branch: hard_nav, arbitrary_nav, targeted_nav, manip_2, manip_1, manip_0 ("" for NoOp)."""
    objects: tuple
    """Per argument a ranked tuple of house types: the object (a GotoLocation's place), then a put's
    receptacle or the appliance / tool of CONTAINER_OF (heat, cool, clean, slice); scoring reads as
    many as ALFRED's sub-goal has arguments."""
    actions: tuple = ()
    """Low-level actions for hard / arbitrary navigation and Look ("RotateLeft", "MoveAhead", ...)."""
    toggle: str = ""
    """"on" / "off" for ToggleObject."""
    words: dict = field(default_factory=dict)
    """The slot-labelled words for grounding: slot label -> words, plus "object" / "place" -> the words
    of the phrase each argument was read from (empty when it came from the context)."""
    sentence: str = ""
    note: str = ""
    """Where an argument came from when the sentence did not say it ("held", "next sentence", "goal"),
    or why a NoOp is one."""
    close: tuple = ()
    """Per argument, how many of its leading types score within PlannerConfig.close_ratio of the best
    (a name with several candidate types, "knife": Knife and ButterKnife); the agent takes the first of
    them that is in view, and a lower-ranked type only once its search for these has failed."""


# --- words ----------------------------------------------------------------------------------
def house_types(graph=None):
    """The object types of the house: from the graph JSON when given, else from the procthor package's
    metadata of the 120 iTHOR rooms (read once)."""
    if graph and graph.get("types"):
        return list(graph["types"])
    return list(metadata_types())


# Names annotators use for a type beyond its own words (type_words already gives "apple", "butter
# knife", "cellphone"), from ALFRED's sentences: a word may name several types, most likely first;
# the scene settles which (the agent takes the first candidate it sees).
NAMES = {
    "refrigerator": ("Fridge",), "freezer": ("Fridge",), "couch": ("Sofa",), "loveseat": ("Sofa",),
    "trash": ("GarbageCan",), "trashcan": ("GarbageCan",), "trash can": ("GarbageCan",), "garbage": ("GarbageCan",),
    "bin": ("GarbageCan",), "recycling bin": ("GarbageCan",), "wastebasket": ("GarbageCan",),
    "counter": ("CounterTop",), "island": ("CounterTop",), "kitchen island": ("CounterTop",),
    "sink": ("SinkBasin", "Sink"), "basin": ("SinkBasin", "BathtubBasin"), "tub": ("BathtubBasin",),
    "bathtub": ("BathtubBasin", "Bathtub"), "bath": ("BathtubBasin",), "stove": ("StoveBurner",),
    "burner": ("StoveBurner",), "oven": ("Microwave", "StoveBurner"), "range": ("StoveBurner",),
    "table": ("DiningTable", "SideTable", "CoffeeTable", "Desk"), "kitchen table": ("DiningTable",),
    "end table": ("SideTable",), "nightstand": ("SideTable",), "night stand": ("SideTable",),
    "bedside table": ("SideTable",), "stand": ("SideTable", "TVStand"), "knife": ("Knife", "ButterKnife"),
    "lamp": ("DeskLamp", "FloorLamp"), "light": ("DeskLamp", "FloorLamp"), "phone": ("CellPhone",),
    "remote": ("RemoteControl",), "key": ("KeyChain",), "soap": ("SoapBar", "SoapBottle"), "sponge": ("DishSponge",),
    "rag": ("Cloth",), "towel": ("HandTowel", "Cloth", "Towel"), "washcloth": ("Cloth",), "loaf": ("Bread",),
    "glass": ("Cup",), "cup": ("Cup", "Mug"), "mug": ("Mug", "Cup"), "coffee cup": ("Mug",), "tv": ("Television",),
    "coffee maker": ("CoffeeMachine",), "coffeemaker": ("CoffeeMachine",), "chair": ("ArmChair", "Chair"),
    "recliner": ("ArmChair",), "bureau": ("Dresser",), "chest": ("Dresser",), "salt": ("SaltShaker",),
    "pepper": ("PepperShaker",), "shaker": ("SaltShaker", "PepperShaker"),
    "bottle": ("SoapBottle", "WineBottle", "GlassBottle", "SprayBottle"), "wine": ("WineBottle",), "disc": ("CD",),
    "disk": ("CD",), "card": ("CreditCard",), "clock": ("AlarmClock",), "alarm": ("AlarmClock",),
    "racket": ("TennisRacket",), "racquet": ("TennisRacket",), "bat": ("BaseballBat",), "ball": ("BasketBall",),
    "figurine": ("Statue",), "sculpture": ("Statue",), "tissue": ("TissueBox",), "tissues": ("TissueBox",),
    "paper": ("ToiletPaper", "Newspaper"), "roll": ("ToiletPaper", "PaperTowelRoll"), "magazine": ("Newspaper",),
    "cupboard": ("Cabinet",), "shelf": ("Shelf", "ShelvingUnit"), "bookshelf": ("Shelf",), "plant": ("HousePlant",),
    "computer": ("Laptop",), "notebook": ("Laptop", "Book"), "skillet": ("Pan",), "frying pan": ("Pan",),
    "spoon": ("Spoon", "Ladle"), "scoop": ("Ladle",), "teapot": ("Kettle",), "can": ("GarbageCan", "WateringCan"),
    "spray": ("SprayBottle",), "cleaner": ("SprayBottle",), "potty": ("Toilet",), "box": ("Box", "TissueBox"),
    "cardboard box": ("Box",), "cart": ("Cart",), "hamper": ("LaundryHamper",), "cabbage": ("Lettuce",),
    "pen": ("Pen", "Pencil"), "marker": ("Pen",), "cushion": ("Pillow",), "footstool": ("Ottoman", "Footstool"),
    "dish": ("Plate", "Bowl"), "holder": ("HandTowelHolder", "ToiletPaperHanger"), "hanger": ("ToiletPaperHanger",),
    "tap": ("Faucet",),
}


def type_words(types):
    """Every type's own names: its words ("butter knife"), joined ("butterknife"), lowercase -> [types]."""
    return _type_words(tuple(types))


@lru_cache(maxsize=8)
def _type_words(types):
    names = {}
    for t in types:
        words = split_camel(t)
        for key in {" ".join(words), "".join(words), t.lower(), phrase_key(words)}:
            names.setdefault(key, []).append(t)
    return names


def phrase_key(words):
    """The lookup key of an object phrase: singular lowercase words, part words ("slice of") and
    articles dropped: ["slices", "of", "Apple"] -> "apple"."""
    keep = [singular(w.lower()) for w in words if w.lower() not in ("the", "a", "an", "of", "some")]
    while len(keep) > 1 and keep[0] in PART_WORDS:
        keep = keep[1:]
    return " ".join(keep)


def similarity(a, b):
    """How alike two words are: the cosine of their pretrained all-MiniLM-L6-v2 embeddings, each word
    embedded bare (models.label_similarity with the template "{}": relation words such as "grab" and
    "take" are not objects in a room). models is imported here, not with planner."""
    import models
    return float(models.label_similarity([a], [b], template="{}")[0, 0])


@lru_cache(maxsize=4096)
def label_scores(phrase, types):
    """{type: cosine} of a phrase that no name list knows against every house type's name
    (models.label_similarity: MiniLM embeddings of "the <phrase> in the room" and of the type's words)."""
    import models
    return dict(zip(types, models.label_similarity([phrase], list(types))[0].tolist()))


def split_compound(word, known):
    """An annotator's run-together name cut where the lists know it ("trashbin" -> ["trash", "bin"],
    "coffeemug" -> ["coffee", "mug"]): the word itself when known(word) or no cut has a known tail; else
    the cut whose two words are a known phrase, else the one with the longest known tail."""
    if known(word) or len(word) < 6:
        return [word]
    cuts = [(word[:i], word[i:]) for i in range(3, len(word) - 2)]
    whole = [c for c in cuts if known(" ".join(c))]
    tails = [c for c in cuts if known(c[1])]
    best = whole[0] if whole else max(tails, key=lambda c: len(c[1])) if tails else None
    return list(best) if best else [word]


def name_candidates(words, role="object", graph=None, k=6, room=None, cfg=None):
    """Ranked house types (at most k) that the words of a target_obj / refinement_obj span (with its
    attributes) may name, with scores. role: "object" (what is picked up, heated, toggled...) or
    "place" (where to go or put).

    A hierarchical estimate of P(type | phrase): the prior is the hand-written NAMES and the types' own
    words on the longest suffix of the phrase they know ("small side table" -> "side table"), a type's
    own name first; each suffix the mined table knows (graph["names"][role], P(type | phrase, kind of
    room) mixed by P(kind | annotation), see train.py graph), from the head word to the whole phrase,
    then updates it as counts n against cfg.name_pseudo_count pseudo-counts of what came before, so
    phrases with many aligned uses follow the data ("knife" -> ButterKnife 53%, Knife 46% in ALFRED
    train) and rare ones the lists. A phrase nothing knows gets the most similar type names by label
    comparison (models.label_similarity, a softmax over cosines)."""
    cfg = cfg or PlannerConfig()
    types = house_types(graph)
    ws = phrase_key(words).split()
    own = type_words(types)
    mined = (graph or {}).get("names", {}).get(role, {})
    whole = " ".join(ws)

    def known(phrase):
        return phrase in own or phrase in NAMES or phrase in mined
    if len(ws) > 1 and ws[-1] in THING_PARTS and not any(known(p) for p in (whole, whole.replace(" ", ""))):
        ws = ws[:-1]  # "fridge door" -> "fridge"; "shower door" is a type
    if not ws or all(w in THING_PARTS | PART_WORDS | NO_THING for w in ws) and " ".join(ws) not in NAMES:
        return []  # "the door", "the slice", "the right": the context says of what
    if len(ws) == 1:
        ws = split_compound(ws[0], known)
    suffixes = [" ".join(ws[i:]) for i in range(len(ws))]  # longest first
    hand = {}
    for phrase in suffixes:
        for cand in (phrase, phrase.replace(" ", "")):  # "trash can" and "trashcan"
            names = own.get(cand, []) + [t for t in NAMES.get(cand, ()) if t in types]
            for rank, t in enumerate(dict.fromkeys(names)):
                hand[t] = max(hand.get(t, 0.0), 1.0 / (1 + rank))
        if hand:
            break
    score = _norm1(hand)
    by_room = (graph or {}).get("names_by_room", {})
    for phrase in reversed(suffixes):  # the head word first, the whole phrase last
        if phrase not in mined:
            continue
        table = dict(mined[phrase])
        n = sum(table.values())
        if room:  # P(type | phrase) = sum over room kinds of P(kind | annotation) P(type | phrase, kind)
            mix = {}
            for kind, p in room.items():
                for t, q in _norm1(by_room.get(kind, {}).get(role, {}).get(phrase) or table).items():
                    mix[t] = mix.get(t, 0.0) + p * q
            table = mix
        q, a = _norm1(table), cfg.name_pseudo_count
        score = {t: (n * q.get(t, 0.0) + a * score.get(t, 0.0)) / (n + a) for t in set(q) | set(score)} if score else q
    if not score:  # a name in no list: the most similar type names (label comparison)
        sims = label_scores(" ".join(ws), tuple(types))
        top = max(sims.values())
        score = {t: math.exp((s - top) / cfg.label_temperature) for t, s in sims.items()}
    ranked = sorted(score.items(), key=lambda kv: (-kv[1], kv[0]))
    return ranked[:k]


# --- the rule tree (the paper's figure: navigation stack, manipulation stack) ---------------
MANIPULATIONS = ("PickupObject", "PutObject", "ToggleObject", "HeatObject", "CoolObject", "CleanObject",
                 "SliceObject")
CONTAINER_OF = {"HeatObject": ("Microwave",), "CoolObject": ("Fridge",), "CleanObject": ("SinkBasin",),
                "SliceObject": ("Knife", "ButterKnife")}
OBJ_SLOTS = ("target_obj", "refinement_obj")
ATTR_OF = {"target_attri": "target_obj", "refinement_attri": "refinement_obj"}


def object_spans(words, slots):
    """The object phrases of a parse: [(label, start, end, words)], attributes joined to the object
    they precede, "X of Y" with a part word X ("slice of apple", "set of keys") read as one phrase."""
    spans, i = [], 0
    while i < len(words):
        label = slots[i]
        if label in OBJ_SLOTS or label in ATTR_OF:
            j = i
            obj = ATTR_OF.get(label, label)
            while j < len(words) and (slots[j] == obj or ATTR_OF.get(slots[j]) == obj):
                j += 1
            if j == i + 1 or any(slots[x] == obj for x in range(i, j)):
                spans.append([obj, i, j, words[i:j]])
            i = j
        else:
            i += 1
    merged = []
    for s in spans:
        if (merged and s[1] - merged[-1][2] == 1 and words[merged[-1][2]] == "of"
                and singular(merged[-1][3][-1]) in PART_WORDS | {"box", "bar", "bottle", "roll", "pair"}):
            merged[-1] = [merged[-1][0], merged[-1][1], s[2], merged[-1][3] + ["of"] + s[3]]
        else:
            merged.append(s)
    return [tuple(s) for s in merged]


def keyword_spans(words, graph=None):
    """Object phrases found by name alone (for words the slot model left as O): the longest runs of
    words that a name list knows."""
    known = set(NAMES) | set(type_words(house_types(graph))) | set((graph or {}).get("names", {}).get("object", {}))
    spans, i = [], 0
    while i < len(words):
        for n in (3, 2, 1):
            key = phrase_key(words[i:i + n])
            if i + n <= len(words) and key and (key in known or key.replace(" ", "") in known):
                spans.append(("target_obj", i, i + n, words[i:i + n]))
                i += n
                break
        else:
            i += 1
    return spans


def is_verb(words, slots, j):
    """Whether words[j] starts an action: a verb of the lexicon that the slot model labels as an action,
    or that opens the sentence or follows "and" / "then" / "to"."""
    w = words[j]
    if w not in ALL_VERBS:
        return False
    if w in ("light", "power", "set", "rest", "back", "stand", "sit", "move", "return", "pull") and slots[j] not in (
            "action_navi", "action_n_navi"):
        return j == 0
    if VERB_OF.get(w) == "SliceObject" and j and words[j - 1] not in LINKS:
        return False  # "the apple slice", "a slice of bread": a noun
    return (slots[j] in ("action_navi", "action_n_navi") or j == 0
            or words[j - 1] in LINKS | {"next", "finally", "first"})


def clauses(words, slots):
    """Split a sentence at its actions: [(start, end)], each holding one verb (the first may hold none)."""
    starts = [0]
    for j in range(1, len(words)):
        if is_verb(words, slots, j) and any(is_verb(words, slots, x) for x in range(starts[-1], j)):
            starts.append(j)
    return list(zip(starts, starts[1:] + [len(words)]))


def _count(words):
    """The number of steps a phrase says ("3 steps", "two steps", "a few steps"), or None."""
    for j, w in enumerate(words):
        if w.isdigit():
            return min(int(w), 20)
        if w in NUMBERS and w not in ("a", "an") and j + 1 < len(words):
            return NUMBERS[w]
        if w in ("a", "an") and j + 1 < len(words) and words[j + 1] in ("step", "pace"):
            return 1
    return None


def navigation_actions(words):
    """Hard / arbitrary navigation: low-level actions for the turns and steps the words say, and whether
    they were exact (hard) or vague (arbitrary)."""
    actions, hard, vague = [], False, False
    for j, w in enumerate(words):
        if w in ("around", "back") and (j == 0 or words[j - 1] in ("turn", "spin", "go", "head", "walk", "come", "pivot", "rotate")):
            actions += ["RotateLeft", "RotateLeft"]
            hard = True
        elif w in ("left", "right") and any(v in words[max(0, j - 4):j] for v in
                                            ("turn", "hang", "make", "veer", "rotate", "pivot", "face")):
            actions.append("RotateLeft" if w == "left" else "RotateRight")
            hard = True
        elif w in LOOK_UP | LOOK_DOWN and j and words[j - 1] in LOOK_VERBS:
            actions.append("LookUp" if w in LOOK_UP else "LookDown")
            hard = True
        elif w in ("step", "steps", "pace", "paces", "feet", "foot", "meters", "metres", "yards"):
            n = _count(words[max(0, j - 3):j + 1])
            actions += ["MoveAhead"] * (n if n is not None else 3)
            hard, vague = hard or n is not None and not any(x in VAGUE for x in words[max(0, j - 3):j]), vague or n is None
        elif w in ("forward", "ahead", "straight", "forwards") and "MoveAhead" not in actions and not any(
                x in words for x in ("step", "steps")):
            actions += ["MoveAhead"] * 3
            vague = True
    return tuple(actions), hard and not vague


def _slot_words(words, slots, a, b):
    out = {}
    for j in range(a, b):
        if slots[j] != "O":
            out.setdefault(slots[j], []).append(words[j])
    return out


def clause_behaviour(words, slots, intent, a, b, graph=None):
    """The rule tree on one clause words[a:b] (one action): returns (subgoal, branch, spans, extra) where
    spans are the clause's object phrases and extra holds toggle / actions; the arguments are read from
    the spans (and the context) by `_clause_arguments`."""
    ws, ss = words[a:b], slots[a:b]
    spans = [(lab, i + a, j + a, w) for lab, i, j, w in object_spans(ws, ss)]
    if not spans:
        spans = [(lab, i + a, j + a, w) for lab, i, j, w in keyword_spans(ws, graph)]
    v = next((words[j] for j in range(a, b) if is_verb(words, slots, j)), "")  # the clause's verb
    nxt = set(ws)
    one = "manip_1" if spans else "manip_0"  # a toggle or an open acts on one thing
    if v in LOOK_VERBS and nxt & (LOOK_UP | LOOK_DOWN):
        actions, _ = navigation_actions(ws)
        return "Look", "manip_0", [], {"actions": actions}
    if v == "turn" or v in VERBS["ToggleObject"]:
        on_off = [w for k, w in enumerate(ws) if w in ("on", "off") and (
            (k and ws[k - 1] == v) or k + 1 == len(ws) or ws[k + 1] not in DETERMINERS)]  # "turn on the lamp", not "on your right"
        directions = {"left", "right", "around", "back"} & nxt
        if on_off and (not directions or ws.index(on_off[0]) < min(ws.index(d) for d in directions)):
            return "ToggleObject", one, spans, {"toggle": on_off[0]}
        if v != "turn":
            return "ToggleObject", one, spans, {"toggle": "on"}
    subgoal = VERB_OF.get(v)  # carry and bring name no manipulation: they walk with what is held
    j = ws.index(v) if v in ws else 0
    after = ws[j + 1] if j + 1 < len(ws) else ""
    if v in ("take", "make", "hang") and set(ws[j + 1:j + 4]) & {"step", "steps", "left", "right", "turn", "u"} and (
            after in NUMBERS or after.isdigit() or after in (
                "another", "big", "small", "few", "step", "steps", "left", "right", "sharp", "quick")):
        subgoal = None  # "take a step", "take a left": navigation
    if v == "return" and after in ("to", "back", "over") or v == "get" and after in (
            "to", "over", "closer", "near", "in", "back"):
        subgoal = None  # "return to the sink", "get closer to the bed": navigation
    if v in CARRY_VERBS and not nxt & {"from", "out", "off", "up"}:
        to = [k for k, w in enumerate(ws) if w in ("to", "towards", "toward") and k > j + 1]
        if any(k + 1 < len(ws) and ws[k + 1] not in ALL_VERBS and not set(ws[k + 1:k + 3]) & {"left", "right", "side"}
               and ws[k - 1] not in ("next", "close", "closest", "adjacent", "nearest", "up") for k in to):
            subgoal = None  # carrying what is held to a place ("take the apple to the fridge"): navigation
    if v in VERBS["PutObject"] and v in CARRY_VERBS and intent == "navigation":
        subgoal = None
    if v in OPEN_VERBS:
        return "OpenObject" if v == "open" else "CloseObject", one, spans, {}
    if subgoal is None and not v and intent == "n_navigation" and spans:
        subgoal = "PickupObject"  # no verb the lexicon knows: guess from the words
    if subgoal is None:
        actions, hard = navigation_actions(ws)
        if spans:
            return "GotoLocation", "targeted_nav", spans, {"actions": actions}
        if not actions and not v:
            return "NoOp", "", [], {"note": "no action and no object the house knows"}
        return "Navigate", "hard_nav" if hard else "arbitrary_nav", [], {"actions": actions or ("MoveAhead",) * 3}
    n = len(spans)
    return subgoal, "manip_2" if n >= 2 else "manip_1" if n == 1 else "manip_0", spans, {}


# --- arguments: names, the held object, the last receptacle, the goal sentence ----------------
@dataclass(frozen=True)
class PlannerConfig:
    """Weights of the evidence that ranks an argument's types (chosen on ALFRED train annotations of
    rooms('training'); the paper gives none)."""
    held_weight: float = 1.0
    """The held object's ranking, for what is put, heated, cooled or cleaned."""
    goal_weight: float = 0.3
    """Types the goal sentence (task_desc) names, added to candidates an argument already has."""
    next_weight: float = 2.0
    """For GotoLocation: the place the next sentence acts on (its receptacle, the microwave of heat...)."""
    top: int = 6
    """Candidates kept per argument."""
    close_ratio: float = 0.5
    """A type scoring at least this share of the best type's score is one the name may well mean
    (Behaviour.close; ours, a round value)."""
    name_pseudo_count: float = 3.0
    """Pseudo-counts of the hand-written names (and of a phrase's shorter suffixes) against the aligned
    uses mined for the phrase (name_candidates)."""
    label_temperature: float = 0.05
    """Softmax temperature over the cosines of label comparison for a name in no list (SimCSE's 0.05)."""


def _norm1(scores):
    total = sum(scores.values())
    return {t: s / total for t, s in scores.items()} if total > 0 else {}


def _norm(scores):
    top = max(scores.values(), default=0.0)
    return {t: s / top for t, s in scores.items()} if top > 0 else {}


def _ranked(scores, k):
    return tuple(t for t, _ in sorted(scores.items(), key=lambda kv: (-kv[1], kv[0]))[:k])


def _add(into, scores, weight, only=None):
    for t, s in _norm(scores).items():
        if only is None or t in only:
            into[t] = into.get(t, 0.0) + weight * s
    return into


def _candidates(span, role, graph, cfg, room=None):
    return dict(name_candidates(span[3], role, graph, cfg.top, room, cfg)) if span else {}


def _whole(span, spans, words):
    """"the top shelf of the cart" / "the shelf in the fridge": the place is the cart, the fridge."""
    if span is None or singular(span[3][-1].lower()) not in PART_OF_PLACE:
        return span
    after = [s for s in spans if s[1] >= span[2]]
    if after and after[0][1] - span[2] in (1, 2) and words[span[2]] in ("of", "in", "inside", "on"):
        return after[0]
    return span


def _arguments(subgoal, spans, words, a, b, role_graph):
    """Which span is the object and which the place / receptacle: the interaction hierarchy of the
    paper's example ("place the book on the table to the right of the lamp": the book is moved, the
    table receives it, the lamp only says where)."""
    rel = next((j for j in range(a, b) if words[j] in PUT_RELATIONS | FROM_WORDS), None)
    before = [s for s in spans if rel is None or s[1] < rel]
    after = [s for s in spans if rel is not None and s[1] > rel]
    if subgoal == "GotoLocation":
        to = next((j for j in range(a, b) if words[j] in ("to", "towards", "toward", "at", "by", "near")), None)
        later = [s for s in spans if to is not None and s[1] > to]
        targets = [s for s in (later or spans) if s[0] == "target_obj"]
        return None, _whole((targets or later or spans)[0], spans, words)
    if subgoal in ("PutObject", "PickupObject"):
        obj = next((s for s in before if s[0] == "target_obj"), before[0] if before else None)
        place = after[0] if after else None
        if obj is None and place is None and spans:
            obj = spans[0]
        if subgoal == "PutObject" and obj is not None and place is None and len(spans) > 1:
            place = next(s for s in spans if s is not obj)
        return obj, _whole(place, spans, words)
    own = CONTAINER_OF.get(subgoal, ())
    for s in spans:
        if not set(_ranked(dict(name_candidates(s[3], "object", role_graph)), 1)) & set(own):
            return s, None
    return None, None


def _context_place(behaviour_record):
    """The place a behaviour acts on, for the GotoLocation before it (ALFRED goes to the receptacle of
    the next interaction): scores of types."""
    sub, objs, where = behaviour_record["subgoal"], behaviour_record["scores"], behaviour_record["where"]
    if sub == "PutObject":
        return objs[1]
    if sub == "PickupObject":
        return where
    if sub in ("HeatObject", "CoolObject", "CleanObject"):
        return {CONTAINER_OF[sub][0]: 1.0}
    if sub in ("ToggleObject", "SliceObject", "OpenObject", "CloseObject"):
        return objs[0] if objs else {}
    return {}


ROOM_KINDS = {0: "kitchen", 2: "living_room", 3: "bedroom", 4: "bathroom"}  # FloorPlan number // 100


def room_kind(sentences, graph=None):
    """P(kind of room | the annotation's words), naive Bayes over the words the graph counted per kind of
    room (kitchen, living_room, bedroom, bathroom); {} without a graph. The kind settles names like
    "table" (a dining table in a kitchen, a side table in a bedroom)."""
    counts = (graph or {}).get("room_words")
    if not counts:
        return {}
    words = [singular(w) for ws in sentences for w in ws]
    vocab = len({w for c in counts.values() for w in c}) + 1
    logp = {}
    for kind, c in counts.items():
        total = sum(c.values())
        logp[kind] = math.log(total) + sum(math.log((c.get(w, 0) + 1) / (total + vocab)) for w in words
                                           if any(w in other for other in counts.values()))
    top = max(logp.values())
    z = sum(math.exp(v - top) for v in logp.values())
    return {kind: math.exp(v - top) / z for kind, v in logp.items()}


def lies_on(graph, obj_type):
    """Where the knowledge graph says an object usually lies (receptacle type -> count)."""
    return dict((graph or {}).get("lies_on", {}).get(obj_type, {}))


def is_receptacle(type_name, graph=None):
    """Whether ALFRED's plans ever put something on or in the type (the graph's node roles); without a
    graph every type may be one."""
    nodes = (graph or {}).get("nodes")
    return not nodes or bool(nodes.get(type_name, {}).get("receptacle"))


def _receptacle(place, place_span, spans, obj, state, graph, cfg):
    """Where a put goes, and a note when not the place the sentence names first: a landmark (a type
    nothing is ever put on, or the object itself: "next to the other phone") gives way to a receptacle
    named after it ("... the lamp, on the night stand"), else to the receptacle opened before ("open
    the fridge, put the egg on the top shelf"), else to the last place; so does no place at all."""
    top = _ranked(place, 1)
    landmark = bool(top) and (not is_receptacle(top[0], graph) or top == _ranked(obj, 1))
    part = place_span is not None and singular(place_span[3][-1]) in PART_OF_PLACE
    if landmark:
        for s in spans:
            if s[1] >= place_span[2]:
                later = _candidates(s, "place", graph, cfg, state.get("room"))
                if later and is_receptacle(_ranked(later, 1)[0], graph) and _ranked(later, 1) != _ranked(obj, 1):
                    return later, "receptacle after the landmark"
    if state.get("opened") and (landmark or part or not place):
        return dict(state["opened"]), "opened"
    if (landmark or not place) and state["last_place"]:
        return dict(state["last_place"]), "last place"
    return place, ""


def _record(subgoal, branch="", scores=(), actions=(), toggle="", words=None, note=""):
    """A behaviour record: a Behaviour still holding its arguments' score tables ({type: score}) and,
    for a pickup, where its object lies ("where"), which the GotoLocation before it goes to."""
    return {"subgoal": subgoal, "branch": branch, "scores": list(scores), "where": {}, "actions": tuple(actions),
            "toggle": toggle, "words": dict(words or {}), "note": note}


def _sentence_records(words, slots, intent, state, graph, cfg, goal):
    """Behaviour records of one sentence, one per action clause (then composed: put in the microwave +
    turn it on = heat), updating the context state."""
    records, held_before = [], dict(state["held"])
    parts = clauses(words, slots) or [(0, 0)]
    for a, b in parts:
        subgoal, branch, spans, extra = clause_behaviour(words, slots, intent, a, b, graph)
        rec = _record(subgoal, branch, (), extra.get("actions", ()), extra.get("toggle", ""),
                      _slot_words(words, slots, a, b), extra.get("note", ""))
        if subgoal not in ("NoOp", "Navigate", "Look"):
            obj, place, notes = _clause_arguments(rec, spans, words, a, b, state, graph, cfg, goal)
            if subgoal in MANIPULATIONS and a > 0 and words[a - 1] == "to" and any(
                    r["subgoal"] in ("GotoLocation", "Navigate") for r in records):
                notes.append("purpose")  # "walk to the counter to pick up the knife": the sentence is the walk
            if (subgoal == "PickupObject" and obj and state["held"] and _ranked(obj, 1) == _ranked(state["held"], 1)
                    and len(parts) > 1):
                notes.append("carried")  # "take the egg and turn around": the egg is already held
            rec["note"] = ", ".join(notes)
            _remember(state, rec, obj, place)
        records.append(rec)
    return _compose(records, words, state.get("goal_states", frozenset()), held_before)


def _clause_arguments(rec, spans, words, a, b, state, graph, cfg, goal):
    """Fill in the score tables of one action clause's arguments: the types its phrases name, else the
    held object (what is put, heated, cooled or cleaned) or the last one named; a put's receptacle
    (_receptacle); the goal sentence's names weighted in. Returns (object, place, notes)."""
    subgoal = rec["subgoal"]
    obj_span, place_span = _arguments(subgoal, spans, words, a, b, graph)
    obj = _candidates(obj_span, "object", graph, cfg, state.get("room"))
    place = _candidates(place_span, "place", graph, cfg, state.get("room"))
    for key, span in (("object", obj_span), ("place", place_span)):
        if span is not None:
            rec["words"][key] = list(span[3])
    notes = []
    if subgoal in ("PutObject", "HeatObject", "CoolObject", "CleanObject") and state["held"]:
        obj = _add(_norm(obj), state["held"], cfg.held_weight)
        notes.append("held")
    elif not obj and subgoal in ("PickupObject", "SliceObject", "ToggleObject", "OpenObject", "CloseObject") and (
            state["last_object"] or state["last_place"]):
        obj = dict((state["last_place"] if subgoal in ("OpenObject", "CloseObject", "ToggleObject") else None)
                   or state["last_object"])
        notes.append("last named")
    if subgoal == "PutObject":
        place, why = _receptacle(place, place_span, spans, obj, state, graph, cfg)
        if why:
            notes.append(why)
    if goal:
        obj = _add(obj, goal, cfg.goal_weight, only=set(obj)) if obj else obj
        place = _add(place, goal, cfg.goal_weight, only=set(place)) if place else place
    if subgoal == "GotoLocation":
        rec["scores"] = [place or obj]
    elif subgoal == "PutObject":
        rec["scores"] = [obj, place]
    elif subgoal in CONTAINER_OF:
        rec["scores"] = [obj, {t: 1.0 / (1 + i) for i, t in enumerate(CONTAINER_OF[subgoal])}]
    else:
        rec["scores"] = [obj]
    if subgoal == "PickupObject":
        rec["where"] = place or {t: float(n) for t, n in lies_on(graph, _ranked(obj, 1)[0] if obj else "").items()}
    return obj, place, notes


def _remember(state, rec, obj, place):
    """The context the next clauses read: what is held, the last object and place named, what stands open."""
    subgoal = rec["subgoal"]
    if subgoal == "PickupObject" and obj:
        state["held"], state["last_object"] = obj, obj
        if rec["where"]:
            state["last_place"] = rec["where"]
    elif subgoal == "PutObject":
        state["held"] = {}
        if place:
            state["last_place"] = place
    elif subgoal == "GotoLocation" and rec["scores"][0]:
        state["last_place"] = rec["scores"][0]
    elif subgoal in ("SliceObject", "ToggleObject", "OpenObject") and obj:
        state["last_object" if subgoal == "SliceObject" else "last_place"] = obj
    if subgoal == "OpenObject" and obj:
        state["opened"] = obj
    elif subgoal in ("CloseObject", "GotoLocation"):
        state["opened"] = {}
    if subgoal in ("HeatObject", "CoolObject", "CleanObject") and obj:
        state["last_object"] = obj


STATE_WORDS = {
    "HeatObject": {"heat", "heated", "hot", "cook", "cooked", "warm", "warmed", "microwaved", "heating"},
    "CoolObject": {"cool", "cooled", "cold", "chill", "chilled", "refrigerate", "refrigerated", "cooling", "frozen"},
    "CleanObject": {"clean", "cleaned", "wash", "washed", "rinse", "rinsed", "wet", "washing", "rinsing"},
}
CONTAINER_WORDS = {"fridge": "Fridge", "refrigerator": "Fridge", "freezer": "Fridge", "microwave": "Microwave",
                   "sink": "SinkBasin", "basin": "SinkBasin", "faucet": "SinkBasin", "water": "SinkBasin"}
CONTAINER_SUBGOAL = {"Microwave": "HeatObject", "Fridge": "CoolObject", "SinkBasin": "CleanObject"}


def goal_states(words):
    """The state changes a goal sentence asks for ("a chilled apple" -> {"CoolObject"})."""
    return {sub for sub, ws in STATE_WORDS.items() if set(words) & ws}


def _compose(records, words=(), goal=frozenset(), held=None):
    """Clauses that together are one ALFRED sub-goal: put X in the microwave + turn it on / take it out
    = HeatObject(X); likewise the fridge (cool) and the sink with the water on (clean). A put that is
    not followed in the sentence by taking the object out again, turning the appliance on, or a word of
    the state change stays a put (unless the goal asks for the change and the door is closed on it)."""
    puts = [i for i, r in enumerate(records) if r["subgoal"] == "PutObject"]
    if not puts:
        for i, r in enumerate(records):  # "turn on the microwave" with the object inside: heating
            top = _ranked(r["scores"][0], 1) if r["subgoal"] == "ToggleObject" and r["scores"] else ()
            if r["toggle"] != "off" and held and top in (("Microwave",), ("Faucet",)):
                sub = "HeatObject" if top == ("Microwave",) else "CleanObject"
                container = CONTAINER_OF[sub][0]
                return records[:i] + [dict(r, subgoal=sub, branch="manip_2", scores=[dict(held), {container: 1.0}],
                                           toggle="", note="held, composed")] + records[i + 1:]
        return records
    i = puts[0]
    r, later = records[i], records[i + 1:]
    named = [CONTAINER_WORDS[w] for w in words if w in CONTAINER_WORDS]
    recep = _ranked(r["scores"][1], 1) if len(r["scores"]) > 1 else ()
    container = next((c for c in CONTAINER_SUBGOAL if c in recep or (c == "SinkBasin" and "Sink" in recep)), None)
    if container is None and not recep:
        container = named[0] if named else None
    taken_out = any(x["subgoal"] == "PickupObject" for x in later) or "out" in words
    if container is None and taken_out:
        container = next((c for c, sub in CONTAINER_SUBGOAL.items() if sub in goal), None)
    if container is None:
        return records
    sub = CONTAINER_SUBGOAL[container]
    said = any(w in STATE_WORDS[sub] and not (k and words[k - 1] in DETERMINERS)   # not "the rinsed spoon":
               for k, w in enumerate(words))                                      # a state already reached
    toggled = any(x["subgoal"] == "ToggleObject" and x["toggle"] != "off" for x in later) and container != "Fridge"
    closed = any(x["subgoal"] == "CloseObject" for x in later) or bool(set(words) & {"wait", "let", "seconds"})
    if said or taken_out or toggled or (sub in goal and closed):
        merged = dict(r, subgoal=sub, branch="manip_2",
                      scores=[r["scores"][0], {container: 1.0}], note=(r["note"] + " composed").strip())
        return records[:i] + [merged] + [x for x in later if x["subgoal"] not in (
            "ToggleObject", "PickupObject", "CloseObject", "OpenObject", sub)]
    return records


def _close(scores, k, ratio):
    """How many of the k best types score at least `ratio` of the best one."""
    top = max(scores.values(), default=0.0)
    return max(1, sum(s >= ratio * top for s in sorted(scores.values(), reverse=True)[:k])) if top > 0 else 0


def _behaviour(rec, sentence, cfg):
    return Behaviour(rec["subgoal"], rec["branch"], tuple(_ranked(s, cfg.top) for s in rec["scores"]),
                     tuple(rec["actions"]), rec["toggle"], dict(rec["words"]), sentence, rec["note"],
                     tuple(_close(s, cfg.top, cfg.close_ratio) for s in rec["scores"]))


def main_behaviour(behaviours):
    """The behaviour of a sentence that stands for its ALFRED sub-goal when it has several (for scoring):
    the first state change (heat, cool, clean, slice), else the first other manipulation, else the last
    GotoLocation, else the first navigation-only behaviour."""
    for group in (("HeatObject", "CoolObject", "CleanObject", "SliceObject"),
                  ("PickupObject", "PutObject", "ToggleObject")):
        for b in behaviours:
            if b.subgoal in group and "purpose" not in b.note and "carried" not in b.note:
                return b
    gotos = [b for b in behaviours if b.subgoal == "GotoLocation"]
    moves = [b for b in behaviours if b.subgoal in NAVIGATION_ONLY]  # "hold the cup and look down": the look
    return (gotos[-1:] or moves[:1] or behaviours[:1] or [Behaviour("NoOp", "", (), note="empty sentence")])[0]


def annotation_behaviours(goal_parse, step_parses, graph=None, cfg=PlannerConfig(), sentences=None):
    """The rule tree over one annotation already parsed: goal_parse (the task_desc's models.Parse or
    None) and one Parse per step sentence. Returns one list of Behaviour per step sentence; a sentence
    that only navigates ("turn left and walk forward") also gets the GotoLocation of the place the next
    sentence acts on (note "next sentence"), and every GotoLocation's ranking adds that place."""
    goal = {}
    room = room_kind([p.words for p in [goal_parse, *step_parses] if p is not None], graph)
    if goal_parse is not None:
        for span in object_spans(goal_parse.words, goal_parse.slots) or keyword_spans(goal_parse.words, graph):
            goal = _add(goal, _candidates(span, "object", graph, cfg, room), 1.0)
    state = {"held": {}, "last_object": {}, "last_place": {}, "opened": {}, "room": room,
             "goal_states": goal_states(goal_parse.words) if goal_parse is not None else frozenset()}
    per_sentence = []
    for p in step_parses:
        per_sentence.append(_sentence_records(p.words, p.slots, p.intent, state, graph, cfg, _norm(goal)) if p.words
                            else [_record("NoOp", note="empty sentence")])
    out = []
    for i, records in enumerate(per_sentence):
        following = per_sentence[i + 1] if i + 1 < len(per_sentence) else []
        nxt = next((r for r in following if r["subgoal"] not in ("GotoLocation", "Navigate", "Look", "NoOp")), None)
        there = _context_place(nxt) if nxt else {}
        for r in records:
            if r["subgoal"] == "GotoLocation" and there:
                r["scores"] = [_add(_norm(r["scores"][0]), there, cfg.next_weight)]
        if there and not any(r["subgoal"] in SUBGOALS for r in records):
            records.append(_record("GotoLocation", "targeted_nav", [_norm(there)], note="next sentence"))
        text = sentences[i] if sentences else " ".join(step_parses[i].words)
        out.append([_behaviour(r, text, cfg) for r in records])
    return out


def parse_sentences(model, tokenizer, sentences, raw=False):
    """models.parse on the normalised sentences (raw=True: as written)."""
    import models
    texts = [s if raw else normalise(s) for s in sentences]
    keep = sorted({t for t in texts if t.split()}, key=lambda t: len(t.split()))  # batches of like lengths pad less
    parsed = dict(zip(keep, models.parse(model, tokenizer, keep))) if keep else {}
    empty = models.Parse([], "navigation", [], 0.0, [])
    return [parsed.get(t, empty) for t in texts]


def behaviours_for_annotation(model, tokenizer, task_desc, high_descs, graph=None, cfg=PlannerConfig()):
    """The agent's entry point: one list of Behaviour per sentence of high_descs, in order, with the
    context carried across sentences ("it", the held object, the last receptacle, the goal's names).
    Compositions are not expanded here: compose(behaviour) gives the operations."""
    parses = parse_sentences(model, tokenizer, [task_desc] + list(high_descs))
    return annotation_behaviours(parses[0] if parses[0].words else None, parses[1:], graph, cfg, list(high_descs))


def load_graph(path):
    """The knowledge graph and name table written by `python train.py graph` (a JSON dict)."""
    return json.loads(Path(path).read_text())


# --- compositions: a behaviour as the operations the agent runs (ALFRED's sub-goals) --------
OPENABLE = frozenset({"Fridge", "Microwave", "Cabinet", "Drawer", "Safe", "Box", "Laptop"})
"""Receptacles opened before something is put in or taken out (ALFRED's 'put into a closed receptacle'):
a put into one of these that stands closed opens it first (skills.put)."""
LAMPS = frozenset({"FloorLamp", "DeskLamp"})


class Op(NamedTuple):
    """One operation of a behaviour: the skill that runs it (skills.py) and what it works on."""
    kind: str
    """The skill: "look" (the sentence's own navigation actions), "goto", "pickup", "put", "open",
    "close", "toggle" or "slice"."""
    action: str = ""
    """THOR's interaction action the skill ends in ("PickupObject", "ToggleObjectOff", ...; "" for
    look and goto)."""
    types: tuple = ()
    """The ranked house types it acts on (or walks up to)."""
    why: str = ""
    """Why the operation is narrowed to one place, when it is: "search" (a container opened to look
    inside), "pieces" (where the agent cut), "stowed" (what it put into a microwave, fridge or basin),
    "by the basin" (that basin's faucet), "last opened", "closed" (found closed by a put),
    "after put" (close what the put went into; resolved when the put succeeds)."""
    place: tuple = ()
    """(x, z[, radius[, y]]) metres in the start frame: only an instance there counts."""
    moves: tuple = ()
    """look: the navigation actions, in order."""


AFTER_PUT = Op("close", "CloseObject", why="after put")
"""Close what a put went into when it stands open (the microwave before it is switched on, the fridge
that cools, a drawer); dropped at once when the receptacle has no door (skills.resolve_after_put)."""
OBJECT, RECEPTACLE = "object", "receptacle"   # a behaviour's first / second argument

COMPOSITIONS = {
    # sub-goal: the operations (skill, THOR action, what it acts on), in order
    "GotoLocation": (("goto", "", OBJECT),),
    "PickupObject": (("pickup", "PickupObject", OBJECT),),
    "PutObject": (("put", "PutObject", RECEPTACLE), AFTER_PUT),
    "HeatObject": (("open", "OpenObject", ("Microwave",)), ("put", "PutObject", ("Microwave",)), AFTER_PUT,
                   ("toggle", "ToggleObjectOn", ("Microwave",)), ("toggle", "ToggleObjectOff", ("Microwave",)),
                   ("open", "OpenObject", ("Microwave",)), ("pickup", "PickupObject", OBJECT),
                   ("close", "CloseObject", ("Microwave",))),
    "CoolObject": (("open", "OpenObject", ("Fridge",)), ("put", "PutObject", ("Fridge",)), AFTER_PUT,
                   ("open", "OpenObject", ("Fridge",)), ("pickup", "PickupObject", OBJECT),
                   ("close", "CloseObject", ("Fridge",))),
    "CleanObject": (("put", "PutObject", ("SinkBasin",)), AFTER_PUT, ("toggle", "ToggleObjectOn", ("Faucet",)),
                    ("toggle", "ToggleObjectOff", ("Faucet",)), ("pickup", "PickupObject", OBJECT)),
    "SliceObject": (("slice", "SliceObject", OBJECT),),
    "OpenObject": (("open", "OpenObject", OBJECT),),
    "CloseObject": (("close", "CloseObject", OBJECT),),
}
"""The composition table of the rule tree's manipulation behaviours, as ALFRED's expert writes them.
What the skills add at run time, from what the agent sees: a put into a closed receptacle opens it
first; a slice without a knife in hand picks one up first; a pickup with something else in hand puts
that down first; a pickup leaves what the agent placed itself (pick two) and takes its pieces where it
cut; a put goes into the movable receptacle it set down itself (skills.py)."""


def compose(b):
    """The operations of one behaviour: COMPOSITIONS with the behaviour's arguments filled in; a toggle
    by its "on" / "off"; a pickup of a lamp is a toggle ("click the light on" read as a pickup: lamps are
    switched, not carried); Look and Navigate walk their own actions (Navigate only when no later
    behaviour names a target: MoViLan's plan rules)."""
    obj = tuple(b.objects[0]) if b.objects else ()
    arguments = {OBJECT: obj, RECEPTACLE: tuple(b.objects[1]) if len(b.objects) > 1 else ()}
    if b.subgoal in ("Look", "Navigate"):
        return [Op("look", moves=tuple(b.actions))]
    if b.subgoal == "ToggleObject":
        return [Op("toggle", "ToggleObjectOff" if b.toggle == "off" else "ToggleObjectOn", obj)]
    if b.subgoal == "PickupObject" and obj and set(obj) <= LAMPS:
        return [Op("toggle", "ToggleObjectOn", obj)]
    steps = COMPOSITIONS.get(b.subgoal, ())
    return [s if isinstance(s, Op) else Op(s[0], s[1], arguments.get(s[2], s[2])) for s in steps]


# --- python planner.py "sentence" ------------------------------------------------------------
def main(argv=None):
    import argparse
    root = Path(__file__).resolve().parent
    p = argparse.ArgumentParser(description="Parse instructions with the language module and print the "
                                            "word / slot table, the intent and the planner's behaviours.")
    p.add_argument("sentences", nargs="+", help="step sentences of one annotation, in order")
    p.add_argument("--goal", default="", help="the annotation's goal sentence (task_desc), for context")
    p.add_argument("--lang-ckpt", type=Path, default=root / "checkpoints" / "lang.pt",
                   help="language checkpoint (default: %(default)s)")
    p.add_argument("--graph", type=Path, default=root / "checkpoints" / "graph.json",
                   help="knowledge graph of `python train.py graph` (default: %(default)s; hand names only if absent)")
    args = p.parse_args(argv)
    if not args.lang_ckpt.exists():
        p.error(f"--lang-ckpt {args.lang_ckpt} does not exist; make it with `python train.py lang`")
    import models
    model, tokenizer = models.load_joint_bert(args.lang_ckpt)
    graph = load_graph(args.graph) if args.graph.exists() else None
    parses = parse_sentences(model, tokenizer, [args.goal] + args.sentences)
    per_sentence = annotation_behaviours(parses[0] if parses[0].words else None, parses[1:], graph,
                                         sentences=args.sentences)
    for sentence, parse, behaviours in zip(args.sentences, parses[1:], per_sentence):
        print(f"\n{sentence}\n  intent: {parse.intent} ({parse.intent_confidence:.2f})")
        for w, s in zip(parse.words, parse.slots):
            print(f"    {w:16s} {s}")
        for b in behaviours:
            args_text = " | ".join(", ".join(o[:3]) for o in b.objects)
            extra = " ".join(x for x in (" ".join(b.actions), b.toggle, f"({b.note})" if b.note else "") if x)
            print(f"  -> {b.subgoal:13s} [{b.branch}] {args_text} {extra}".rstrip())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
