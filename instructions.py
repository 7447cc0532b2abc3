"""Human-like instructions for the generated episodes, with a MoViLan slot label per word and an
intent per sentence (issue 4, step 3), their JointBERT export, and the realism figures that compare
them with ALFRED's human annotations.

tasks.py runs the expert and leaves one note per sub-goal (what was done, to what, from where, and
how the agent walked); annotate() turns the notes of an episode into one ALFRED turk annotation.

    python alfred.py export-slots gen_train.jsonl.gz --out gen_slots      # JointBERT layout
    python instructions.py stats --alfred ../shared/data/alfred/train.jsonl.gz --generated gen_train.jsonl.gz
"""
import argparse
import collections
import re
import sys
import zlib
from pathlib import Path

import numpy as np

import alfred
import sim

# 4. Instructions with MoViLan's slot labels. Templates are written word by word; a word may carry a
# label code after '/', a {slot} is filled with labelled words, anything else is labelled O. The
# conventions follow ../shared/data/movilan_slots (majority label of each word there): navigation
# verbs are action_navi and their directions action_desc ("turn/action_navi left/action_desc");
# "face" is target_rel; step counts are action_intensity; the place walked to is target_obj and
# "on your left" marks agent_dir; manipulation verbs are action_n_navi ("pick/n up/d"), the
# object handled is target_obj, the receptacle or landmark refinement_obj behind a refinement_rel
# preposition ("in", "on", "from", "to the left of"); states such as "hot" are target_attri.
SLOT_LABELS = ["O", "action_navi", "action_n_navi", "action_desc", "action_intensity", "target_obj",
               "target_rel", "refinement_obj", "refinement_rel", "refinement_attri", "target_attri", "agent_dir"]
CODES = {"v": "action_navi", "n": "action_n_navi", "d": "action_desc", "i": "action_intensity",
         "t": "target_obj", "tr": "target_rel", "ta": "target_attri", "r": "refinement_obj",
         "rr": "refinement_rel", "ra": "refinement_attri", "g": "agent_dir"}

# What ALFRED's annotators call each type (most frequent first), from reading train's high_descs.
NAMES = {k: v.split(",") for k, v in {
    "AlarmClock": "alarm clock,clock", "Apple": "apple", "AppleSliced": "apple slice,slice of apple,piece of apple",
    "ArmChair": "arm chair,chair,armchair", "BaseballBat": "baseball bat,bat", "BasketBall": "basketball,ball",
    "BathtubBasin": "bathtub,tub", "Bed": "bed", "Book": "book", "Bowl": "bowl", "Box": "box,cardboard box",
    "Bread": "bread,loaf of bread", "BreadSliced": "slice of bread,bread slice,piece of bread",
    "ButterKnife": "butter knife,knife", "Cabinet": "cabinet,cupboard", "Candle": "candle", "Cart": "cart",
    "CD": "cd,disc", "CellPhone": "cell phone,phone,cellphone", "Cloth": "cloth,rag,towel",
    "CoffeeMachine": "coffee maker,coffee machine", "CoffeeTable": "coffee table,table",
    "CounterTop": "counter,countertop,kitchen counter,counter top", "CreditCard": "credit card,card",
    "Cup": "cup,glass", "Desk": "desk", "DeskLamp": "lamp,desk lamp,light", "DiningTable": "table,dining table,kitchen table",
    "DishSponge": "sponge,dish sponge", "Drawer": "drawer", "Dresser": "dresser,chest of drawers", "Egg": "egg",
    "Faucet": "faucet,tap", "FloorLamp": "lamp,floor lamp,light", "Fork": "fork", "Fridge": "fridge,refrigerator",
    "GarbageCan": "trash can,garbage can,bin,trash bin", "Glassbottle": "glass bottle,bottle",
    "HandTowel": "hand towel,towel", "HandTowelHolder": "towel holder,towel rack", "Kettle": "kettle,tea kettle",
    "KeyChain": "keys,key chain,set of keys", "Knife": "knife", "Ladle": "ladle", "Laptop": "laptop",
    "LaundryHamper": "hamper,laundry basket", "Lettuce": "lettuce,head of lettuce",
    "LettuceSliced": "slice of lettuce,lettuce slice,piece of lettuce", "Microwave": "microwave",
    "Mug": "mug,cup,coffee mug", "Newspaper": "newspaper,paper", "Ottoman": "ottoman,foot stool",
    "Pan": "pan,frying pan,skillet", "PaperTowel": "paper towel,paper towels", "Pen": "pen", "Pencil": "pencil",
    "PepperShaker": "pepper shaker,shaker", "Pillow": "pillow", "Plate": "plate", "Plunger": "plunger",
    "Pot": "pot,cooking pot", "Potato": "potato", "PotatoSliced": "slice of potato,potato slice,piece of potato",
    "RemoteControl": "remote,remote control", "Safe": "safe", "SaltShaker": "salt shaker,shaker",
    "Shelf": "shelf", "SideTable": "side table,table,night stand,end table", "SinkBasin": "sink,sink basin",
    "SoapBar": "bar of soap,soap", "SoapBottle": "soap bottle,soap,bottle of soap", "Sofa": "couch,sofa",
    "Spatula": "spatula", "Spoon": "spoon", "SprayBottle": "spray bottle,bottle", "Statue": "statue,figurine",
    "StoveBurner": "stove,burner,stove top", "TennisRacket": "tennis racket,racket",
    "TissueBox": "tissue box,box of tissues,tissues", "Toaster": "toaster", "Toilet": "toilet",
    "ToiletPaper": "toilet paper,roll of toilet paper", "ToiletPaperHanger": "toilet paper holder,holder",
    "ToiletPaperRoll": "toilet paper roll,roll of toilet paper", "Tomato": "tomato",
    "TomatoSliced": "slice of tomato,tomato slice,piece of tomato", "TowelHolder": "towel bar,towel rack",
    "TVStand": "tv stand,stand", "Vase": "vase", "Watch": "watch", "WateringCan": "watering can",
    "WineBottle": "wine bottle,bottle", "Television": "tv,television", "HousePlant": "plant,house plant",
    "Stool": "stool", "Chair": "chair", "Window": "window", "Bathtub": "bathtub,tub", "Sink": "sink",
    "Towel": "towel", "Laptop ": "laptop"}.items()}
