"""Human-like instructions for the generated episodes, with a MoViLan slot label per word and an
intent per sentence, their JointBERT export, and the realism figures that compare
them with ALFRED's human annotations.

tasks.py runs the expert and leaves one note per sub-goal (what was done, to what, from where, and
how the agent walked); annotate() turns the notes of an episode into one ALFRED turk annotation.

    python -m house.tasks export-slots gen_train.jsonl.gz --out gen_slots      # JointBERT layout
    python -m house.instructions stats --alfred DATA/alfred/train.jsonl.gz --generated gen_train.jsonl.gz
"""
import argparse
import collections
import re
import sys
import zlib
from pathlib import Path

import numpy as np

from house import alfred, scene
from house.cli import add_debug_flag, atomic_write, cli_errors, positive_int

# 4. Instructions with MoViLan's slot labels. Templates are written word by word; a word may carry a
# label code after '/', a {slot} is filled with labelled words, anything else is labelled O. The
# conventions follow DATA/movilan_slots (house/config.py; majority label of each word there):
# - navigation verbs are action_navi, their directions and "towards", "over", "back", "across",
#   "up" (walk up to) action_desc; "face" is target_rel; "one step", "a few steps", "a little" are
#   action_intensity, but a bare "a" is O; the place walked to is target_obj (also "the room" in
#   "walk across the room"); "on your left" after it marks agent_dir, "turn to your left" is a turn;
#   "the front of the sink" makes "front" target_rel.
# - manipulation verbs are action_n_navi ("pick/n up/d"), the object handled target_obj, the
#   receptacle or landmark refinement_obj behind a refinement_rel preposition ("in", "on", "from",
#   "to the left/rr of", "next/rr to"); where on it ("the top/rr of", "the bottom/rr left/rr
#   cabinet") is refinement_rel too.
# - colours, sizes, materials and states ("white", "small", "wooden", "hot") are target_attri
#   before a target and refinement_attri before a refinement.
# - carrying something to a place ("take the mug to the sink") is a navigation sentence whose verb is
#   action_n_navi, the mug target_obj and the sink refinement_obj.
# - multi-word names are mostly written as one word (creditcard, coffeetable, toiletpaperroll); in
#   "slice of apple" both nouns are the object and "of" is O.
SLOT_LABELS = ["O", "action_navi", "action_n_navi", "action_desc", "action_intensity", "target_obj",
               "target_rel", "refinement_obj", "refinement_rel", "refinement_attri", "target_attri", "agent_dir"]
CODES = {"v": "action_navi", "n": "action_n_navi", "d": "action_desc", "i": "action_intensity",
         "t": "target_obj", "tr": "target_rel", "ta": "target_attri", "r": "refinement_obj",
         "rr": "refinement_rel", "ra": "refinement_attri", "g": "agent_dir"}
ATTRIBUTE_OF = {"target_obj": "target_attri", "refinement_obj": "refinement_attri"}

# What ALFRED's annotators call each type (most frequent first), from reading train's high_descs.
NAMES = {k: v.split(",") for k, v in {
    "AlarmClock": "alarm clock,clock,alarm clock", "Apple": "apple", "AppleSliced": "apple slice,slice of apple,piece of apple,sliced apple",
    "ArmChair": "arm chair,chair,armchair", "BaseballBat": "baseball bat,bat", "BasketBall": "basketball,ball",
    "BathtubBasin": "bathtub,tub,bath tub", "Bed": "bed", "Book": "book", "Bowl": "bowl", "Box": "box,cardboard box",
    "Bread": "bread,loaf of bread,loaf", "BreadSliced": "slice of bread,bread slice,piece of bread,sliced bread",
    "ButterKnife": "butter knife,knife", "Cabinet": "cabinet,cupboard,cabinet", "Candle": "candle", "Cart": "cart",
    "CD": "cd,disc,cd", "CellPhone": "cell phone,phone,cellphone", "Cloth": "cloth,rag,towel,wash cloth",
    "CoffeeMachine": "coffee maker,coffee machine,coffee maker", "CoffeeTable": "coffee table,table,coffee table",
    "CounterTop": "counter,countertop,kitchen counter,counter,kitchen island,island", "CreditCard": "credit card,card,credit card",
    "Cup": "cup,glass", "Desk": "desk", "DeskLamp": "lamp,desk lamp,light", "DiningTable": "table,dining table,kitchen table",
    "DishSponge": "sponge,dish sponge", "Drawer": "drawer", "Dresser": "dresser,chest of drawers,dresser", "Egg": "egg",
    "Faucet": "faucet,tap", "FloorLamp": "lamp,floor lamp,light", "Fork": "fork", "Fridge": "fridge,refrigerator,fridge",
    "GarbageCan": "trash can,garbage can,bin,trash bin,trashcan", "Glassbottle": "glass bottle,bottle",
    "HandTowel": "hand towel,towel", "HandTowelHolder": "towel holder,towel rack", "Kettle": "kettle,tea kettle",
    "KeyChain": "keys,key chain,set of keys", "Knife": "knife", "Ladle": "ladle", "Laptop": "laptop,computer",
    "LaundryHamper": "hamper,laundry basket,laundry hamper", "Lettuce": "lettuce,head of lettuce",
    "LettuceSliced": "slice of lettuce,lettuce slice,piece of lettuce,sliced lettuce", "Microwave": "microwave",
    "Mug": "mug,cup,coffee mug", "Newspaper": "newspaper,paper", "Ottoman": "ottoman,foot stool",
    "Pan": "pan,frying pan,skillet,pan", "PaperTowel": "paper towel,paper towels", "Pen": "pen", "Pencil": "pencil",
    "PepperShaker": "pepper shaker,shaker", "Pillow": "pillow,cushion", "Plate": "plate", "Plunger": "plunger",
    "Pot": "pot,cooking pot", "Potato": "potato", "PotatoSliced": "slice of potato,potato slice,piece of potato,sliced potato",
    "RemoteControl": "remote,remote control", "Safe": "safe", "SaltShaker": "salt shaker,shaker,salt shaker",
    "Shelf": "shelf,shelf,bookshelf,shelving unit", "SideTable": "side table,table,night stand,end table,nightstand", "SinkBasin": "sink,sink basin,sink",
    "SoapBar": "bar of soap,soap,soap bar", "SoapBottle": "soap bottle,soap,bottle of soap", "Sofa": "couch,sofa",
    "Spatula": "spatula", "Spoon": "spoon", "SprayBottle": "spray bottle,bottle,spray bottle", "Statue": "statue,figurine",
    "StoveBurner": "stove,burner,stove top,stove", "TennisRacket": "tennis racket,racket",
    "TissueBox": "tissue box,box of tissues,tissues", "Toaster": "toaster", "Toilet": "toilet",
    "ToiletPaper": "toilet paper,roll of toilet paper", "ToiletPaperHanger": "toilet paper holder,holder",
    "ToiletPaperRoll": "toilet paper roll,roll of toilet paper,toilet paper", "Tomato": "tomato",
    "TomatoSliced": "slice of tomato,tomato slice,piece of tomato,sliced tomato", "TowelHolder": "towel bar,towel rack,towel holder",
    "TVStand": "tv stand,stand", "Vase": "vase", "Watch": "watch", "WateringCan": "watering can",
    "WineBottle": "wine bottle,bottle", "Television": "tv,television", "HousePlant": "plant,house plant",
    "Stool": "stool", "Chair": "chair", "Window": "window", "Bathtub": "bathtub,tub", "Sink": "sink",
    "Towel": "towel"}.items()}
