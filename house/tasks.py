"""The embedded benchmark: ALFRED-style episodes generated in the built-in house, with expert plans
and human-like, word-labelled instructions.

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

    python -m house.tasks generate --n 100 --split train --seed 0 --out gen_train.jsonl.gz
The instructions (step 4), their JointBERT export and realism figures are in instructions.py.
"""
import argparse
import collections
import gzip
import io
import json
import random
import sys
import zlib
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from house import alfred, config, episode, instructions, scene, sim
from house.cli import (UsageError, add_debug_flag, atomic_write, check_output_path, cli_errors, interrupt_exit_code,
                       natural_int, positive_int)
from house.expert import Expert, run_expert
from house.materials import DEFAULT_LOOK, LOOKS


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
    look: str = DEFAULT_LOOK       # the house's look: shapes change what the expert sees, so its plans
                                   # and the sampled instructions differ between looks at one seed


# ---------------------------------------------------------------------------------------------
# Scenes and splits
def split_scenes(split):
    """The FloorPlan numbers of a room split (house/config.py: unseen, train, dev, training)."""
    return config.rooms(split)


@lru_cache(maxsize=None)
def _scene(number):
    """The room's base objects and what placement needs, read once per scene."""
    name = f"FloorPlan{number}"
    base = scene.scene_objects(name)
    static = [o for o in base if not o.get("pickupable")]
    surfaces = {}
    for r in static:
        if r.get("receptacle") and r["objectType"] in alfred.RECEPTACLE_OBJECTS:
            boxes = scene.slab_columns(r, static) if r["objectType"] in scene.SLAB_TYPES else [scene.aabb(r)]
            surfaces[r["objectId"]] = [b for b in boxes if (b[1] - b[0])[[0, 2]].min() > 0.05]
    templates = {}
    for o in base:
        if o.get("pickupable"):
            templates.setdefault(o["objectType"], o)
    return base, static, surfaces, templates


# ---------------------------------------------------------------------------------------------
# 1. Re-placing the pickupable objects (ALFRED's scene.object_poses)
def _spot(rng, template, surface, container):
    """A random box centre for `template` on (or, for a container, inside) a surface box."""
    lo, hi = surface
    t_lo, t_hi = scene.aabb(template)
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
            and kind in alfred.RECEPTACLE_OBJECTS[by_id[rid]["objectType"]] and scene.fits(templates[kind], by_id[rid])]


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
        t_lo, t_hi = scene.aabb(template)
        half, offset = (t_hi - t_lo) / 2, scene.vec(template["position"]) - (t_lo + t_hi) / 2
        for _ in range(count):
            for _ in range(6):
                rid = rng.choice(options)
                container = by_id[rid]["objectType"] in scene.CONTAINER_TYPES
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
            appliance = scene.nearest_of_type(objects, "SinkBasin", faucet)
            task.faucet_id = faucet["objectId"]
        task.appliance_id = appliance["objectId"]
    if task_type == "pick_two_obj_and_place" and not sliced:
        task.second_id = rng.choice([o for o in chosen if o["objectType"] == obj["objectType"] and o is not obj])["objectId"]
    carried = obj
    if task_type == "pick_and_place_with_movable_recep":
        movables = [m for m in pickup if m["objectType"] in alfred.MOVABLE_RECEPTACLES and m is not obj
                    and alfred.accepts(m, obj, sliced) and not (m.get("receptacleObjectIds"))]
        if not movables:
            return None
        carried = rng.choice(movables)
        task.mrecep_id = carried["objectId"]
    here = {_parent_type(obj, by_id), _parent_type(carried, by_id)} | ({_parent_type(by_id[task.second_id], by_id)} if task.second_id else set())
    parents = [r for r in fixed if r["objectType"] not in here and alfred.accepts(r, carried, sliced and carried is obj)
               and not (task_type == "pick_two_obj_and_place" and not alfred.accepts(r, obj))]
    if not parents:
        return None
    kinds = sorted({r["objectType"] for r in parents})
    kind = rng.choice(kinds)
    task.parent_id = rng.choice([r for r in parents if r["objectType"] == kind])["objectId"]
    return task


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
    house = sim.alfred_house(f"FloorPlan{number}", objects=objects, size=cfg.size, look=cfg.look)
    cells = sorted(house.reachable_cells)
    cell = cells[rng.randrange(len(cells))]
    init = {"action": "TeleportFull", "horizon": cfg.start_horizon, "rotateOnTeleport": True,
            "rotation": rng.choice([0, 90, 180, 270]), "x": cell[0] * scene.GRID, "y": scene.AGENT_Y, "z": cell[1] * scene.GRID}
    house.apply(episode.alfred_action(init))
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
    satisfied, total = episode.goal_conditions(final, objects, ex.state)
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