INSIDE = {"Fridge", "Cabinet", "Drawer", "Microwave", "SinkBasin", "BathtubBasin", "GarbageCan", "Box", "Safe",
          "Pot", "Pan", "Bowl", "Cup", "Mug", "LaundryHamper", "Toaster", "Sink"}
PLURAL = {"knife": "knives", "box": "boxes", "potato": "potatoes", "tomato": "tomatoes", "glass": "glasses",
          "keys": "sets of keys", "lettuce": "heads of lettuce", "bread": "loaves of bread", "cd": "cds",
          "watch": "watches", "tissues": "boxes of tissues", "soap": "bars of soap", "shelf": "shelves"}
NUMBERS = {1: "one", 2: "two", 3: "three", 4: "four"}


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


def name(rng, kind, label):
    """A synonym of an object type, every word labelled `label`."""
    options = NAMES.get(kind) or [re.sub(r"(?<!^)(?=[A-Z])", " ", kind).lower()]
    return [(w, label) for w in rng.choice(options).split()]


def plural(named):
    """'apple' -> 'apples', 'slice of apple' -> 'slices of apple' (labels kept)."""
    text = " ".join(w for w, _ in named)
    if text in PLURAL:
        return [(w, named[0][1]) for w in PLURAL[text].split()]
    head = 0 if len(named) > 2 and named[1][0] == "of" else len(named) - 1
    w, label = named[head]
    w = PLURAL.get(w, w[:-1] + "ies" if w.endswith("y") and w[-2] not in "aeiou" else w + ("es" if w.endswith(("s", "sh", "ch")) else "s"))
    return named[:head] + [(w, label)] + named[head + 1:]


def relation(house, object_id, meta):
    """A spatial refinement of an object as seen from the current pose: its receptacle and, when a
    differently named visible thing lies within 0.5 m, whether the object is to the left or right of
    it (camera's right axis) or next to it."""
    obj = house.object(object_id)
    parents = obj.get("parentReceptacles") or []
    centre = sim.vec(obj["axisAlignedBoundingBox"]["center"])
    right = planner_right(house.rotation)
    best = None
    for o in meta["objects"]:
        if not o["visible"] or o["objectId"] == object_id or o["objectType"] == obj["objectType"] \
                or o["objectId"] in parents or o["objectType"] not in NAMES or o["objectType"] in ("CounterTop", "Cabinet", "Drawer"):
            continue
        offset = centre - sim.vec(o["axisAlignedBoundingBox"]["center"])
        gap = float(np.hypot(offset[0], offset[2]))
        if gap < 0.5 and (best is None or gap < best[0]):
            side = float(offset @ right)
            best = (gap, o["objectType"], "left" if side < -0.1 else "right" if side > 0.1 else "next")
    return {"on": house.object(parents[0])["objectType"] if parents else "",
            "neighbor": best[1] if best else "", "side": best[2] if best else ""}


