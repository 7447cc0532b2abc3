"""tasks.py, instructions.py and planner.py: A* against breadth-first search on small grids, every task type generates
and its expert replays to success through episode.EpisodeEnv, records restore to the state they were
generated in, labelled sentences align word for word, the same seed gives the same bytes, slot labels
of hand-checked sentences, and the JointBERT export."""
import random
from collections import deque

import pytest

import planner
from house import alfred, episode, instructions, tasks


# ---------------------------------------------------------------------------------------------
# A* against brute force
def bfs_length(cells, start, goals):
    """Reference: breadth-first search over (cell, heading) states, written out independently."""
    seen, queue = {start}, deque([(start, 0)])
    while queue:
        ((i, k), h), d = queue.popleft()
        if ((i, k), h) in goals:
            return d
        step = {0: (0, 1), 90: (1, 0), 180: (0, -1), 270: (-1, 0)}[h]
        nexts = [((i, k), (h + 90) % 360), ((i, k), (h - 90) % 360)]
        if (i + step[0], k + step[1]) in cells:
            nexts.append(((i + step[0], k + step[1]), h))
        for n in nexts:
            if n not in seen:
                seen.add(n)
                queue.append((n, d + 1))
    return None


def walk(cells, start, actions):
    (i, k), h = start
    for a in actions:
        if a == "MoveAhead":
            di, dk = planner.HEADING_STEP[h]
            assert (i + di, k + dk) in cells, "A* walked off the grid"
            i, k = i + di, k + dk
        else:
            h = (h + (90 if a == "RotateRight" else -90)) % 360
    return (i, k), h


@pytest.mark.parametrize("seed", range(30))
def test_astar_matches_bfs_on_random_grids(seed):
    rng = random.Random(seed)
    cells = {(i, k) for i in range(6) for k in range(5) if rng.random() < 0.7}
    cells = sorted(cells)
    start = (rng.choice(cells), rng.choice([0, 90, 180, 270]))
    goals = {(rng.choice(cells), rng.choice([0, 90, 180, 270])) for _ in range(rng.randint(1, 3))}
    actions = planner.astar(set(cells), start, goals)
    expected = bfs_length(set(cells), start, goals)
    if expected is None:
        assert actions is None
    else:
        assert len(actions) == expected
        assert walk(set(cells), start, actions) in goals
        assert planner.path_costs(set(cells), start)[walk(set(cells), start, actions)] == expected


def test_astar_small_cases():
    line = {(0, 0), (1, 0), (2, 0)}
    assert planner.astar(line, ((0, 0), 90), {((2, 0), 90)}) == ["MoveAhead", "MoveAhead"]
    assert planner.astar(line, ((0, 0), 0), {((0, 0), 180)}) in (["RotateLeft"] * 2, ["RotateRight"] * 2)
    assert planner.astar(line, ((0, 0), 90), {((5, 5), 0)}) is None
    assert planner.horizon_actions(30, 60) == ["LookDown", "LookDown"]
    assert planner.horizon_actions(30, 0) == ["LookUp", "LookUp"]


# ---------------------------------------------------------------------------------------------
# Episodes
@pytest.fixture(scope="module")
def generated():
    """One episode of each task type (the first seed that works), generated once."""
    out, cfg = {}, tasks.GeneratorConfig(annotations=2)
    for task_type in alfred.TASK_TYPES:
        rng = random.Random(task_type)
        rooms = [n for n in tasks.split_scenes("train") if tasks.possible(task_type, n)]
        for _ in range(30):
            record = tasks.generate_episode(rng, rng.choice(rooms), task_type, cfg)
            if record is not None:
                out[task_type] = record
                break
    return out


@pytest.mark.slow
@pytest.mark.parametrize("task_type", alfred.TASK_TYPES)
def test_each_task_type_generates_and_replays(generated, task_type):
    record = generated[task_type]
    ep = alfred.episode_from_record(record, "test")
    env = episode.EpisodeEnv(ep)
    for a in ep.plan["low_actions"]:
        env.step(dict(a["api_action"]))
    assert not env.failed
    result = env.record()
    assert result["success"] and result["gc_satisfied"] == result["gc_total"]
    high = record["plan"]["high_pddl"]
    assert high[-1]["discrete_action"]["action"] == "NoOp"
    assert [h["high_idx"] for h in high] == list(range(len(high)))
    assert {a["high_idx"] for a in record["plan"]["low_actions"]} <= set(range(len(high) - 1))
    for ann in record["turk_annotations"]["anns"]:
        assert len(ann["high_descs"]) == len(high) - 1


def test_records_have_alfreds_fields(generated):
    record = generated["pick_heat_then_place_in_recep"]
    assert set(record) >= {"task_id", "task_type", "pddl_params", "scene", "plan", "turk_annotations"}
    assert set(record["scene"]) == {"floor_plan", "scene_num", "init_action", "object_poses",
                                    "object_toggles", "dirty_and_empty", "random_seed"}
    names = [h["discrete_action"]["action"] for h in record["plan"]["high_pddl"]]
    assert "HeatObject" in names and "PickupObject" in names
    low = record["plan"]["low_actions"][0]
    assert set(low) == {"api_action", "discrete_action", "high_idx"}


def test_restore_rebuilds_the_generated_state():
    rng = random.Random(7)
    poses, objects = tasks.placed_objects(rng, 1, tasks.GeneratorConfig())
    again = alfred.restore_objects(tasks._episode(1, poses), tasks._scene(1)[0])
    assert tasks._state_key(again) == tasks._state_key(objects)
    counts = {}
    for p in poses:
        counts[alfred.pose_type(p["objectName"])] = counts.get(alfred.pose_type(p["objectName"]), 0) + 1
    assert max(counts.values()) <= 3


