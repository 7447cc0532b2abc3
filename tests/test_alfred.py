"""alfred.py: the loader on ALFRED's layouts and bad records, THOR objectIds, scene restoration on
a real trajectory, the goal conditions of the 7 task types, and the metrics on a hand-computed log."""
import copy
import gzip
import importlib.util
import json

import pytest
from house import alfred, config, episode, scene


VALID_SEEN = config.data_root() / "alfred" / "valid_seen.jsonl.gz"


def record(task_type="pick_and_place_simple", task_id="trial_T0", **pddl):
    """A minimal well-formed traj_data record."""
    params = {"object_target": "Apple", "parent_target": "CounterTop", "toggle_target": "",
              "mrecep_target": "", "object_sliced": False}
    params.update(pddl)
    return {
        "task_id": task_id,
        "task_type": task_type,
        "pddl_params": params,
        "scene": {"scene_num": 1, "floor_plan": "FloorPlan1", "dirty_and_empty": False,
                  "object_toggles": [], "init_action": {"action": "TeleportFull", "x": 0.0, "y": 0.9,
                                                        "z": 0.0, "rotation": 0, "horizon": 30},
                  "object_poses": [{"objectName": "Apple_1", "position": {"x": 1.0, "y": 1.0, "z": 1.0},
                                    "rotation": {"x": 0.0, "y": 0.0, "z": 0.0}}]},
        "plan": {"high_pddl": [], "low_actions": [{"api_action": {"action": "MoveAhead"}}] * 7},
        "turk_annotations": {"anns": [{"task_desc": "put an apple on the counter",
                                       "high_descs": ["go", "put"], "votes": [1, 1]}]},
    }


def make_episode(task_type, **pddl):
    return alfred.episode_from_record(record(task_type, **pddl), "test")


# ---------------------------------------------------------------------------------------------
# Loading
def test_loader_reads_alfred_directory_layout(tmp_path):
    for split, task, trial, rec in [("train", "pick_x-1", "trial_T1", record(task_id="trial_T1")),
                                    ("train", "pick_x-1", "trial_T2", record(task_id="trial_T2")),
                                    ("valid_seen", "pick_y-2", "trial_T3", record(task_id="trial_T3"))]:
        folder = tmp_path / "json_2.1.0" / split / task / trial
        folder.mkdir(parents=True)
        (folder / "traj_data.json").write_text(json.dumps(rec))
    broken = record(task_id="trial_T4")
    del broken["plan"]["low_actions"]
    folder = tmp_path / "json_2.1.0" / "train" / "pick_z-3" / "trial_T4"
    folder.mkdir(parents=True)
    (folder / "traj_data.json").write_text(json.dumps(broken))

    episodes, skipped = alfred.load_episodes(tmp_path, quiet=True)
    assert sorted(e.task_id for e in episodes) == ["trial_T1", "trial_T2", "trial_T3"]
    assert {e.path for e in episodes} == {"pick_x-1/trial_T1", "pick_x-1/trial_T2", "pick_y-2/trial_T3"}
    assert episodes[0].expert_length == 7 and episodes[0].floor_plan == "FloorPlan1"
    assert len(skipped) == 1
    assert "trial_T4" in skipped[0] and "traj_data.json" in skipped[0]
    assert "plan.low_actions" in skipped[0] and "missing" in skipped[0]


def test_loader_reports_and_skips_bad_jsonl_lines(tmp_path, capsys):
    no_poses = record(task_id="trial_nokey")
    del no_poses["scene"]["object_poses"]
    lines = [json.dumps(record(task_id="trial_ok1")),
             '{"task_id": "trial_bad", "task_type": ',                       # line 2: malformed
             json.dumps(no_poses),                                           # line 3: missing key
             json.dumps(record("pick_and_juggle", task_id="trial_unknown")),  # line 4: unknown type
             "",
             json.dumps(record("look_at_obj_in_light", task_id="trial_ok2"))]
    path = tmp_path / "split.jsonl.gz"
    with gzip.open(path, "wt") as f:
        f.write("\n".join(lines) + "\n")

    episodes, skipped = alfred.load_episodes(path)
    assert [e.task_id for e in episodes] == ["trial_ok1", "trial_ok2"]
    assert episodes[1].source == f"{path}:6"
    assert len(skipped) == 3
    assert skipped[0].startswith(f"{path}:2: json: malformed JSON")
    assert skipped[1].startswith(f"{path}:3: scene.object_poses: missing")
    assert skipped[2].startswith(f"{path}:4: task_type: unknown task type 'pick_and_juggle'")
    err = capsys.readouterr().err.strip().splitlines()
    assert err == skipped  # one line per skipped record, on stderr

    plain = tmp_path / "split.jsonl"
    plain.write_text("\n".join(lines) + "\n")
    assert len(alfred.load_episodes(plain, quiet=True)[0]) == 2