def planner_right(rotation):
    yaw = np.radians(rotation)
    return np.array([np.cos(yaw), 0.0, -np.sin(yaw)])


def object_phrase(rng, kind, rel, label="t", refine=0.5):
    """'the apple', 'the apple on the counter', 'the mug to the left of the coffee maker'."""
    obj = name(rng, kind, CODES[label])
    if rel and rng.random() < refine:
        if rel.get("neighbor") and rng.random() < 0.6:
            nb = name(rng, rel["neighbor"], "refinement_obj")
            side = {"left": "to the left/rr of", "right": "to the right/rr of"}.get(rel["side"], rng.choice(["next/rr to", "near/rr", "by/rr"]))
            return words(f"the {{o}} {side} the {{n}}", o=obj, n=nb)
        if rel.get("on") in NAMES:
            prep = "in/rr" if rel["on"] in INSIDE else rng.choice(["on/rr", "on/rr", "from/rr"])
            return words(f"the {{o}} {prep} the {{r}}", o=obj, r=name(rng, rel["on"], "refinement_obj"))
    return words(rng.choice(["the {o}", "the {o}", "a {o}"]), o=obj)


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
        return words(rng.choice(["turn/v around/d", "turn/v around/d", "turn/v all the way around/d"]))
    return words(rng.choice(["turn/v {s}", "turn/v {s}", "turn/v to the {s}", "go/v {s}", "make a {s} turn/v"]),
                 s=[(side, "action_desc")])


def walk_words(rng, steps, last, dest):
    if last:
        verb = rng.choice(["walk/v to", "go/v to", "head/v to", "move/v to", "walk/v over/d to", "walk/v forward/d to",
                           "go/v straight/d to", "continue/v to"])
        if steps >= 8 and rng.random() < 0.3:
            verb = rng.choice(["walk/v across/d the room/t to", "go/v across/d the room/t to"])
        return words(f"{verb} the {{d}}", d=dest)
    if steps <= 3 and rng.random() < 0.6:
        n = [(rng.choice(["a", "one"]) if steps == 1 else NUMBERS[steps], "action_intensity")]
        step = [("step" if steps == 1 else "steps", "action_intensity")]
        return words(rng.choice(["take/v {n} {s} forward/d", "go/v forward/d {n} {s}", "move/v {n} {s} ahead"]), n=n, s=step)
    return words(rng.choice(["walk/v forward/d", "go/v straight/d", "walk/v straight/d ahead", "head/v forward/d",
                             "walk/v a bit", "keep/v walking"]))


def goto_sentence(rng, note):
    """A GotoLocation high_desc from the expert's path: its turns and runs, told as people do."""
    kind = note["outer"] if note["outer"] and rng.random() < 0.75 else note["target"]
    dest = name(rng, kind, "target_obj")
    segments = path_segments(note["actions"])
    tilt = note["end"][2] - note["start"][2]
    if not any(s[0] == "walk" for s in segments):
        if not segments:
            verb = "look/v down/d at" if tilt > 0 else "look/v up/d at" if tilt < 0 else "look/v at"
            return words(f"{verb} the {{d}}", d=dest)
        out = []
        for s in segments:
            out += turn_words(rng, s[1]) + [("and", "O")]
        out = out[:-1]
        return out + words(rng.choice(["to face/tr the {d}", "and face/tr the {d}", "towards/d the {d}", "to the {d}"]), d=dest)
    if rng.random() < 0.12 or len(segments) > 5:
        head = turn_words(rng, segments[0][1]) + [("and", "O")] if segments[0][0] == "turn" and rng.random() < 0.7 else []
        out = head + walk_words(rng, 10, True, dest)
    else:
        last_walk = max(i for i, s in enumerate(segments) if s[0] == "walk")
        out = []
        for i, s in enumerate(segments[:last_walk + 1]):
            if out:
                out += [(w, "O") for w in rng.choice([["and"], ["then"], ["and", "then"], ["and"]])]
            out += turn_words(rng, s[1]) if s[0] == "turn" else walk_words(rng, s[1], i == last_walk, dest)
        for s in segments[last_walk + 1:]:
            out += words(rng.choice(["then", "and", "and then"])) + turn_words(rng, s[1])
            out += words(rng.choice(["to face/tr the {d}", "to the {d}", "towards/d the {d}"]), d=name(rng, kind, "target_obj"))
    side = _side_of(note)
    if side and rng.random() < 0.2:
        out += words(f"on your {side}/g")
    return out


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
    side = float((centre - np.array([i * sim.GRID, 0, k * sim.GRID])) @ planner_right(heading))
    ahead = float((centre - np.array([i * sim.GRID, 0, k * sim.GRID])) @ np.array([np.sin(np.radians(heading)), 0, np.cos(np.radians(heading))]))
    return ("left" if side < 0 else "right") if abs(side) > abs(ahead) else None