# Share of multi-word names written as one word ("creditcard"), as MoViLan's labelled sentences do;
# the rest keep ALFRED's spelling ("credit card", every word the object).
JOIN = 0.7
# First words of a name that describe rather than name it: labelled as an attribute when written apart.
MODIFIERS = {"sliced", "frying", "wash"}
# How an annotator might describe each type: colour, material, size, shape (hand-written, plausible
# for iTHOR's assets; one pick per type and annotation, so the "white table" stays white).
LOOKS = {k: v.split(",") for k, v in {
    "Apple": "red,green,red", "Tomato": "red,ripe", "Lettuce": "green", "Potato": "brown,small", "Bread": "brown,whole",
    "Egg": "white,brown", "Mug": "white,black,blue,red,yellow", "Cup": "white,blue,clear,glass", "Bowl": "white,blue,black,glass,small",
    "Plate": "white,blue,round", "Pan": "black,metal,silver", "Pot": "black,silver,metal,large", "Kettle": "black,silver,red",
    "Knife": "silver,black,large,sharp", "ButterKnife": "silver,small", "Fork": "silver,metal", "Spoon": "silver,metal,wooden",
    "Spatula": "black,metal", "Ladle": "silver,metal", "CellPhone": "black,blue,grey", "CreditCard": "blue,black,yellow,gold",
    "KeyChain": "silver", "RemoteControl": "black,grey,white", "Laptop": "black,grey,silver,open", "Book": "blue,red,green,black,brown",
    "CD": "silver,white", "Pen": "blue,black,red", "Pencil": "yellow,blue", "Pillow": "white,blue,purple,brown,red,green",
    "Watch": "black,gold,silver", "Vase": "blue,white,green,yellow,red,small,tall", "Statue": "white,black,small,gold",
    "Candle": "white,red,blue", "SoapBar": "white,pink,green", "SoapBottle": "white,pink,green,blue",
    "SprayBottle": "white,pink,blue,green", "DishSponge": "yellow,green,blue", "Cloth": "blue,white,pink,green",
    "TissueBox": "blue,green,white", "Newspaper": "folded,grey", "Box": "brown,cardboard,small,large", "WineBottle": "green,dark",
    "Glassbottle": "green,clear", "Plunger": "black,red", "ToiletPaper": "white", "ToiletPaperRoll": "white,empty",
    "HandTowel": "white,blue", "BaseballBat": "wooden,brown", "TennisRacket": "black,red", "BasketBall": "orange",
    "AlarmClock": "black,white,red,small", "DiningTable": "white,wooden,brown,black,round,small,large,square,glass",
    "SideTable": "white,wooden,brown,black,small,round", "CoffeeTable": "white,wooden,brown,black,glass,small,round",
    "Desk": "white,wooden,brown,black,large", "Dresser": "white,brown,wooden,black,tall", "Shelf": "white,wooden,black,metal,small",
    "Cabinet": "white,brown,wooden,grey", "Drawer": "white,brown,wooden,small", "CounterTop": "white,black,grey,marble",
    "Sofa": "white,brown,blue,black,grey,red,green", "ArmChair": "blue,brown,black,white,yellow,red", "Chair": "black,white,wooden,blue",
    "Bed": "white,large,big", "GarbageCan": "grey,black,white,small,blue,gray", "Fridge": "white,silver,black,large",
    "Microwave": "black,white,silver", "SinkBasin": "white,metal,silver,grey", "Toilet": "white", "BathtubBasin": "white,large",
    "Ottoman": "brown,blue,black", "DeskLamp": "tall,white,black,small,silver", "FloorLamp": "tall,white,black,silver,gold",
    "TVStand": "black,wooden,brown", "Safe": "black,grey,small", "LaundryHamper": "white,blue,grey", "Stool": "wooden,black,white",
    "CoffeeMachine": "black,silver,red", "Toaster": "silver,black,white", "StoveBurner": "black,silver", "Television": "black,large,flat"}.items()}
SIZES = ["small", "large", "big", "little", "tall"]
INSIDE = {"Fridge", "Cabinet", "Drawer", "Microwave", "SinkBasin", "BathtubBasin", "GarbageCan", "Box", "Safe",
          "Pot", "Pan", "Bowl", "Cup", "Mug", "LaundryHamper", "Toaster", "Sink"}
PLURAL = {"knife": "knives", "box": "boxes", "potato": "potatoes", "tomato": "tomatoes", "glass": "glasses",
          "keys": "sets of keys", "lettuce": "heads of lettuce", "bread": "loaves of bread", "cd": "cds",
          "watch": "watches", "tissues": "boxes of tissues", "soap": "bars of soap", "shelf": "shelves", "loaf": "loaves"}
NUMBERS = {1: "one", 2: "two", 3: "three", 4: "four", 5: "five", 6: "six"}


def words(template, **slots):
    """Labelled words of a template: 'pick/n up/d the {obj}' -> [('pick', 'action_n_navi'), ...]."""
    out = []
    for token in template.split():
        if token.startswith("{"):
            out += slots[token[1:-1]]
        elif "/" in token:
            word, code = token.rsplit("/", 1)
            out.append((word, CODES[code]))
        else:
            out.append((token, "O"))
    return out


def name(rng, kind, label, ctx=None, attribute=0.0):
    """A synonym of an object type, its words labelled `label` ("of" is O; a multi-word name is
    mostly written as one word); with probability `attribute` led by the annotator's description of
    the type (ctx remembers it for the rest of the annotation)."""
    options = NAMES.get(kind) or [re.sub(r"(?<!^)(?=[A-Z])", " ", kind).lower()]
    parts = rng.choice(options).split(" of ")
    out = []
    for i, part in enumerate(parts):
        ws = part.split()
        if len(ws) > 1 and rng.random() < JOIN:
            ws = ["".join(ws)]
        out += [("of", "O")] if i else []
        out += [(w, ATTRIBUTE_OF.get(label, label) if w in MODIFIERS and j < len(ws) - 1 else label) for j, w in enumerate(ws)]
    if ctx is not None and kind in LOOKS and rng.random() < attribute:
        out = [(w, ATTRIBUTE_OF.get(label, "O")) for w in appearance_words(rng, kind, ctx)] + out
    return out