def generate(n, split, seed, cfg=None, log=None, into=None):
    """n records for a split, deterministic in (n, split, seed): episode i draws from its own
    random stream, its task type cycles through the 7 types and its room is drawn among the
    split's rooms that can hold that type (retries stay in that room for 3 samples,
    then draw rooms again). Episodes are generated room by room (the house caches rooms) and
    returned in index order; an episode that fails max_tries times is left out.
    `into` ({index: record}, filled as episodes finish) keeps what is done when the run is
    interrupted; the indices it already holds are not generated again (resuming)."""
    cfg = cfg or GeneratorConfig()
    records = {} if into is None else into
    scenes = split_scenes(split)
    jobs = []
    for i in range(n):
        rng = random.Random(f"{seed}:{split}:{i}")
        task_type = alfred.TASK_TYPES[i % len(alfred.TASK_TYPES)]
        options = [s for s in scenes if possible(task_type, s)]
        jobs.append((rng.choice(options), i, rng, task_type, options))
    for done, (room, i, rng, task_type, options) in enumerate(sorted(jobs, key=lambda j: j[:2])):
        if i in records:
            continue
        for attempt in range(cfg.max_tries):
            number = room if attempt < 3 else rng.choice(options)
            record = generate_episode(rng, number, task_type, cfg, index=i, seed=seed)
            if record is not None:
                records[i] = record
                break
        if log is not None and (done + 1) % 50 == 0:
            print(f"  {done + 1}/{n} episodes", file=log, flush=True)
    return [records[i] for i in sorted(records) if i < n]


@lru_cache(maxsize=None)
def possible(task_type, number):
    """Whether a room has the fixtures a task type needs (microwave, fridge, sink, lamp), by the
    object types alfworld lists for it (FloorPlanN-objects.json; cheaper than loading the room)."""
    path = scene.package_dir("alfworld") / "gen" / "layouts" / f"FloorPlan{number}-objects.json"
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
    atomic_write(path, buffer.getvalue())


def read_generated(path):
    """The records of a generated .jsonl[.gz], read with alfred.read_records: a malformed line is
    reported with its file and line and left out; an unreadable file raises UsageError."""
    got = alfred.read_records(path)
    records = []
    for source, text, _ in got.items:
        try:
            records.append(json.loads(text))
        except json.JSONDecodeError as err:
            got.skip(source, f"json: malformed JSON ({err.msg} at character {err.pos})")
    for line in got.skipped + got.errors:
        print(line, file=sys.stderr)
    if not records:
        raise UsageError(f"{path}: no readable records (read {got.read}, skipped {len(got.skipped)})")
    return records, got


def partial_path(out):
    """Where an interrupted `generate --out OUT` puts its finished episodes: gen.jsonl.gz ->
    gen.partial.jsonl.gz (never OUT itself, which would look complete)."""
    out = Path(out)
    stem = out.name.removesuffix(".gz").removesuffix(".jsonl")
    return out.with_name(f"{stem}.partial{out.name[len(stem):]}")