def test_fixed_sample_is_reproducible_and_order_free():
    episodes = [alfred.episode_from_record(record(task_id=f"trial_{i}"), str(i)) for i in range(20)]
    a = alfred.fixed_sample(episodes, 5, seed=0)
    b = alfred.fixed_sample(list(reversed(episodes)), 5, seed=0)
    assert [e.task_id for e in a] == [e.task_id for e in b] and len(a) == 5
    assert len(alfred.fixed_sample(episodes, 50)) == 20


# ---------------------------------------------------------------------------------------------
# THOR objectIds and their resolution
def test_thor_coordinates_match_thor_formatting():
    assert alfred.thor_coordinate(2.68565273) == "+02.69"
    assert alfred.thor_coordinate(-3.30473566) == "-03.30"
    assert alfred.thor_coordinate(0.4949999749660492) == "+00.50"  # float32 0.495: half away from 0
    assert alfred.thor_coordinate(-0.125) == "-00.13"
    assert alfred.thor_coordinate(-0.0010000000474974513) == "00.00"  # negative zero loses its sign
    assert alfred.thor_coordinate(0.0) == "+00.00"
    assert alfred.thor_object_id("AlarmClock", {"x": 2.68565273, "y": 1.23284531, "z": 1.40250003}) \
        == "AlarmClock|+02.69|+01.23|+01.40"
    assert alfred.parse_object_id("Sink|-01.90|+00.97|-01.50|SinkBasin")[0] == "SinkBasin"
    assert alfred.parse_object_id("Apple|+01.00|+00.90|-01.00|AppleSliced_3")[0] == "AppleSliced"


def thing(kind, x, y, z, **flags):
    obj = {"objectId": alfred.thor_object_id(kind, {"x": x, "y": y, "z": z}), "objectType": kind,
           "position": {"x": x, "y": y, "z": z}, "pickupable": False, "receptacle": False,
           "toggleable": False, "isToggled": False, "visible": False,
           "parentReceptacles": [], "receptacleObjectIds": None}
    obj.update(flags)
    return obj


def test_resolve_object_id():
    objects = [thing("Cabinet", 1.0, 0.5, 1.0), thing("Cabinet", 1.6, 0.5, 1.0),
               thing("Microwave", 3.0, 1.2, -2.0), thing("SideTable", -0.1, 0.0, -1.7)]
    assert alfred.resolve_object_id("Cabinet|+01.00|+00.50|+01.00", objects) == "Cabinet|+01.00|+00.50|+01.00"
    assert alfred.resolve_object_id("Cabinet|+01.50|+00.48|+01.00", objects) == "Cabinet|+01.60|+00.50|+01.00"
    assert alfred.resolve_object_id("Cabinet|+09.00|+00.50|+01.00", objects) is None  # too far, 2 cabinets
    assert alfred.resolve_object_id("Microwave|+01.16|+01.19|+00.85", objects) == "Microwave|+03.00|+01.20|-02.00"
    # FloorPlan305's Dresser is a SideTable in the newer THOR: same place, pivot at another height
    assert alfred.resolve_object_id("Dresser|-00.09|+00.50|-01.72", objects) == "SideTable|-00.10|+00.00|-01.70"
    assert alfred.resolve_object_id("Toilet|+05.00|+00.00|+05.00", objects) is None
    assert alfred.resolve_object_id("garbage", objects) is None


# ---------------------------------------------------------------------------------------------
# Restoring a real valid_seen episode in its base room
@pytest.fixture(scope="module")
def rooms():
    if not VALID_SEEN.exists() or importlib.util.find_spec("procthor") is None:
        pytest.skip("DATA/alfred (house/config.py) or the procthor data package is absent")
    return {number: scene.scene_objects(f"FloorPlan{number}") for number in
            (int(name[len("FloorPlan"):]) for name in scene.scene_names())}