def appearance_words(rng, kind, ctx):
    """The words this annotator uses to describe a type ('white', 'small round'), fixed per annotation."""
    looks = ctx.setdefault("looks", {})
    if kind not in looks:
        colour = rng.choice(LOOKS[kind])
        looks[kind] = [rng.choice(SIZES), colour] if colour not in SIZES and rng.random() < 0.15 else [colour]
    return looks[kind]


def plural(named):
    """'apple' -> 'apples', 'slice of apple' -> 'slices of apple' (labels kept)."""
    text = " ".join(w for w, _ in named)
    if text in PLURAL:
        return [(w, named[0][1] if w != "of" else "O") for w in PLURAL[text].split()]
    head = 0 if len(named) > 2 and named[1][0] == "of" else len(named) - 1
    w, label = named[head]
    return named[:head] + [(plural_word(w), label)] + named[head + 1:]


def plural_word(w):
    """'mug' -> 'mugs', 'butterknife' -> 'butterknives' (a joined name ends like its last word)."""
    if w in PLURAL:
        return PLURAL[w]
    ends = [k for k, v in PLURAL.items() if w.endswith(k) and " " not in v]
    if ends:
        k = max(ends, key=len)
        return w[:-len(k)] + PLURAL[k]
    if w.endswith("y") and w[-2] not in "aeiou":
        return w[:-1] + "ies"
    return w + ("es" if w.endswith(("s", "sh", "ch", "x")) else "s")


def relation(house, object_id, meta):
    """A spatial refinement of an object as seen from the current pose: its receptacle and, when a
    differently named visible thing lies within 0.5 m, whether the object is to the left or right of
    it (camera's right axis), behind or in front of it (seen from here) or next to it. Also where it lies on its receptacle ("left"/"right" part,
    seen from here) and where that receptacle is in view ("top left" cabinet), when clear."""
    obj = house.object(object_id)
    parents = obj.get("parentReceptacles") or []
    centre = scene.vec(obj["axisAlignedBoundingBox"]["center"])
    right = camera_right(house.rotation)
    forward = np.array([np.sin(np.radians(house.rotation)), 0.0, np.cos(np.radians(house.rotation))])
    best = None
    for o in meta["objects"]:
        if not o["visible"] or o["objectId"] == object_id or o["objectType"] == obj["objectType"] \
                or o["objectId"] in parents or o["objectType"] not in NAMES or o["objectType"] in ("CounterTop", "Cabinet", "Drawer"):
            continue
        offset = centre - scene.vec(o["axisAlignedBoundingBox"]["center"])
        gap = float(np.hypot(offset[0], offset[2]))
        if gap < 0.5 and (best is None or gap < best[0]):
            side, depth = float(offset @ right), float(offset @ forward)
            where = ("left" if side < 0 else "right") if abs(side) > 0.1 and abs(side) >= abs(depth) else \
                ("behind" if depth > 0 else "front") if abs(depth) > 0.15 else "next"
            best = (gap, o["objectType"], where)
    part, where = "", ""
    if parents:
        box = house.object(parents[0])["axisAlignedBoundingBox"]
        across = float((centre - scene.vec(box["center"])) @ right)
        width = float(np.abs(scene.vec(box["size"]) @ np.abs(right)))
        part = "left" if across < -0.25 * width else "right" if across > 0.25 * width else ""
        agent = np.array([house.position[0], 0.0, house.position[2]])
        lateral = float((scene.vec(box["center"]) - agent) @ right)
        height = float(scene.vec(box["center"])[1])
        where = " ".join(w for w in ("top" if height > 1.3 else "bottom" if height < 0.5 else "",
                                     "left" if lateral < -0.4 else "right" if lateral > 0.4 else "") if w)
    return {"on": house.object(parents[0])["objectType"] if parents else "",
            "neighbor": best[1] if best else "", "side": best[2] if best else "", "part": part, "where": where}


def camera_right(rotation):
    yaw = np.radians(rotation)
    return np.array([np.cos(yaw), 0.0, -np.sin(yaw)])


SIDES = {"left": ["to the left/rr of", "left/rr of", "to the left/rr of"], "right": ["to the right/rr of", "right/rr of", "to the right/rr of"],
         "front": ["in front/rr of", "in front/rr of"], "behind": ["behind/rr", "behind/rr"]}


def object_phrase(rng, kind, rel, ctx, label="t", refine=0.55):
    """'the apple', 'the red apple on the counter', 'the mug to the left of the coffee maker',
    'the knife on the right side of the counter'."""
    obj = name(rng, kind, CODES[label], ctx, 0.25)
    the = rng.choice(["the", "the", "the", "a"])
    the = "an" if the == "a" and obj[0][0][0] in "aeiou" else the
    if not rel or rng.random() > refine:
        return words(f"{the} {{o}}", o=obj)
    out = words(f"{the} {{o}}", o=obj)
    on = rel.get("on") in NAMES and rel["on"] not in ("Cabinet", "Drawer", "Fridge")
    if rel.get("neighbor") and rng.random() < 0.55:
        nb = name(rng, rel["neighbor"], "refinement_obj", ctx, 0.12)
        side = rng.choice(SIDES.get(rel["side"], []) + ["next/rr to", "near/rr", "by/rr", "beside/rr", "next/rr to"])
        out += words(f"{side} the {{n}}", n=nb)
        if on and rng.random() < 0.3:
            out += words(f"{rng.choice(['on/rr', 'on/rr', 'in/rr'])} the {{r}}", r=name(rng, rel["on"], "refinement_obj", ctx, 0.1))
        return out
    if on or rel.get("on") in NAMES:
        inside = rel["on"] in INSIDE
        prep = rng.choice(["in/rr", "inside/rr", "from/rr"]) if inside else rng.choice(["on/rr", "on/rr", "from/rr", "that is on/rr", "off/rr"])
        r = name(rng, rel["on"], "refinement_obj", ctx, 0.12)
        if rel["on"] in ("Shelf", "Fridge") and rel.get("where", "").split()[:1] in (["top"], ["bottom"]) and rng.random() < 0.5:
            level = rel["where"].split()[0]
            shelf = words(f"{level}/rr shelf/r") if rel["on"] == "Shelf" else words(f"{level}/rr shelf/r of the {{r}}", r=r)
            return out + words(f"{prep} the {{s}}", s=shelf)
        if rel.get("part") and not inside and rng.random() < 0.35:
            return out + words(f"{prep} the {rel['part']}/rr {rng.choice(['side', 'end', 'side'])} of the {{r}}", r=r)
        if "part" in rel and not rel["part"] and not inside and rng.random() < 0.15:
            return out + words(f"{prep} the {rng.choice(['middle', 'center', 'middle'])}/rr of the {{r}}", r=r)
        return out + words(f"{prep} the {{r}}", r=r)
    return out