def pickup_sentence(rng, note):
    kind = note["object"]
    rel = note["relation"]
    if note["opened"]:
        r = name(rng, note["from"], "refinement_obj")
        obj = name(rng, kind, "target_obj")
        close = rng.random() < 0.7
        template = rng.choice(["open/n the {r} and take/n out/d the {o}", "open/n the {r} and pick/n up/d the {o}",
                               "open/n the {r} , remove/n the {o}", "take/n the {o} out/d of the {r}"])
        out = words(template, r=r, o=obj)
        if close:
            out += words(rng.choice(["and close/n the {r}", "then close/n the door/r", "and close/n it",
                                     "and shut/n the {r}"]), r=name(rng, note["from"], "refinement_obj"))
        return out
    verb = rng.choice(["pick/n up/d", "pick/n up/d", "take/n", "grab/n", "get/n", "pick/n up/d"])
    return words(f"{verb} {{p}}", p=object_phrase(rng, kind, rel))


def put_sentence(rng, note, attribute=None):
    kind, r_kind = note["object"], note["to"]
    obj = name(rng, kind, "target_obj")
    if attribute and rng.random() < 0.4:
        obj = [(attribute, "target_attri")] + obj
    rec = name(rng, r_kind, "refinement_obj")
    prep = rng.choice(["in/rr", "inside/rr", "into/rr"]) if r_kind in INSIDE else rng.choice(["on/rr", "on/rr", "onto/rr", "on/rr top/rr of"])
    if note["opened"]:
        template = rng.choice(["open/n the {r} and put/n the {o} inside/rr", "open/n the {r} , place/n the {o} inside/rr and close/n the door/r",
                               "put/n the {o} in/rr the {r} and close/n the door/r", "open/n the {r} and put/n the {o} in/rr it"])
        return words(template, r=rec, o=obj)
    template = rng.choice([f"put/n the {{o}} {prep} the {{r}}", f"place/n the {{o}} {prep} the {{r}}",
                           f"set/n the {{o}} down/d {prep} the {{r}}", f"put/n the {{o}} down/d {prep} the {{r}}",
                           f"put/n it {prep} the {{r}}", f"leave/n the {{o}} {prep} the {{r}}"])
    return words(template, o=obj, r=rec)


CHANGE_TEMPLATES = {
    "HeatObject": ["heat/n the {o} in/rr the {a}", "heat/n up/d the {o} in/rr the {a}", "cook/n the {o} in/rr the {a}",
                   "put/n the {o} in/rr the {a} , turn/n it on/d and take/n it out/d",
                   "open/n the {a} , put/n the {o} inside/rr , close/n the door/r and turn/n it on/d , then take/n the {o} out/d",
                   "heat/n the {o} in/rr the {a} then take/n it out/d", "warm/n the {o} in/rr the {a} and take/n it back/d out/d"],
    "CoolObject": ["chill/n the {o} in/rr the {a}", "cool/n the {o} in/rr the {a}",
                   "put/n the {o} in/rr the {a} , close/n the door/r , then take/n it back/d out/d",
                   "open/n the {a} , put/n the {o} inside/rr and close/n it , then open/n it and take/n the {o} out/d",
                   "cool/n the {o} in/rr the {a} and take/n it out/d again", "place/n the {o} in/rr the {a} to chill/n it , then remove/n it"],
    "CleanObject": ["rinse/n the {o} in/rr the {a}", "wash/n the {o} in/rr the {a}", "clean/n the {o} in/rr the {a}",
                    "put/n the {o} in/rr the {a} , turn/n the water on/d and off/d , then pick/n it up/d",
                    "rinse/n off/d the {o} in/rr the {a} and pick/n it up/d again", "wash/n the {o} off/d in/rr the {a} and take/n it out/d"],
}
ATTRIBUTES = {"HeatObject": ["hot", "heated", "warm", "cooked"], "CoolObject": ["cold", "chilled", "cool", "cooled"],
              "CleanObject": ["clean", "washed", "rinsed", "wet"]}