def resumed_records(path, split, seed):
    """{index: record} of a partial run's records, checked to come from this split and seed."""
    rooms = set(split_scenes(split))
    done = {}
    for record in read_generated(path)[0]:
        head, _, index = str(record.get("task_id", "")).rpartition("_")
        if head != f"trial_G{seed:08d}" or not index.isdigit():
            raise UsageError(f"--resume {path}: {record.get('task_id')!r} is not an episode of seed {seed}")
        if record.get("scene", {}).get("scene_num") not in rooms:
            raise UsageError(f"--resume {path}: {record.get('task_id')} lies outside the {split} rooms")
        done[int(index)] = record
    return done


@cli_errors
def main(argv=None):
    parser = argparse.ArgumentParser(description="The embedded benchmark: generate ALFRED-style episodes, export their labelled sentences.")
    sub = parser.add_subparsers(dest="command", required=True)
    gen = sub.add_parser("generate", help="generate ALFRED-style episodes in the built-in house")
    gen.add_argument("--n", type=positive_int, required=True, help="number of episodes")
    gen.add_argument("--split", choices=("train", "training", "dev", "unseen"), required=True,
                     help="unseen: ALFRED's 12 unseen rooms; train: the other 108; dev: 8 of those held out of training; "
                          "training: train minus dev (what training data comes from)")
    gen.add_argument("--seed", type=int, default=0)
    gen.add_argument("--look", choices=LOOKS, default=DEFAULT_LOOK,
                     help="the house's look the expert's plans are checked in (default: %(default)s)")
    gen.add_argument("--out", required=True, help="output .jsonl.gz (after Ctrl-C / SIGTERM: the finished "
                     "episodes go to OUT with .partial before .jsonl.gz)")
    gen.add_argument("--resume", help="a .partial.jsonl.gz of an interrupted run: its episodes are kept, "
                     "only the others are generated")
    export = sub.add_parser("export-slots", help="write generated instructions in the JointBERT layout")
    export.add_argument("path", help="generated .jsonl.gz")
    export.add_argument("--out", required=True, help="directory for {train,dev,test}/seq.in, seq.out, label")
    export.add_argument("--split", help="write everything to this one split (default: train/dev/test by episode)")
    export.add_argument("--with-task-desc", action="store_true", help="also export the task_desc sentences")
    export.add_argument("--limit", type=natural_int, default=0,
                        help="keep this many sentences per split, evenly spread over the episodes (default: all)")
    for p in (parser, gen, export):
        add_debug_flag(p)
    args = parser.parse_args(argv)
    if args.command == "generate":
        check_output_path(args.out)
        done = resumed_records(args.resume, args.split, args.seed) if args.resume else {}
        try:
            records = generate(args.n, args.split, args.seed, GeneratorConfig(look=args.look), log=sys.stderr,
                               into=done)
        except KeyboardInterrupt as err:
            if not done:
                print("interrupted before the first episode was finished: nothing written", file=sys.stderr)
                return interrupt_exit_code(err)
            partial = partial_path(args.out)
            write_jsonl_gz([done[i] for i in sorted(done)], partial)
            print(f"interrupted: {len(done)} of {args.n} episodes written to {partial}; continue with "
                  f"the same command and --resume {partial}", file=sys.stderr)
            return interrupt_exit_code(err)
        write_jsonl_gz(records, args.out)
        print(f"{len(records)} episodes ({args.split}, seed {args.seed}) written to {args.out}")
    elif args.command == "export-slots":
        check_output_path(args.out, folder=True)
        records, got = read_generated(args.path)
        counts = instructions.export_slots(records, args.out, args.split, with_task_desc=args.with_task_desc,
                                            limit=args.limit)
        print(f"read {got.read} records, skipped {len(got.skipped)}, exported {len(records)}: "
              + ", ".join(f"{k}: {v} sentences" for k, v in sorted(counts.items())) + f" written under {args.out}")
        return 1 if got.errors else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