def path_segments(actions):
    """Rotations and straight runs of a path: [('turn', 'left'), ('walk', 5), ('turn', 'right')]."""
    segments = []
    for a in actions:
        if a == "MoveAhead":
            if segments and segments[-1][0] == "walk":
                segments[-1] = ("walk", segments[-1][1] + 1)
            else:
                segments.append(("walk", 1))
        elif a in ("RotateLeft", "RotateRight"):
            side = "left" if a == "RotateLeft" else "right"
            if segments and segments[-1] == ("turn", side):
                segments[-1] = ("turn", "around")
            else:
                segments.append(("turn", side))
    return segments


def turn_words(rng, side):
    if side == "around":
        return words(rng.choice(["turn/v around/d", "turn/v around/d", "turn/v around/d", "turn/v all the way around/d",
                                 "turn/v completely around/d", "spin/v around/d"]))
    return words(rng.choice(["turn/v {s}", "turn/v {s}", "turn/v {s}", "turn/v to the {s}", "turn/v to your {s}", "go/v {s}",
                             "hang/v a {s}", "make a {s} turn/v", "veer/v {s}", "turn/v {s}", "turn/v to the {s}"]),
                 s=[(side, "action_desc")])


def step_words(rng, steps):
    """A short run told by its length: 'take one step', 'take a few steps forward', 'move forward a little'."""
    n = [(NUMBERS[steps], "action_intensity")]
    unit = [("step" if steps == 1 else "steps", "action_intensity")]
    few = words("a few/i steps/i") if steps > 1 else words("a step/i")
    return words(rng.choice(["take/v {n} {u}", "take/v {n} {u} forward/d", "walk/v forward/d {n} {u}", "move/v {n} {u} ahead/d",
                             "take/v {f}", "take/v {f} forward/d", "walk/v {f} forward/d", "move/v forward/d a little/i",
                             "walk/v forward/d a bit/i", "step/v forward/d", "go/v forward/d slightly/i", "walk/v {f}",
                             "walk/v ahead/d {f}", "move/v forward/d {f}"]), n=n, u=unit, f=few)


def sidesteps(segments):
    """A turn, one or two steps and the opposite turn is a step to the side: ('side', 'right', 1)."""
    out, i = [], 0
    while i < len(segments):
        a, b, c = (segments[i:i + 3] + [None, None])[:3]
        if a and b and c and a[0] == c[0] == "turn" and b[0] == "walk" and b[1] <= 2 and {a[1], c[1]} == {"left", "right"}:
            out.append(("side", a[1], b[1]))
            i += 3
        else:
            out.append(a)
            i += 1
    return out


def side_words(rng, side, steps):
    """'take a step right', 'move slightly to the left', 'take two steps to the right'."""
    s = [(side, "action_desc")]
    if steps == 1:
        return words(rng.choice(["take/v a step/i {s}", "take/v one/i step/i to the {s}", "step/v to the {s}",
                                 "move/v slightly/i to the {s}", "move/v a little/i to the {s}", "take/v a step/i to your {s}"]), s=s)
    return words(rng.choice(["take/v two/i steps/i {s}", "take/v two/i steps/i to the {s}", "move/v a bit/i to the {s}",
                             "take/v a couple/i steps/i to the {s}", "move/v to the {s} a little/i"]), s=s)


ROOMS = {0: ["room", "kitchen", "room"], 2: ["room", "living room", "room"], 3: ["room", "bedroom", "room"], 4: ["room", "bathroom", "room"]}


def room_words(rng, ctx):
    """'room' or the room's kind ('kitchen', 'living room'), labelled target_obj as in 'walk across the room'."""
    return [(w, "target_obj") for w in rng.choice(ROOMS.get((ctx or {}).get("room", 0), ["room"])).split()]


def walk_words(rng, steps, last, dest, back=False, ctx=None):
    """One straight run; the last one reaches `dest` ('walk over to the sink')."""
    if last:
        verbs = ["walk/v to", "go/v to", "head/v to", "move/v to", "walk/v over/d to", "walk/v forward/d to", "go/v straight/d to",
                 "head/v towards/d", "walk/v towards/d", "move/v towards/d", "walk/v up/d to", "go/v over/d to", "proceed/v to",
                 "continue/v to", "go/v forward/d to", "walk/v straight/d to", "head/v over/d to", "walk/v to", "head/v toward/d",
                 "walk/v directly to", "approach/v", "walk/v forward/d until you reach", "go/v straight/d until you reach",
                 "walk/v forwards/d to", "move/v over/d to"]
        if back:
            verbs = ["go/v back/d to", "walk/v back/d to", "head/v back/d to", "walk/v back/d over/d to", "move/v back/d to",
                     "go/v back/d over/d to", "return/v to", "walk/v back/d towards/d"]
        verb = rng.choice(verbs)
        if steps >= 7 and rng.random() < 0.3:
            verb = rng.choice(["walk/v across/d the {room} to", "go/v across/d the {room} to", "cross/v the {room} to",
                               "walk/v across/d the {room} to", "move/v across/d the {room} to", "begin walking/v across/d the {room} to"])
        return words(f"{verb} {{d}}", d=dest, room=room_words(rng, ctx))
    if steps <= 3 and rng.random() < 0.6:
        return step_words(rng, steps)
    return words(rng.choice(["walk/v forward/d", "go/v straight/d", "walk/v straight/d", "head/v forward/d", "move/v forward/d",
                             "go/v forward/d", "walk/v ahead/d", "walk/v across/d the {room}", "continue/v forward/d",
                             "proceed/v forward/d", "walk/v straight/d ahead/d", "keep/v going/v straight/d",
                             "walk/v to the other/tr side of the {room}", "cross/v the {room}"]), room=room_words(rng, ctx))