def change_sentence(rng, note):
    appliance = name(rng, note["appliance"], "refinement_obj")
    return words(rng.choice(CHANGE_TEMPLATES[note["kind"]]), o=name(rng, note["object"], "target_obj"), a=appliance)


def slice_sentence(rng, note):
    parts = dict(o=name(rng, note["object"], "target_obj"), k=name(rng, note["tool"], "refinement_obj"),
                 r=name(rng, note["on"], "refinement_obj"))
    return words(rng.choice(["slice/n the {o}", "cut/n the {o}", "slice/n the {o} with/rr the {k}", "cut/n the {o} into slices",
                             "slice/n up/d the {o} on/rr the {r}", "cut/n the {o} on/rr the {r} into pieces", "use the {k} to slice/n the {o}"]), **parts)


def toggle_sentence(rng, note):
    lamp = name(rng, note["object"], "target_obj")
    held = name(rng, note["held"], "refinement_obj") if note["held"] else [("it", "O")]
    return words(rng.choice(["turn on/n the {l}", "turn on/n the {l}", "switch on/n the {l}", "turn the {l} on/n",
                             "turn on/n the {l} while holding/n the {h}", "look/n at the {h} under/rr the light of the {l}",
                             "hold/n the {h} up/d and turn on/n the {l}", "click the {l} on/n"]), l=lamp, h=held)


TASK_TEMPLATES = {
    "pick_and_place_simple": ["put/n {o} {p} {r}", "place/n {o} {p} {r}", "move/n {o} to the {rn}", "put/n {o} {p} {r}"],
    "pick_two_obj_and_place": ["put/n two/ta {os} {p} {r}", "place/n two/ta {os} {p} {r}", "move/n two/ta {os} to the {rn}",
                               "put/n both/ta {os} {p} {r}"],
    "look_at_obj_in_light": ["examine/n {o} by/rr the light of the {l}", "look/n at {o} under/rr the {l}",
                             "pick/n up/d {o} and turn on/n the {l}", "inspect/n {o} in/rr the light of the {l}",
                             "hold/n {o} and turn on/n the {l}"],
    "pick_clean_then_place_in_recep": ["put/n a clean/ta {on} {p} {r}", "wash/n {o} and put/n it {p} {r}",
                                       "rinse/n off/d {o} and place/n it {p} {r}", "place/n a washed/ta {on} {p} {r}"],
    "pick_heat_then_place_in_recep": ["put/n a heated/ta {on} {p} {r}", "heat/n {o} and put/n it {p} {r}",
                                      "cook/n {o} in/rr the microwave/r and place/n it {p} {r}", "place/n a hot/ta {on} {p} {r}"],
    "pick_cool_then_place_in_recep": ["put/n a chilled/ta {on} {p} {r}", "cool/n {o} and put/n it {p} {r}",
                                      "chill/n {o} in/rr the fridge/r and place/n it {p} {r}", "place/n a cold/ta {on} {p} {r}"],
    "pick_and_place_with_movable_recep": ["put/n {o} in/rr a {m} {p} {r}", "place/n a {m} with {o} in/rr it {p} {r}",
                                          "move/n {o} in/rr a {m} to the {rn}", "put/n a {m} holding {o} {p} {r}"],
}


