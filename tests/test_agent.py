"""The MoViLan agent: its information policy, dead reckoning, an episode with the ground-truth stand-ins,
and eval.py's agent jobs through a subprocess (tiny budgets)."""
import json
import random
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import eval as E
import mapping
import movilan
from house import alfred, episode as ep, sim, tasks
from house.benchmark import OracleBehaviour

ROOT = Path(__file__).resolve().parents[1]
ALLOWED = {"rgb", "depth", "lastActionSuccess", "errorMessage", "instances", "instance_types"}


class Guarded(dict):
    """An observation whose every key outside what docs/DESIGN.md allows raises when read."""

    def __getitem__(self, key):
        if key not in ALLOWED:
            raise AssertionError(f"the agent read '{key}'")
        return super().__getitem__(key)

    def get(self, key, default=None):
        if key not in ALLOWED:
            raise AssertionError(f"the agent read '{key}'")
        return super().get(key, default)


@pytest.fixture(scope="module")
def episode():
    record = tasks.generate(1, "dev", 0)[0]      # a pick_and_place_simple episode in a dev room
    return alfred.episode_from_record(record, "test")


def test_dead_reckoning_follows_the_house_over_a_random_walk():
    house = sim.House("FloorPlan201", 64, 64)
    event = house.step({"action": "Pass"})
    x0, z0 = house.position[0], house.position[2]
    pose, cfg, rng, failures = mapping.Pose(0, 0, 0.0, 0.0), movilan.AgentConfig(), random.Random(3), 0
    for _ in range(60):
        name = rng.choice(["MoveAhead", "MoveAhead", "MoveAhead", "RotateLeft", "RotateRight", "LookUp", "LookDown"])
        event = house.step(ep.alfred_action({"action": name}))
        ok = event.metadata["lastActionSuccess"]
        failures += not ok
        pose = mapping.dead_reckon(pose, (name,), ok, cfg)
        assert (x0 + 0.25 * pose.x_cell, z0 + 0.25 * pose.z_cell) == pytest.approx((house.position[0], house.position[2]))
        assert pose.heading == house.rotation % 360 and pose.horizon == house.horizon
    assert failures > 0   # the walk hit walls, and a failed move changed nothing


def test_the_agent_reads_only_what_it_may_see(episode):
    env = ep.EpisodeEnv(episode)
    agent = movilan.MoViLan()
    behaviours = E.expert_behaviours(episode, sorted({o["objectType"] for o in env.house.objects}))
    memory = agent.start(behaviours=behaviours)
    for _ in range(12):
        view = Guarded(ep.agent_view(env.event, True))
        action, memory = agent.act(view, memory)
        assert action == "Stop" or isinstance(action, str) and action in movilan.NAVIGATION or \
            action[0] in movilan.INTERACTIONS and action[1].shape == view["depth"].shape
        if action == "Stop":
            break
        E.take(env, action)


@pytest.mark.slow
def test_an_episode_succeeds_with_the_ground_truth_stand_ins(episode):
    agent, flags = E.load_agent("MoViLan + PerfectMap", "expert")
    flags["segmentation"] = "ground truth"
    record, memory, env = E.run_episode(agent, flags, episode, episode.annotations[0], "expert", max_steps=300)
    assert record["success"], memory.log
    assert env.failures < 10


@pytest.fixture(scope="module")
def seven():
    """The second episode of each task type in the dev rooms, in alfred.TASK_TYPES' order (generated when
    a test asks, not when the tests are collected)."""
    records = tasks.generate(14, "dev", 0)[7:]
    assert [r["task_type"] for r in records] == list(alfred.TASK_TYPES)
    return records


@pytest.mark.slow
@pytest.mark.parametrize("index", range(len(alfred.TASK_TYPES)), ids=alfred.TASK_TYPES)
def test_each_task_type_succeeds_with_the_ground_truth_stand_ins(seven, index):
    """A whole episode of each of ALFRED's 7 task types, expert parse, + GTSeg + PerfectMap (a regression
    test of the behaviours and the planner: these episodes were solved when the test was written)."""
    episode = alfred.episode_from_record(seven[index], "test")
    agent, flags = E.load_agent("MoViLan + GTSeg + PerfectMap", "expert")
    record, memory, env = E.run_episode(agent, flags, episode, episode.annotations[0], "expert", max_steps=400)
    assert record["success"], [m for _, _, m in memory.log]
    assert record["gc_satisfied"] == record["gc_total"] and env.failures < 10