def destination(rng, note, ctx, nxt):
    """The place walked to, labelled target_obj: 'the sink', 'the white counter', 'the front of the
    fridge', 'the counter near the toaster' (the next pickup's neighbour), 'the apple on the table'."""
    kind = note["outer"] if note["outer"] and rng.random() < 0.8 else note["target"]
    dest = name(rng, kind, "target_obj", ctx, 0.2)
    rel = (nxt or {}).get("relation") or {}
    u = rng.random()
    if note["outer"] and kind == note["outer"] and u < 0.12:
        return words("the {o} on/rr the {r}", o=name(rng, note["target"], "target_obj", ctx, 0.2),
                     r=name(rng, kind, "refinement_obj", ctx, 0.1))
    if rel.get("neighbor") and kind == note["outer"] and u < 0.4:
        prep = rng.choice(SIDES.get(rel["side"], []) + ["near/rr", "next/rr to", "by/rr", "with the {n} on it", "beside/rr"])
        if prep.startswith("with"):
            return words(f"the {{d}} with the {{n}} on/tr it", d=dest, n=name(rng, rel["neighbor"], "refinement_obj"))
        return words(f"the {{d}} {prep} the {{n}}", d=dest, n=name(rng, rel["neighbor"], "refinement_obj", ctx, 0.1))
    if u > 0.92:
        return words(rng.choice(["the front/tr of the {d}", "the front/tr of the {d}", "the side of the {d}"]), d=dest)
    return words("the {d}", d=dest)


def goto_sentence(rng, note, ctx=None, nxt=None):
    """A GotoLocation high_desc from the expert's path: its turns and runs, told as people do. `ctx`
    carries what the annotation said before (the held object, places visited), `nxt` the next note."""
    ctx = {} if ctx is None else ctx
    segments = path_segments(note["actions"])
    tilt = note["end"][2] - note["start"][2]
    kind = note["outer"] or note["target"]
    back = kind in ctx.get("visited", ()) and rng.random() < 0.5
    ctx.setdefault("visited", set()).add(kind)
    dest = destination(rng, note, ctx, nxt)
    if rng.random() < 0.7:
        segments = sidesteps(segments)
    if not any(s[0] in ("walk", "side") for s in segments):
        if not segments:
            verb = "look/n down/d at" if tilt > 0 else "look/n up/d at" if tilt < 0 else rng.choice(["look/n at", "face/tr"])
            return words(f"{verb} {{d}}", d=dest)
        out = []
        for s in segments:
            out += turn_words(rng, s[1]) + [("and", "O")]
        out = out[:-1]
        if len(segments) == 1 and segments[0][1] != "around" and rng.random() < 0.1:
            out = words("turn/v")
        return out + words(rng.choice(["to face/tr {d}", "and face/tr {d}", "towards/d {d}", "to {d}", "to face/tr {d}", "face/tr {d}"]), d=dest)
    if rng.random() < 0.12 or len(segments) > 5:
        head = turn_words(rng, segments[0][1]) + [("and", "O")] if segments[0][0] == "turn" and rng.random() < 0.7 else []
        out = head + walk_words(rng, 10, True, dest, back, ctx)
    else:
        last_walk = max(i for i, s in enumerate(segments) if s[0] in ("walk", "side"))
        out = []
        for i, s in enumerate(segments[:last_walk + 1]):
            if out:
                out += [(w, "O") for w in rng.choice([["and"], ["then"], ["and", "then"], ["and"], [","], [",", "then"], []])]
            if s[0] == "side":
                out += side_words(rng, s[1], s[2]) + (words(rng.choice(["to {d}", "towards/d {d}"]), d=dest) if i == last_walk else [])
            else:
                out += turn_words(rng, s[1]) if s[0] == "turn" else walk_words(rng, s[1], i == last_walk, dest, back, ctx)
        for s in segments[last_walk + 1:]:
            out += words(rng.choice(["then", "and", "and then", ",", ""])) + turn_words(rng, s[1])
            if rng.random() < 0.7:
                out += words(rng.choice(["to face/tr the {d}", "to the {d}", "towards/d the {d}", "and face/tr the {d}", "to face/tr it",
                                         "face/tr the {d}"]), d=name(rng, kind, "target_obj"))
    side = _side_of(note)
    if side and rng.random() < 0.25:
        out += words(rng.choice([f"on your {side}/g", f"on the {side}/g", f"to your {side}/g", f"on your {side}/g",
                                 f"that's on your {side}/g"]))
    elif side is None and rng.random() < 0.06:
        out += words(rng.choice(["in front/g of you", "ahead of you", "in front/g of you"]))
    if tilt and rng.random() < 0.25:
        out += words(rng.choice(["and look/n down/d", "then look/n down/d"] if tilt > 0 else ["and look/n up/d"]))
    if ctx.get("held") and rng.random() < 0.35:
        return carry_words(rng, ctx) + out
    return out


def carry_words(rng, ctx):
    """'Carrying the mug ,' / 'With the mug in hand ,' before a walk with something held."""
    held = name(rng, ctx["held"], "target_obj", ctx, 0.2)
    return words(rng.choice(["carrying/n the {h} ,", "with the {h} in hand ,", "holding/n the {h} ,", "carry/n the {h} and",
                             "take/n the {h} and", "bring/n the {h} and"]), h=held)


def carry_sentence(rng, note, ctx):
    """'Take the mug to the sink': a navigation sentence naming what is carried (target_obj) and where
    (refinement_obj), as MoViLan labels it."""
    held = name(rng, ctx["held"], "target_obj", ctx, 0.2)
    kind = note["outer"] or note["target"]
    ctx.setdefault("visited", set()).add(kind)
    verb = rng.choice(["take/n", "carry/n", "bring/n", "take/n"])
    extra = rng.choice(["", "", "back/d", "over/d", "back/d over/d"])
    place = rng.choice(["to the {r}", "to the {r}", "to the {r}", "over/d to the front/rr of the {r}"])
    extra = "" if place.startswith("over") else extra
    return words(f"{verb} the {{h}} {extra} {place}", h=held, r=name(rng, kind, "refinement_obj", ctx, 0.15))


def outer_kind(house, obj):
    """The furniture an object lies in or on (the counter under a plate under an apple)."""
    for pid in obj.get("parentReceptacles") or []:
        p = house.object(pid)
        if not p.get("pickupable"):
            return p["objectType"]
    return obj["objectType"]


def _side_of(note):
    """Which side of the agent's start heading the destination lies on: left, right or None."""
    (i, k), heading, _ = note["start"]
    centre = note["centre"]
    side = float((centre - np.array([i * scene.GRID, 0, k * scene.GRID])) @ camera_right(heading))
    ahead = float((centre - np.array([i * scene.GRID, 0, k * scene.GRID])) @ np.array([np.sin(np.radians(heading)), 0, np.cos(np.radians(heading))]))
    return ("left" if side < 0 else "right") if abs(side) > abs(ahead) else None


def receptacle_words(rng, kind, rel, ctx):
    """A closed receptacle, placed in view when the note says where: 'the bottom left cabinet'."""
    r = name(rng, kind, "refinement_obj", ctx, 0.1)
    where = (rel or {}).get("where", "")
    if where and kind in ("Cabinet", "Drawer") and rng.random() < 0.6:
        level = {"top": rng.choice(["top", "upper", "top"]), "bottom": rng.choice(["bottom", "lower", "bottom"])}
        return [(level.get(w, w), "refinement_rel") for w in where.split()] + r
    return r