@pytest.fixture(scope="module")
def real_episodes():
    if not VALID_SEEN.exists():
        pytest.skip("DATA/alfred (house/config.py) is absent")
    episodes, skipped = alfred.load_episodes(VALID_SEEN, quiet=True)
    assert len(episodes) == 251 and not skipped
    return episodes


def test_restore_objects_on_a_real_episode(rooms, real_episodes):
    ep = real_episodes[0]  # look_at_obj_in_light in FloorPlan323, DeskLamps switched off
    base = rooms[ep.scene["scene_num"]]
    untouched = copy.deepcopy(base)
    objects = alfred.restore_objects(ep, base)
    assert base == untouched

    placed = [o for o in objects if o["pickupable"]]
    want = sorted(alfred.pose_type(p["objectName"]) for p in ep.scene["object_poses"])
    assert sorted(o["objectType"] for o in placed) == want
    assert len({o["objectId"] for o in objects}) == len(objects)

    ids = {o["objectId"] for o in objects}
    for object_id in alfred.plan_object_ids(ep):
        assert object_id in ids

    # a re-placed instance keeps its template's shape and the box-centre offset from its pivot
    template = next(o for o in base if o["objectType"] == "AlarmClock")
    clock = next(o for o in placed if o["objectId"] == "AlarmClock|+02.69|+01.23|+01.40")
    turned = round(clock["rotation"]["y"] - template["rotation"]["y"]) % 180 == 0
    if turned:
        for axis in "xyz":
            offset = template["axisAlignedBoundingBox"]["center"][axis] - template["position"][axis]
            moved = clock["axisAlignedBoundingBox"]["center"][axis] - clock["position"][axis]
            assert moved == pytest.approx(offset, abs=1e-6)
    # the plan picks the clock from the dresser: the restored clock is in it, both ways round
    dresser = next(o for o in objects if o["objectType"] == "Dresser")
    assert dresser["objectId"] in clock["parentReceptacles"]
    by_id = {o["objectId"]: o for o in objects}
    for o in objects:
        for parent in o.get("parentReceptacles") or []:
            if o["pickupable"]:
                assert o["objectId"] in by_id[parent]["receptacleObjectIds"]
    assert all(not o["isToggled"] for o in objects if o["objectType"] == "DeskLamp")


def test_restore_objects_resolves_every_plan_id_of_valid_seen(rooms, real_episodes):
    for ep in real_episodes[::10]:
        raw = alfred.restore_objects(ep, rooms[ep.scene["scene_num"]], plan_ids=False)
        adopted = alfred.restore_objects(ep, rooms[ep.scene["scene_num"]])
        ids = {o["objectId"] for o in adopted}
        for object_id in alfred.plan_object_ids(ep):
            if "Sliced" in object_id:
                continue  # made by SliceObject during the episode
            assert alfred.resolve_object_id(object_id, raw) is not None, (ep.source, object_id)
            assert object_id in ids, (ep.source, object_id)
        if ep.scene["dirty_and_empty"]:
            assert all(o["isDirty"] for o in adopted if o.get("dirtyable"))


def test_receptacle_lists_allow_the_expert_placements(real_episodes):
    """Every PutObject of valid_seen's experts puts an allowed type, except knives: ALFRED puts with
    forceAction=True, which THOR lets place the knife anywhere (a fridge, a microwave, a cabinet)."""
    for ep in real_episodes:
        held = None
        for action in ep.plan["low_actions"]:
            api = action["api_action"]
            if api["action"] == "PickupObject":
                held = alfred.parse_object_id(api["objectId"])[0]
            elif api["action"] == "PutObject":
                receptacle = alfred.parse_object_id(api["receptacleObjectId"])[0]
                assert held in alfred.RECEPTACLE_OBJECTS[receptacle] or held.endswith("Knife"), \
                    (ep.source, held, receptacle)


# ---------------------------------------------------------------------------------------------
# Goal conditions on hand-built final states
def put(obj, receptacle):
    receptacle["receptacleObjectIds"] = (receptacle["receptacleObjectIds"] or []) + [obj["objectId"]]
    obj["parentReceptacles"] = obj["parentReceptacles"] + [receptacle["objectId"]]