def test_an_empty_instruction_is_a_logged_failure_not_a_crash(episode):
    agent = movilan.MoViLan()
    memory = agent.start(behaviours=[OracleBehaviour("NoOp", "", (), note="the sentence says nothing doable")])
    env = ep.EpisodeEnv(episode)
    action, memory = agent.act(ep.agent_view(env.event, True), memory)
    assert action == "Stop" and memory.failed_behaviours


def run_eval(*args, tmp_path):
    out = subprocess.run([sys.executable, str(ROOT / "eval.py"), *args], capture_output=True, text=True,
                         cwd=tmp_path, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    return out


@pytest.mark.slow
def test_eval_writes_json_and_shards_merge_to_the_whole(tmp_path):
    common = ["--n", "7", "--rows", "MoViLan + GTSeg", "--parse", "expert", "--max-steps", "30"]
    run_eval(*common, "--out", str(tmp_path / "all.json"), tmp_path=tmp_path)
    whole = json.loads((tmp_path / "all.json").read_text())
    for key in ("success_rate", "goal_condition_rate", "plw_success_rate", "plw_goal_condition_rate", "episodes",
                "per_type", "subgoals", "ablations", "failures", "records"):
        assert key in whole
    assert whole["episodes"] == 7 and 0 <= whole["success_rate"] <= 1
    for k in (0, 1):
        run_eval(*common, "--shard", f"{k}/2", "--out", str(tmp_path / f"s{k}.json"), tmp_path=tmp_path)
    run_eval("--merge", str(tmp_path / "s0.json"), str(tmp_path / "s1.json"), "--out", str(tmp_path / "m.json"),
             tmp_path=tmp_path)
    merged = json.loads((tmp_path / "m.json").read_text())
    for key in ("success_rate", "goal_condition_rate", "plw_success_rate", "plw_goal_condition_rate", "episodes"):
        assert merged[key] == pytest.approx(whole[key])
    assert sorted(r["task_id"] for r in merged["records"]) == sorted(r["task_id"] for r in whole["records"])


@pytest.mark.slow
def test_unknown_row_is_one_line_exit_2(tmp_path):
    out = subprocess.run([sys.executable, str(ROOT / "eval.py"), "--rows", "MoViLan + Magic"], capture_output=True,
                         text=True, cwd=tmp_path, timeout=120)
    assert out.returncode == 2 and "--rows" in out.stderr and "Traceback" not in out.stderr


@pytest.mark.slow
@pytest.mark.skipif(not (ROOT / "checkpoints" / "lang.pt").exists(), reason="no checkpoints/lang.pt")
def test_one_instruction_exits_0(tmp_path):
    out = run_eval("--scene", "FloorPlan301", "--instruction", "Pick up the alarm clock and turn on the lamp",
                   "--max-steps", "20", tmp_path=tmp_path)
    assert "behaviour:" in out.stdout


def test_a_placed_object_is_marked_by_the_receptacle_it_went_into():
    near_bin = mapping.ObjectEntry("Egg", 1.0, 1.0, 0.3, key=1)
    far = mapping.ObjectEntry("Egg", 0.0, 0.0, 0.9, key=2)
    stats = [("Egg", 50, 60, 3, 1.05, 1.0, 0.3), ("Egg", 80, 90, 4, 0.0, 0.0, 0.9)]   # the far one bigger
    marked = mapping.mark_placed([near_bin, far], stats, "Egg", 1.0, 1.1, 0.4)
    assert [o.placed for o in marked] == [True, False]
    hidden = mapping.mark_placed([far], [], "Egg", 1.0, 1.1, 0.4)   # not in view: an entry at the bin
    assert len(hidden) == 2 and hidden[-1].placed and (hidden[-1].x, hidden[-1].z) == (1.0, 1.1)
    # where the put changed the pixels: only the entry there, not the other egg beside it on the sofa
    there, beside = mapping.ObjectEntry("Egg", 1.0, 1.0, 0.5, key=1), mapping.ObjectEntry("Egg", 1.6, 1.0, 0.5, key=2)
    marked = mapping.mark_placed([beside, there], stats, "Egg", 1.05, 1.0, 0.5, changed=True)
    assert [o.placed for o in marked] == [False, True]
    fresh = mapping.mark_placed([beside], stats, "Egg", 1.05, 1.0, 0.5, changed=True)   # none there yet
    assert len(fresh) == 2 and not fresh[0].placed and fresh[1].placed and fresh[1].x == 1.05


def test_the_planners_cells_are_the_seen_floor_and_the_unseen_cells_around_the_agent():
    cfg = mapping.MappingConfig()
    amap = mapping.new_map(cfg)
    m = cfg.map_size
    nav = np.full((m, m), mapping.OBSTACLE, np.int8)
    pose = mapping.Pose(0, 0, 0.0, 30.0)
    assert mapping.free_cells(nav, amap, pose) == set()   # boxed in by mapped obstacles: nothing to plan over
    nav[:] = mapping.UNKNOWN
    assert (3, 0) in mapping.free_cells(nav, amap, pose) and (4, 0) not in mapping.free_cells(nav, amap, pose)


def test_grounding_picks_one_of_several_same_type_instances_in_reach():
    import planner
    from house import grounding_data
    ckpt = E.CHECKPOINTS / "lingunet.pt"
    if not ckpt.exists():
        pytest.skip("no checkpoints/lingunet.pt")
    model = movilan.load_grounding(ckpt)
    ex = next(e for e in grounding_data.examples("unseen", 200, 0) if len(e.candidates) > 1)
    kind = ex.instance_types[ex.target]
    words = {}
    for w, s in zip(ex.words, ex.slots):
        words.setdefault(s, []).append(w)
    agent = movilan.MoViLan(grounding=model)
    memory = agent.next_behaviour(agent.start(behaviours=[planner.Behaviour("PickupObject", "manip_2", ((kind,),),
                                                                              words=words)]))
    view = {"rgb": ex.rgb, "instances": ex.instances, "instance_types": ex.instance_types}
    fits = [(100, c, 0.0, 0.0, 0.0) for c in ex.candidates]
    chosen = agent.grounded(memory, view, kind, fits)
    seg = model.segmenter
    classes = None if seg is None else movilan.instance_classes(ex.instances, ex.instance_types, seg.cfg.classes)
    alone = movilan.ground(model, ex.rgb, [(w, s) for s in movilan.models.GROUNDING_SLOTS for w in words.get(s, [])],
                           ex.instances, {c: kind for c in ex.candidates}, [kind], classes=classes)
    assert chosen is not None and chosen[1] == alone and "grounding" in memory.log[-1][2]
    memory.behaviours = [planner.Behaviour("PickupObject", "manip_1", ((kind,),), words={"target_obj": ["x"]})]
    assert agent.grounded(memory, view, kind, fits) is None   # no relation words: size decides


def test_what_a_put_changed_is_the_thing_put_down():
    before = np.zeros((6, 6, 3), np.uint8)
    after = before.copy()
    after[2:4, 2:4] = 200          # the piece, 1 m away
    after[5, 5] = 200              # the held object leaving the hand (Unity THOR draws it 0.4 m ahead)
    depth = np.ones((6, 6), np.float32)
    depth[5, 5] = 0.4
    changed = mapping.changed_pixels(before, after, depth)
    assert changed.sum() == 4 and changed[2:4, 2:4].all()
    assert mapping.place_distance((0.0, 0.0, 0.3, 1.0), 0.0, 0.0, 1.6) == pytest.approx(0.6)   # with a height: 3-D
    assert mapping.place_distance((0.0, 0.0, 0.3), 0.0, 0.0, 1.6) == 0.0