def pickup_sentence(rng, note, ctx=None):
    ctx = {} if ctx is None else ctx
    kind = note["object"]
    rel = note["relation"]
    if note["opened"]:
        r = receptacle_words(rng, note["from"], rel, ctx)
        obj = name(rng, kind, "target_obj", ctx, 0.2)
        template = rng.choice(["open/n the {r} and take/n out/d the {o}", "open/n the {r} and pick/n up/d the {o}",
                               "open/n the {r} , remove/n the {o}", "take/n the {o} out/d of the {r}",
                               "open/n the {r} and grab/n the {o}", "open/n the {r} , take/n the {o} out/d",
                               "open/n the {r} and remove/n the {o} from inside/rr"])
        out = words(template, r=r, o=obj)
        if rng.random() < 0.7:
            out += words(rng.choice(["and close/n the {r}", "then close/n the door/r", "and close/n it", "and shut/n the {r}",
                                     ", then close/n the {r}", "and close/n the door/r"]),
                         r=name(rng, note["from"], "refinement_obj"))
        return out
    verb = rng.choice(["pick/n up/d", "pick/n up/d", "pick/n up/d", "take/n", "grab/n", "get/n", "remove/n", "pick/n up/d"])
    phrase = object_phrase(rng, kind, rel, ctx)
    if verb == "pick/n up/d" and rng.random() < 0.12:
        return words("pick/n {p} up/d", p=phrase)
    return words(f"{verb} {{p}}", p=phrase)


def put_sentence(rng, note, attribute=None, ctx=None):
    ctx = {} if ctx is None else ctx
    kind, r_kind = note["object"], note["to"]
    obj = name(rng, kind, "target_obj", ctx, 0.15)
    if attribute and rng.random() < 0.4:
        obj = [(attribute, "target_attri")] + obj
    the = "the"
    if ctx.get("placed", {}).get(kind) and rng.random() < 0.4:
        the = rng.choice(["the second", "the other"])
    rec = name(rng, r_kind, "refinement_obj", ctx, 0.12)
    prep = rng.choice(["in/rr", "inside/rr", "into/rr", "in/rr"]) if r_kind in INSIDE else rng.choice(
        ["on/rr", "on/rr", "onto/rr", "on/rr top/rr of", "on/rr", "on/rr to"])
    if note["opened"]:
        template = rng.choice(["open/n the {r} and put/n the {o} inside/rr", "open/n the {r} , place/n the {o} inside/rr and close/n the door/r",
                               "put/n the {o} in/rr the {r} and close/n the door/r", "open/n the {r} and put/n the {o} in/rr it",
                               "open/n the {r} , put/n the {o} in/rr and close/n it", "open/n the {r} and place/n the {o} inside/rr , then close/n the {r}"])
        return words(template, r=rec, o=obj)
    if r_kind == "GarbageCan" and rng.random() < 0.3:
        return words(rng.choice([f"drop/n {the} {{o}} {prep} the {{r}}", f"throw/n {the} {{o}} {prep} the {{r}}"]), o=obj, r=rec)
    template = rng.choice([f"put/n {the} {{o}} {prep} the {{r}}", f"place/n {the} {{o}} {prep} the {{r}}",
                           f"set/n {the} {{o}} down/d {prep} the {{r}}", f"put/n {the} {{o}} down/d {prep} the {{r}}",
                           f"put/n it {prep} the {{r}}", f"leave/n {the} {{o}} {prep} the {{r}}", f"place/n {the} {{o}} {prep} the {{r}}",
                           f"put/n down/d {the} {{o}} {prep} the {{r}}", f"set/n {the} {{o}} {prep} the {{r}}"])
    return words(template, o=obj, r=rec)


CHANGE_TEMPLATES = {
    "HeatObject": ["heat/n the {o} in/rr the {a}", "heat/n up/d the {o} in/rr the {a}", "cook/n the {o} in/rr the {a}",
                   "put/n the {o} in/rr the {a} , turn/n it on/d and take/n it out/d",
                   "open/n the {a} , put/n the {o} inside/rr , close/n the door/r and turn/n it on/d , then take/n the {o} out/d",
                   "heat/n the {o} in/rr the {a} then take/n it out/d", "warm/n the {o} in/rr the {a} and take/n it back/d out/d",
                   "microwave/n the {o} for a few seconds", "cook/n the {o} in/rr the {a} , then remove/n it",
                   "place/n the {o} in/rr the {a} , close/n the door/r , wait a moment and take/n it out/d"],
    "CoolObject": ["chill/n the {o} in/rr the {a}", "cool/n the {o} in/rr the {a}",
                   "put/n the {o} in/rr the {a} , close/n the door/r , then take/n it back/d out/d",
                   "open/n the {a} , put/n the {o} inside/rr and close/n it , then open/n it and take/n the {o} out/d",
                   "cool/n the {o} in/rr the {a} and take/n it out/d again", "place/n the {o} in/rr the {a} to chill/n it , then remove/n it",
                   "put/n the {o} in/rr the {a} for a few seconds then take/n it out/d", "chill/n the {o} in/rr the {a} and remove/n it"],
    "CleanObject": ["rinse/n the {o} in/rr the {a}", "wash/n the {o} in/rr the {a}", "clean/n the {o} in/rr the {a}",
                    "put/n the {o} in/rr the {a} , turn/n the water on/d and off/d , then pick/n it up/d",
                    "rinse/n off/d the {o} in/rr the {a} and pick/n it up/d again", "wash/n the {o} off/d in/rr the {a} and take/n it out/d",
                    "rinse/n the {o} with water in/rr the {a}", "clean/n the {o} in/rr the {a} and take/n it out/d",
                    "put/n the {o} in/rr the {a} , run the water , then take/n it out/d"],
}
ATTRIBUTES = {"HeatObject": ["hot", "heated", "warm", "cooked", "warmed"], "CoolObject": ["cold", "chilled", "cool", "cooled"],
              "CleanObject": ["clean", "washed", "rinsed", "wet"]}


def change_sentence(rng, note, ctx=None):
    appliance = name(rng, note["appliance"], "refinement_obj", ctx, 0.1)
    return words(rng.choice(CHANGE_TEMPLATES[note["kind"]]), o=name(rng, note["object"], "target_obj", ctx, 0.1), a=appliance)