def kitchen():
    """A counter, a fridge, an apple, a second apple, a bowl."""
    return (thing("CounterTop", 0.0, 0.9, 0.0, receptacle=True, receptacleObjectIds=[]),
            thing("Fridge", 2.0, 0.0, 0.0, receptacle=True, receptacleObjectIds=[]),
            thing("Apple", 0.1, 1.0, 0.1, pickupable=True),
            thing("Apple", 0.3, 1.0, 0.1, pickupable=True),
            thing("Bowl", 0.5, 0.95, 0.2, pickupable=True, receptacle=True, receptacleObjectIds=[]))


def test_pick_and_place_simple():
    ep = make_episode("pick_and_place_simple")
    counter, fridge, apple, _, _ = objects = kitchen()
    assert episode.goal_conditions(ep, objects, episode.TaskState()) == (0, 1)
    put(apple, counter)
    assert episode.goal_conditions(ep, objects, episode.TaskState()) == (1, 1)
    assert episode.task_success(*episode.goal_conditions(ep, objects, episode.TaskState()))


def test_pick_and_place_simple_sliced():
    ep = make_episode("pick_and_place_simple", object_sliced=True)
    counter, fridge, apple, _, _ = objects = list(kitchen())
    put(apple, counter)  # a whole apple is no AppleSliced
    assert episode.goal_conditions(ep, objects, episode.TaskState()) == (0, 2)
    piece = thing("AppleSliced", 0.1, 1.0, 0.1, pickupable=True)
    piece["objectId"] = apple["objectId"] + "|AppleSliced_1"
    objects.append(piece)
    assert episode.goal_conditions(ep, objects, episode.TaskState()) == (1, 2)  # sliced, not placed
    put(piece, fridge)
    assert episode.goal_conditions(ep, objects, episode.TaskState()) == (1, 2)  # wrong receptacle
    put(piece, counter)
    assert episode.goal_conditions(ep, objects, episode.TaskState()) == (2, 2)


def test_pick_two_obj_and_place():
    ep = make_episode("pick_two_obj_and_place", parent_target="Fridge")
    counter, fridge, apple1, apple2, _ = objects = kitchen()
    put(apple1, fridge)
    put(apple2, counter)
    assert episode.goal_conditions(ep, objects, episode.TaskState()) == (1, 2)
    put(apple2, fridge)
    assert episode.goal_conditions(ep, objects, episode.TaskState()) == (2, 2)


def test_look_at_obj_in_light():
    ep = make_episode("look_at_obj_in_light", object_target="Apple", parent_target="", toggle_target="DeskLamp")
    _, _, apple, _, _ = objects = list(kitchen())
    lamp = thing("DeskLamp", 1.0, 0.9, 1.0, toggleable=True, isToggled=True, visible=True)
    objects.append(lamp)
    assert episode.goal_conditions(ep, objects, episode.TaskState(held=apple["objectId"])) == (2, 2)
    assert episode.goal_conditions(ep, objects, episode.TaskState()) == (1, 2)        # nothing held
    lamp["visible"] = False                                                          # out of view/range
    assert episode.goal_conditions(ep, objects, episode.TaskState(held=apple["objectId"])) == (1, 2)
    lamp["visible"], lamp["isToggled"] = True, False                                 # switched off
    assert episode.goal_conditions(ep, objects, episode.TaskState(held=apple["objectId"])) == (1, 2)


@pytest.mark.parametrize("task_type,changed", [("pick_clean_then_place_in_recep", "cleaned"),
                                               ("pick_heat_then_place_in_recep", "heated"),
                                               ("pick_cool_then_place_in_recep", "cooled")])
def test_changed_then_placed(task_type, changed):
    ep = make_episode(task_type)
    counter, _, apple1, apple2, _ = objects = kitchen()
    put(apple1, counter)
    assert episode.goal_conditions(ep, objects, episode.TaskState()) == (1, 3)       # placed, unchanged
    state = episode.TaskState(**{changed: {apple2["objectId"]}})
    assert episode.goal_conditions(ep, objects, state) == (2, 3)                    # the other one changed
    state = episode.TaskState(**{changed: {apple1["objectId"]}})
    assert episode.goal_conditions(ep, objects, state) == (3, 3)
    sliced = make_episode(task_type, object_sliced=True)
    assert episode.goal_conditions(sliced, objects, state) == (0, 4)