def test_splits():
    unseen, train = tasks.split_scenes("unseen"), tasks.split_scenes("train")
    assert set(unseen) == alfred.UNSEEN_SCENES and len(train) == 108 and not set(unseen) & set(train)


def test_same_seed_same_bytes(tmp_path):
    a, b = tmp_path / "a.jsonl.gz", tmp_path / "b.jsonl.gz"
    tasks.write_jsonl_gz(tasks.generate(2, "unseen", 3), a)
    tasks.write_jsonl_gz(tasks.generate(2, "unseen", 3), b)
    assert a.read_bytes() == b.read_bytes()


# ---------------------------------------------------------------------------------------------
# Language
def test_labelled_sentences_align(generated):
    records = list(generated.values())
    for words, slots, intent in instructions.labelled_sentences(records, with_task_desc=True):
        assert len(words) == len(slots) and all(words)
        assert set(slots) <= set(instructions.SLOT_LABELS)
        assert intent in ("navigation", "n_navigation")


def labels(template, **slots):
    return [label for _, label in instructions.words(template, **slots)]


def test_hand_checked_slot_labels():
    # MoViLan: "Turn left and go to the lamp" -> action_navi action_desc O action_navi O O target_obj
    assert labels("turn/v left/d and go/v to the {d}", d=[("lamp", "target_obj")]) == \
        ["action_navi", "action_desc", "O", "action_navi", "O", "O", "target_obj"]
    # "pick up the tomato from the island" as MoViLan labels it
    rng = random.Random(0)
    phrase = instructions.words("pick/n up/d the {o} from/rr the {r}", o=instructions.name(rng, "Tomato", "target_obj"),
                         r=[("island", "refinement_obj")])
    assert [l for _, l in phrase] == ["action_n_navi", "action_desc", "O", "target_obj", "refinement_rel", "O",
                                      "refinement_obj"]
    # a path: turn left, five steps, turn right -> a turn, a walk to the counter, then a turn to face it
    note = {"actions": ["RotateLeft"] + ["MoveAhead"] * 5 + ["RotateRight"], "target": "CounterTop", "outer": "",
            "start": ((0, 0), 0, 30), "end": ((-5, 0), 0, 30), "centre": __import__("numpy").array([-1.5, 0.9, 0.5])}
    full = 0
    for seed in range(20):
        out = instructions.goto_sentence(random.Random(seed), note)
        words = [w for w, _ in out]
        full += "left" in words and "right" in words           # the rest omit the last turn, as people do
        for j, (w, l) in enumerate(out):  # a turn's side is action_desc ("turn to your left" too); "on your left"
            if w in ("left", "right", "around"):  # after the place walked to is agent_dir
                after_place = any(lab == "target_obj" for _, lab in out[:j]) and "action_navi" not in [x for _, x in out[j - 3:j]]
                assert l == ("agent_dir" if after_place and [x for x, _ in out[j - 2:j]] in (["on", "your"], ["on", "the"], ["to", "your"])
                             else "action_desc")
        assert {"target_obj", "action_navi"} <= {l for _, l in out}
    assert full >= 14
    assert instructions.path_segments(["RotateRight", "RotateRight", "MoveAhead", "MoveAhead"]) == [("turn", "around"), ("walk", 2)]
    # a manipulation sentence
    text, slots = instructions.surface(random.Random(1), instructions.put_sentence(random.Random(1), {"object": "Mug", "to": "Fridge",
                                                                                          "opened": False}))
    assert len(text.split()) == len(slots)
    assert slots[0] == "action_n_navi" and "refinement_obj" in slots and "target_obj" in slots


def test_export_layout(generated, tmp_path):
    counts = instructions.export_slots(list(generated.values()), tmp_path, split="train")
    lines = [(tmp_path / "train" / f).read_text().splitlines() for f in ("seq.in", "seq.out", "label")]
    assert len(lines[0]) == len(lines[1]) == len(lines[2]) == counts["train"] > 0
    assert all(len(a.split()) == len(b.split()) for a, b in zip(lines[0], lines[1]))
    assert (tmp_path / "slot_label.txt").read_text().split()[:3] == ["PAD", "UNK", "O"]
    few = instructions.export_slots(list(generated.values()), tmp_path / "few", split="train", limit=5)
    kept = (tmp_path / "few" / "train" / "seq.in").read_text().splitlines()
    n = counts["train"]   # evenly spread over the episodes, not the first 5
    assert few["train"] == 5 and kept == [lines[0][i * n // 5] for i in range(5)]


def test_stats_lines(generated):
    lines = instructions.compare(list(generated.values()), list(generated.values()), top=20)
    assert any("top-20" in line and "100.0%" in line for line in lines)


def test_the_generator_checks_its_plans_in_the_look_it_is_given(monkeypatch):
    """Shapes change what the expert sees, so a split's episodes are generated in the run's look."""
    from house import benchmark, sim
    from house.materials import DEFAULT_LOOK
    looks, real = [], sim.alfred_house
    monkeypatch.setattr(sim, "alfred_house", lambda *a, **k: looks.append(k.get("look")) or real(*a, **k))
    assert tasks.GeneratorConfig().look == DEFAULT_LOOK == "varied"
    tasks.generate(1, "dev", 0, tasks.GeneratorConfig(size=32, look="plain"))
    assert looks and set(looks) == {"plain"}
    looks.clear()
    benchmark.default_episodes(1, "dev", 0, look="varied")
    assert looks and set(looks) == {"varied"}