def slice_sentence(rng, note, ctx=None):
    parts = dict(o=name(rng, note["object"], "target_obj", ctx, 0.15), k=name(rng, note["tool"], "refinement_obj"),
                 r=name(rng, note["on"], "refinement_obj", ctx, 0.1))
    return words(rng.choice(["slice/n the {o}", "cut/n the {o}", "slice/n the {o} with/rr the {k}", "cut/n the {o} into slices",
                             "slice/n up/d the {o} on/rr the {r}", "cut/n the {o} on/rr the {r} into pieces", "use the {k} to slice/n the {o}",
                             "cut/n up/d the {o}", "slice/n the {o} on/rr the {r}", "cut/n the {o} on/rr the {r}", "slice/n the {o} into pieces"]), **parts)


def toggle_sentence(rng, note, ctx=None):
    lamp = name(rng, note["object"], "target_obj", ctx, 0.2)
    held = name(rng, note["held"], "refinement_obj", ctx, 0.1) if note["held"] else [("it", "O")]
    return words(rng.choice(["turn on/n the {l}", "turn on/n the {l}", "switch on/n the {l}", "turn the {l} on/n",
                             "turn on/n the {l} while holding/n the {h}", "look/n at the {h} under/rr the light of the {l}",
                             "hold/n the {h} up/d and turn on/n the {l}", "click the {l} on/n", "turn on/n the {l}",
                             "switch the {l} on/n"]), l=lamp, h=held)


TASK_TEMPLATES = {
    "pick_and_place_simple": ["put/n {o} {p} {r}", "place/n {o} {p} {r}", "move/n {o} to the {rn}", "put/n {o} {p} {r}",
                              "take/n {o} and put/n it {p} {r}"],
    "pick_two_obj_and_place": ["put/n two/ta {os} {p} {r}", "place/n two/ta {os} {p} {r}", "move/n two/ta {os} to the {rn}",
                               "put/n both/ta {os} {p} {r}", "place/n a pair of {os} {p} {r}"],
    "look_at_obj_in_light": ["examine/n {o} by/rr the light of the {l}", "look/n at {o} under/rr the {l}",
                             "pick/n up/d {o} and turn on/n the {l}", "inspect/n {o} in/rr the light of the {l}",
                             "hold/n {o} and turn on/n the {l}", "examine/n {o} under/rr the {l}"],
    "pick_clean_then_place_in_recep": ["put/n a clean/ta {on} {p} {r}", "put/n a cleaned/ta {on} {p} {r}",
                                       "wash/n a dirty/ta {on} and put/n it {p} {r}", "wash/n {o} and put/n it {p} {r}",
                                       "rinse/n off/d {o} and place/n it {p} {r}", "place/n a washed/ta {on} {p} {r}",
                                       "put/n a rinsed/ta {on} {p} {r}"],
    "pick_heat_then_place_in_recep": ["put/n a heated/ta {on} {p} {r}", "place/n a microwaved/ta {on} {p} {r}", "heat/n {o} and put/n it {p} {r}",
                                      "cook/n {o} in/rr the microwave/r and place/n it {p} {r}", "place/n a hot/ta {on} {p} {r}",
                                      "put/n a warm/ta {on} {p} {r}"],
    "pick_cool_then_place_in_recep": ["put/n a chilled/ta {on} {p} {r}", "cool/n {o} and put/n it {p} {r}",
                                      "chill/n {o} in/rr the fridge/r and place/n it {p} {r}", "place/n a cold/ta {on} {p} {r}",
                                      "put/n a cooled/ta {on} {p} {r}"],
    "pick_and_place_with_movable_recep": ["put/n {o} in/rr a {m} {p} {r}", "place/n a {m} with {o} in/rr it {p} {r}",
                                          "move/n {o} in/rr a {m} to the {rn}", "put/n a {m} holding {o} {p} {r}"],
}


def task_sentence(rng, record, ctx=None):
    p = record["pddl_params"]
    kind = p["object_target"] + ("Sliced" if p["object_sliced"] else "")
    on = name(rng, kind, "target_obj", ctx, 0.15)
    r_kind = p["parent_target"] or "CounterTop"
    prep = rng.choice(["in/rr", "into/rr"]) if r_kind in INSIDE else rng.choice(["on/rr", "onto/rr"])
    article = rng.choice(["a", "the", "a"])
    slots = dict(o=[("an" if article == "a" and on[0][0][0] in "aeiou" else article, "O")] + on, on=on, os=plural(name(rng, kind, "target_obj")),
                 p=words(prep), r=words(rng.choice(["the", "a", "the"])) + name(rng, r_kind, "refinement_obj", ctx, 0.1),
                 rn=name(rng, r_kind, "refinement_obj"), l=name(rng, p["toggle_target"] or "DeskLamp", "refinement_obj"),
                 m=name(rng, p["mrecep_target"] or "Bowl", "refinement_obj"))
    return words(rng.choice(TASK_TEMPLATES[record["task_type"]]), **slots)


def surface(rng, labelled):
    """Text of labelled words as an annotator types it: often capitalised, sometimes a final period,
    commas kept only when typed ('open the fridge ,' becomes 'open the fridge,'). Returns (text,
    labels) with one label per whitespace token."""
    tokens, labels = [], []
    keep_commas = rng.random() < 0.6
    for w, label in labelled:
        if w == ",":
            if keep_commas and tokens and not tokens[-1].endswith(","):
                tokens[-1] += ","
            continue
        tokens.append(w)
        labels.append(label)
    if rng.random() < 0.8:
        tokens[0] = tokens[0][0].upper() + tokens[0][1:]
    if rng.random() < 0.55:
        tokens[-1] += "."
    return " ".join(tokens), labels


SENTENCES = {"pickup": pickup_sentence, "slice": slice_sentence, "toggle": toggle_sentence, "HeatObject": change_sentence,
             "CoolObject": change_sentence, "CleanObject": change_sentence}