def test_pick_and_place_with_movable_recep():
    ep = make_episode("pick_and_place_with_movable_recep", parent_target="Fridge", mrecep_target="Bowl")
    counter, fridge, apple, _, bowl = objects = kitchen()
    put(apple, bowl)
    put(bowl, counter)
    assert episode.goal_conditions(ep, objects, episode.TaskState()) == (1, 3)  # apple in bowl, bowl elsewhere
    counter["receptacleObjectIds"], bowl["parentReceptacles"] = [], []
    put(bowl, fridge)
    assert episode.goal_conditions(ep, objects, episode.TaskState()) == (3, 3)


def test_record_state_change_follows_thor_env():
    sink = thing("SinkBasin", 0.0, 0.8, 0.0, receptacle=True, receptacleObjectIds=["Mug|+00.00|+00.85|+00.00"])
    far_sink = thing("SinkBasin", 5.0, 0.8, 0.0, receptacle=True, receptacleObjectIds=["Cup|+05.00|+00.85|+00.00"])
    faucet = thing("Faucet", 0.0, 1.0, -0.3, toggleable=True)
    microwave = thing("Microwave", 2.0, 1.0, 0.0, receptacle=True, receptacleObjectIds=["Egg|+02.00|+01.00|+00.00"])
    fridge = thing("Fridge", 3.0, 0.0, 0.0, receptacle=True, receptacleObjectIds=["Apple|+03.00|+01.00|+00.00"])
    objects = [sink, far_sink, faucet, microwave, fridge]
    state = episode.TaskState()
    episode.record_state_change(state, {"action": "ToggleObjectOn", "objectId": faucet["objectId"]}, objects)
    episode.record_state_change(state, {"action": "ToggleObjectOn", "objectId": microwave["objectId"]}, objects)
    episode.record_state_change(state, {"action": "OpenObject", "objectId": fridge["objectId"]}, objects)
    assert state.cooled == set()
    episode.record_state_change(state, {"action": "CloseObject", "objectId": fridge["objectId"]}, objects)
    assert state.cleaned == {"Mug|+00.00|+00.85|+00.00"}
    assert state.heated == {"Egg|+02.00|+01.00|+00.00"}
    assert state.cooled == {"Apple|+03.00|+01.00|+00.00"}


# ---------------------------------------------------------------------------------------------
# Metrics on a hand-computed log
def test_metrics_on_three_episodes():
    a = alfred.episode_from_record(record("pick_and_place_simple", task_id="a"), "a")
    b = alfred.episode_from_record(record("pick_two_obj_and_place", task_id="b"), "b")
    c = alfred.episode_from_record(record("pick_and_place_simple", task_id="c"), "c")
    a.plan = {"low_actions": [{}] * 10}
    b.plan = {"low_actions": [{}] * 30}
    c.plan = {"low_actions": [{}] * 20}
    log = [episode.episode_record(a, 2, 2, agent_steps=20),   # success, L*=10, T=20: weight 0.5
           episode.episode_record(b, 1, 3, agent_steps=15),   # failure, L*=30, T=15: weight 1
           episode.episode_record(c, 4, 4, agent_steps=20)]   # success, L*=20, T=20: weight 1
    m = episode.summarize(log)
    assert m["episodes"] == 3 and m["successes"] == 2
    assert m["success_rate"] == pytest.approx(2 / 3)
    assert m["goal_condition_rate"] == pytest.approx((2 + 1 + 4) / (2 + 3 + 4))         # 7/9
    # PLW-SR = (1*0.5*10 + 0 + 1*1*20) / (10+30+20) = 25/60
    assert m["plw_success_rate"] == pytest.approx(25 / 60)
    # PLW-GC = (1*0.5*10 + (1/3)*1*30 + 1*1*20) / 60 = (5 + 10 + 20) / 60 = 35/60
    assert m["plw_goal_condition_rate"] == pytest.approx(35 / 60)
    simple, two = m["per_type"]["pick_and_place_simple"], m["per_type"]["pick_two_obj_and_place"]
    assert simple["success_rate"] == 1.0 and simple["goal_condition_rate"] == 1.0
    assert simple["plw_success_rate"] == pytest.approx(25 / 30)                 # (5 + 20) / (10 + 20)
    assert two["success_rate"] == 0.0 and two["goal_condition_rate"] == pytest.approx(1 / 3)
    assert two["plw_goal_condition_rate"] == pytest.approx(10 / 30)
    assert set(m["per_type"]) == {"pick_and_place_simple", "pick_two_obj_and_place"}
    assert episode.summarize([])["success_rate"] == 0.0