def task_sentence(rng, record):
    p = record["pddl_params"]
    kind = p["object_target"] + ("Sliced" if p["object_sliced"] else "")
    on = name(rng, kind, "target_obj")
    r_kind = p["parent_target"] or "CounterTop"
    prep = rng.choice(["in/rr", "into/rr"]) if r_kind in INSIDE else rng.choice(["on/rr", "onto/rr"])
    slots = dict(o=[(rng.choice(["a", "the", "a"]), "O")] + on, on=on, os=plural(name(rng, kind, "target_obj")),
                 p=words(prep), r=words(rng.choice(["the", "a", "the"])) + name(rng, r_kind, "refinement_obj"),
                 rn=name(rng, r_kind, "refinement_obj"), l=name(rng, p["toggle_target"] or "DeskLamp", "refinement_obj"),
                 m=name(rng, p["mrecep_target"] or "Bowl", "refinement_obj"))
    return words(rng.choice(TASK_TEMPLATES[record["task_type"]]), **slots)


def surface(rng, labelled):
    """Text of labelled words as an annotator types it: sometimes capitalised, sometimes a final
    period, commas kept only when typed ('open the fridge ,' becomes 'open the fridge,'). Returns
    (text, labels) with one label per whitespace token."""
    tokens, labels = [], []
    keep_commas = rng.random() < 0.6
    for w, label in labelled:
        if w == ",":
            if keep_commas and tokens and not tokens[-1].endswith(","):
                tokens[-1] += ","
            continue
        tokens.append(w)
        labels.append(label)
    if rng.random() < 0.65:
        tokens[0] = tokens[0][0].upper() + tokens[0][1:]
    if rng.random() < 0.55:
        tokens[-1] += "."
    return " ".join(tokens), labels


SENTENCES = {"goto": goto_sentence, "pickup": pickup_sentence, "put": put_sentence, "slice": slice_sentence,
             "toggle": toggle_sentence, "HeatObject": change_sentence, "CoolObject": change_sentence,
             "CleanObject": change_sentence}


def annotate(rng, record, notes):
    """One turk annotation: {task_desc, high_descs, votes} as ALFRED stores it, plus the slot labels
    (task_slots, high_slots: one label per whitespace token) and intents (high_intents)."""
    text, slots = surface(rng, task_sentence(rng, record))
    ann = {"task_desc": text, "task_slots": slots, "high_descs": [], "high_slots": [], "high_intents": [], "votes": [1, 1, 1]}
    changed = None
    for note in notes:
        if note["kind"] == "end":
            continue
        if note["kind"] == "put":
            labelled = put_sentence(rng, note, rng.choice(ATTRIBUTES[changed]) if changed else None)
        else:
            labelled = SENTENCES[note["kind"]](rng, note)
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


def export_slots(records, out, split=None, dev_share=0.05, test_share=0.05, with_task_desc=False):
    """Write the JointBERT layout under `out`: one split named `split`, or train/dev/test divided by
    episode (a stable hash of its task_id). Returns {split: sentence count}."""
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
        d = out / name
        d.mkdir(parents=True, exist_ok=True)
        (d / "seq.in").write_text("".join(" ".join(w) + "\n" for w, _, _ in rows))
        (d / "seq.out").write_text("".join(" ".join(s) + "\n" for _, s, _ in rows))
        (d / "label").write_text("".join(i + "\n" for _, _, i in rows))
    (out / "slot_label.txt").write_text("\n".join(["PAD", "UNK"] + SLOT_LABELS) + "\n")
    (out / "intent_label.txt").write_text("UNK\nnavigation\nn_navigation\n")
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


def main(argv=None):
    parser = argparse.ArgumentParser(description="Generated vs ALFRED instructions: vocabulary, top-word coverage, lengths, task types.")
    sub = parser.add_subparsers(dest="command", required=True)
    s = sub.add_parser("stats", help="compare generated sentences with ALFRED's")
    s.add_argument("--alfred", required=True, help="ALFRED traj_data .jsonl.gz (e.g. train)")
    s.add_argument("--generated", required=True, help="generated .jsonl.gz")
    s.add_argument("--top", type=int, default=500)
    args = parser.parse_args(argv)
    real, _ = alfred.load_episodes(args.alfred, quiet=True)
    gen, _ = alfred.load_episodes(args.generated, quiet=True)
    as_records = lambda eps: [{"task_type": e.task_type, "turk_annotations": {"anns": e.annotations}} for e in eps]
    print("\n".join(compare(as_records(real), as_records(gen), args.top)))


if __name__ == "__main__":
    sys.exit(main())