def annotate(rng, record, notes):
    """One turk annotation: {task_desc, high_descs, votes} as ALFRED stores it, plus the slot labels
    (task_slots, high_slots: one label per whitespace token) and intents (high_intents). One
    annotator's memory (`ctx`) runs through it: how they describe each type, what is held, where
    they have been, what state the object is in."""
    ctx = {"room": (record.get("scene") or {}).get("scene_num", 0) // 100}
    text, slots = surface(rng, task_sentence(rng, record, ctx))
    ann = {"task_desc": text, "task_slots": slots, "high_descs": [], "high_slots": [], "high_intents": [], "votes": [1, 1, 1]}
    changed = None
    notes = [n for n in notes if n["kind"] != "end"]
    for i, note in enumerate(notes):
        if note["kind"] == "goto":
            nxt = notes[i + 1] if i + 1 < len(notes) else None
            carry = ctx.get("held") and rng.random() < 0.2
            labelled = carry_sentence(rng, note, ctx) if carry else goto_sentence(rng, note, ctx, nxt)
        elif note["kind"] == "put":
            labelled = put_sentence(rng, note, rng.choice(ATTRIBUTES[changed]) if changed else None, ctx)
            ctx.setdefault("placed", collections.Counter())[note["object"]] += 1
            ctx["held"] = None
        else:
            labelled = SENTENCES[note["kind"]](rng, note, ctx)
        if note["kind"] == "pickup":
            ctx["held"] = note["object"]
        changed = note["kind"] if note["kind"] in ATTRIBUTES else changed
        text, slots = surface(rng, labelled)
        ann["high_descs"].append(text)
        ann["high_slots"].append(slots)
        ann["high_intents"].append("navigation" if note["kind"] == "goto" else "n_navigation")
    return ann


# ---------------------------------------------------------------------------------------------
# 5. JointBERT export: {split}/seq.in, seq.out, label
def labelled_sentences(records, with_task_desc=False):
    """(words, slot labels, intent) of every high_desc (and task_desc) of the records; words are the
    whitespace tokens of the text with punctuation stripped, as in MoViLan's seq.in."""
    for r in records:
        for ann in r["turk_annotations"]["anns"]:
            items = list(zip(ann["high_descs"], ann["high_slots"], ann["high_intents"]))
            if with_task_desc:
                items.append((ann["task_desc"], ann["task_slots"], "n_navigation"))
            for text, slots, intent in items:
                words = [re.sub(r"[^\w'-]", "", w) for w in text.split()]
                yield words, slots, intent


def export_slots(records, out, split=None, dev_share=0.05, test_share=0.05, with_task_desc=False, limit=0):
    """Write the JointBERT layout under `out`: one split named `split`, or train/dev/test divided by
    episode (a stable hash of its task_id). `limit` > 0 keeps that many sentences of each split, evenly
    spread over the episodes (to mix a few generated sentences with a human-labelled set). Returns
    {split: sentence count}."""
    groups = collections.defaultdict(list)
    for r in records:
        if split:
            name = split
        else:
            u = (zlib.crc32(r["task_id"].encode()) % 10000) / 10000
            name = "dev" if u < dev_share else "test" if u < dev_share + test_share else "train"
        groups[name].extend(labelled_sentences([r], with_task_desc))
    out = Path(out)
    for name, rows in groups.items():
        if 0 < limit < len(rows):
            rows[:] = [rows[int(i * len(rows) / limit)] for i in range(limit)]
        d = out / name
        d.mkdir(parents=True, exist_ok=True)
        atomic_write(d / "seq.in", "".join(" ".join(w) + "\n" for w, _, _ in rows))
        atomic_write(d / "seq.out", "".join(" ".join(s) + "\n" for _, s, _ in rows))
        atomic_write(d / "label", "".join(i + "\n" for _, _, i in rows))
    atomic_write(out / "slot_label.txt", "\n".join(["PAD", "UNK"] + SLOT_LABELS) + "\n")
    atomic_write(out / "intent_label.txt", "UNK\nnavigation\nn_navigation\n")
    return {k: len(v) for k, v in groups.items()}


# ---------------------------------------------------------------------------------------------
# Realism figures: generated vs ALFRED sentences
def sentences(records):
    for r in records:
        for ann in r["turk_annotations"]["anns"]:
            for text in [ann["task_desc"]] + list(ann["high_descs"]):
                yield re.findall(r"[a-z0-9']+", text.lower())


def sentence_stats(records, top=500):
    words = collections.Counter()
    lengths = collections.Counter()
    n = 0
    for s in sentences(records):
        words.update(s)
        lengths[min(len(s) // 5 * 5, 40)] += 1
        n += 1
    types = collections.Counter(r["task_type"] for r in records)
    return {"sentences": n, "vocabulary": len(words), "words": words, "lengths": lengths, "types": types,
            "mean_length": sum(len(s) for s in sentences(records)) / max(n, 1)}


def compare(alfred_records, generated_records, top=500):
    """Vocabulary sizes, the share of ALFRED's `top` most frequent words the generator uses, length
    histograms (5-word bins, 40+ last) and task-type mixes, as printable lines."""
    a, g = sentence_stats(alfred_records), sentence_stats(generated_records)
    common = [w for w, _ in a["words"].most_common(top)]
    used = sum(w in g["words"] for w in common)
    lines = [f"{'':22s}{'ALFRED':>12s}{'generated':>12s}",
             f"{'episodes':22s}{len(alfred_records):12d}{len(generated_records):12d}",
             f"{'sentences':22s}{a['sentences']:12d}{g['sentences']:12d}",
             f"{'vocabulary':22s}{a['vocabulary']:12d}{g['vocabulary']:12d}",
             f"{'mean words/sentence':22s}{a['mean_length']:12.1f}{g['mean_length']:12.1f}",
             f"ALFRED top-{top} words used by the generator: {used}/{top} = {used / top:.1%}",
             f"generated words ALFRED never uses: {sorted(set(g['words']) - set(a['words']))[:30]}",
             "sentence length (words)   ALFRED  generated"]
    for b in range(0, 45, 5):
        label = f"{b}-{b + 4}" if b < 40 else "40+"
        lines.append(f"  {label:22s}{a['lengths'][b] / max(a['sentences'], 1):8.1%}{g['lengths'][b] / max(g['sentences'], 1):10.1%}")
    lines.append("task types                ALFRED  generated")
    for kind in alfred.TASK_TYPES:
        lines.append(f"  {kind:34s}{a['types'][kind] / max(len(alfred_records), 1):7.1%}"
                     f"{g['types'][kind] / max(len(generated_records), 1):8.1%}")
    return lines


@cli_errors
def main(argv=None):
    parser = argparse.ArgumentParser(description="Generated vs ALFRED instructions: vocabulary, top-word coverage, lengths, task types.")
    sub = parser.add_subparsers(dest="command", required=True)
    s = sub.add_parser("stats", help="compare generated sentences with ALFRED's")
    s.add_argument("--alfred", required=True, help="ALFRED traj_data .jsonl.gz (e.g. train)")
    s.add_argument("--generated", required=True, help="generated .jsonl.gz")
    s.add_argument("--top", type=positive_int, default=500)
    for p in (parser, s):
        add_debug_flag(p)
    args = parser.parse_args(argv)
    real, _ = alfred.load_episodes(args.alfred, quiet=True)
    gen, _ = alfred.load_episodes(args.generated, quiet=True)
    as_records = lambda eps: [{"task_type": e.task_type, "turk_annotations": {"anns": e.annotations}} for e in eps]
    print("\n".join(compare(as_records(real), as_records(gen), args.top)))


if __name__ == "__main__":
    sys.exit(main())
