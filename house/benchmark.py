"""The episodes the agent is evaluated on, and what the results say about them: ALFRED trajectories
(--episodes), the generated benchmark of a split (house/config.py AGENT_SPLITS), a room with no task (one
instruction), and the behaviours a perfect parse would give (--parse expert, from the expert's plan)."""
import random
from pathlib import Path
from dataclasses import dataclass, field

from house import alfred, config, scene as sc, sim, tasks
from house.cli import UsageError
from house.materials import DEFAULT_LOOK


def alfred_benchmark(path: Path, rooms: str | None, seed: int | None):
    """(episodes, data, about) of ALFRED trajectories at `path`, kept when their room is in the split
    `rooms` (None or 'all': every room); unreadable records are reported on stderr. `data` names the input,
    `about` is what the results record of it: with "skipped_records" (one line per record left out) and
    "incomplete_input" (the parts of the file that could not be read at all, e.g. after the cut of a
    truncated .gz; empty when the whole file was read), so that a figure on part of the input says so."""
    got = alfred.read_episodes(path)
    episodes = got.items
    if rooms and rooms != "all":
        keep = set(config.rooms(rooms))
        episodes = [e for e in episodes if e.scene["scene_num"] in keep]
    data = str(path) + (f" (rooms {rooms})" if rooms else "")
    about = {"split": rooms or "all", "episodes_file": str(path), "seed": seed or 0,
             "data_description": f"ALFRED trajectories of {path.name}, human instructions, "
                                 f"built-in house, rooms {rooms or 'all'}",
             "records_read": got.read, "skipped_records": got.skipped, "incomplete_input": got.errors}
    return episodes, data, about


def generated_benchmark(n: int, split: str, seed: int | None, look: str = DEFAULT_LOOK):
    """(episodes, data, about) of the generated benchmark: n episodes (a multiple of 7, one per task type
    each round) in the split's rooms, at the split's seed unless another is given, generated in `look`."""
    seed = config.AGENT_SPLITS[split][1] if seed is None else seed
    if n % 7:
        raise UsageError(f"--n {n}: a multiple of 7 (one episode per task type), e.g. 7 or 14")
    episodes = default_episodes(n // 7, split, seed, look)
    data = f"generated benchmark (split {split}, seed {seed}, {look} look, first annotation of each trajectory)"
    about = {"split": split, "seed": seed,
             "data_description": f"generated instructions, built-in house, split {split}, seed {seed}"}
    return episodes, data, about


@dataclass(frozen=True)
class OracleBehaviour:
    """A behaviour written from the expert's high-level plan (--parse expert): what a perfect parse of
    each sentence gives. Same fields as planner.Behaviour (a dataclass too, so the agent changes either
    with dataclasses.replace)."""
    subgoal: str
    branch: str
    objects: tuple
    actions: tuple = ()
    toggle: str = ""
    words: dict = field(default_factory=dict)
    sentence: str = ""
    note: str = ""
    close: tuple = ()


def expert_behaviours(episode, types, sentences=()):
    """The behaviours of an episode's high_pddl, its lower-case arguments mapped to the room's types."""
    by_lower = {t.lower(): t for t in types}
    by_lower.update({t.lower() + "sliced": t + "Sliced" for t in types})
    out = []
    for i, h in enumerate(episode.plan["high_pddl"]):
        d = h["discrete_action"]
        name, args = d["action"], [by_lower.get(a, a) for a in d.get("args", [])]
        if name == "NoOp":
            continue
        if name in ("HeatObject", "CoolObject", "CleanObject"):
            args = args[:1] + [{"HeatObject": "Microwave", "CoolObject": "Fridge", "CleanObject": "SinkBasin"}[name]]
        if name == "SliceObject":
            args = args[:1] + ["Knife"]
        objects = tuple((a, "ButterKnife") if a == "Knife" else (a,) for a in args)
        sentence = sentences[i] if i < len(sentences) else ""
        out.append(OracleBehaviour(name, "expert", objects, sentence=sentence))
    return out


def default_episodes(n_per_type=8, split="test", seed=None, look=DEFAULT_LOOK):
    """A generated benchmark of the agent (house/config.py AGENT_SPLITS): n_per_type episodes per task
    type in the split's rooms, at the split's seed unless another is given, generated in `look`."""
    rooms, split_seed = config.AGENT_SPLITS[split]
    seed = split_seed if seed is None else seed
    records = tasks.generate(7 * n_per_type, rooms, seed, tasks.GeneratorConfig(look=look))
    return [alfred.episode_from_record(r, f"generated:{rooms}:{seed}:{i}") for i, r in enumerate(records)]


def taskless_episode(number, seed=0):
    """An episode in room `number` with the generator's random object placement, a random start and no
    task: a room to act in (one instruction, tests)."""
    rng = random.Random(seed)
    poses, _ = tasks.placed_objects(rng, number, tasks.GeneratorConfig())
    cells = sorted(sim.House(f"FloorPlan{number}", 32, 32).reachable_cells)
    cell = cells[rng.randrange(len(cells))]
    record = {"task_id": "one_instruction", "task_type": "pick_and_place_simple",
              "pddl_params": {"object_target": "", "parent_target": "", "toggle_target": "", "mrecep_target": "",
                              "object_sliced": False},
              "scene": {"scene_num": number, "floor_plan": f"FloorPlan{number}", "object_poses": poses,
                        "object_toggles": [], "dirty_and_empty": False,
                        "init_action": {"action": "TeleportFull", "horizon": 30, "rotateOnTeleport": True,
                                        "rotation": rng.choice([0, 90, 180, 270]), "x": cell[0] * sc.GRID,
                                        "y": sc.AGENT_Y, "z": cell[1] * sc.GRID}},
              "plan": {"high_pddl": [], "low_actions": []}, "turk_annotations": {"anns": []}}
    return alfred.episode_from_record(record, "one instruction")


def episode_pairs(episodes):
    """Every (trajectory, annotation) pair, as ALFRED's leaderboard counts them."""
    return [(e, i) for e in episodes for i in range(max(1, len(e.annotations)))]


def shard_of(pairs, shard):
    """Pairs i with i % n == k of shard 'k/n'."""
    k, n = (int(x) for x in shard.split("/"))
    if not 0 <= k < n:
        raise ValueError(f"--shard {shard}: expected i/n with 0 <= i < n")
    return [p for i, p in enumerate(pairs) if i % n == k]