def test_episode_end_rule():
    assert alfred.MAX_STEPS == 1000 and alfred.MAX_FAILS == 10
    assert not episode.episode_over(999, 9)
    assert episode.episode_over(1000, 0) and episode.episode_over(12, 10)


def test_constants():
    assert len(alfred.TASK_TYPES) == 7
    assert alfred.UNSEEN_SCENES == {9, 10, 29, 215, 219, 226, 308, 315, 325, 404, 424, 425}
    assert alfred.MOVABLE_RECEPTACLES <= set(alfred.RECEPTACLE_OBJECTS)
    assert alfred.OPENABLE_RECEPTACLES <= set(alfred.RECEPTACLE_OBJECTS)
    assert {t + "Sliced" for t in alfred.SLICEABLE - {"Egg"}} <= set().union(*alfred.RECEPTACLE_OBJECTS.values())
    assert alfred.RECEPTACLE_OBJECTS["Toaster"] == {"BreadSliced"}


# ---------------------------------------------------------------------------------------------
# The expert's plan, applied symbolically to the restored objects, must satisfy its goal
def _move(objects, by_id, object_id, receptacle_id):
    """Take object_id (and what it holds) out of every receptacle, then into receptacle_id and,
    when that is a movable receptacle, into what holds it (THOR lists the whole chain)."""
    moving = [object_id] + list(by_id[object_id].get("receptacleObjectIds") or [])
    for o in objects:
        if o.get("receptacleObjectIds") and o["objectId"] != object_id:
            o["receptacleObjectIds"] = [i for i in o["receptacleObjectIds"] if i not in moving]
    chain = []
    if receptacle_id is not None:
        outer = by_id[receptacle_id].get("parentReceptacles") or []
        chain = [receptacle_id] + (list(outer) if by_id[receptacle_id].get("pickupable") else [])
    for i in moving:
        by_id[i]["parentReceptacles"] = ([object_id] if i != object_id else []) + chain
        for r in chain:
            by_id[r]["receptacleObjectIds"] = (by_id[r].get("receptacleObjectIds") or []) + [i]


def symbolic_replay(ep, objects):
    by_id = {o["objectId"]: o for o in objects}
    state, named = episode.TaskState(), alfred.plan_object_ids(ep)
    for step in ep.plan["low_actions"]:
        api = step["api_action"]
        action, target = api["action"], api.get("objectId")
        if action == "PickupObject":
            _move(objects, by_id, target, None)
            state.held = target
        elif action == "PutObject":
            _move(objects, by_id, state.held, api["receptacleObjectId"])
            state.held = None
        elif action == "SliceObject":  # THOR replaces the whole by pieces where it lay
            whole = by_id.pop(target)
            objects.remove(whole)
            kind = whole["objectType"] + "Sliced"
            pieces = {i for i in named if i.startswith(target + "|")} | {f"{target}|{kind}_0"}
            for piece_id in pieces:
                piece = dict(whole, objectId=piece_id, objectType=kind, receptacleObjectIds=None,
                             parentReceptacles=list(whole["parentReceptacles"]))
                objects.append(piece)
                by_id[piece_id] = piece
                for r in piece["parentReceptacles"]:
                    by_id[r]["receptacleObjectIds"] = [piece_id if i == target else i
                                                       for i in by_id[r]["receptacleObjectIds"]]
                    if piece_id not in by_id[r]["receptacleObjectIds"]:
                        by_id[r]["receptacleObjectIds"].append(piece_id)
        elif action in ("ToggleObjectOn", "ToggleObjectOff"):
            by_id[target]["isToggled"] = action == "ToggleObjectOn"
            by_id[target]["visible"] = True  # the expert switches the lamp on in front of it
        episode.record_state_change(state, api, objects)
    return episode.goal_conditions(ep, objects, state)


@pytest.mark.slow
def test_expert_plans_reach_their_goals_symbolically(rooms, real_episodes):
    for ep in real_episodes[::3]:
        objects = alfred.restore_objects(ep, rooms[ep.scene["scene_num"]])
        satisfied, total = symbolic_replay(ep, objects)
        assert satisfied == total, (ep.source, ep.task_type, satisfied, total)
