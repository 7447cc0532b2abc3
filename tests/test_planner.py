"""The planner's language side: names -> house types, the rule tree on hand-built parses, the context
across sentences, the knowledge-graph builder, and eval.py --language-only / planner.py through a subprocess."""
import gzip
import json
import subprocess
import sys
from pathlib import Path

import pytest

import planner
from house import config
from models import Parse

ROOT = Path(__file__).resolve().parents[1]
ALFRED_DATA = config.data_root() / "alfred"


def P(text, slots, intent="n_navigation"):
    """A hand-built parse: words and one slot label per word ("-" for O)."""
    words, labels = text.split(), [("O" if s == "-" else s) for s in slots.split()]
    assert len(words) == len(labels)
    return Parse(words, intent, labels, 1.0, [1.0] * len(words))


def run_tree(*parses, goal=None):
    return planner.annotation_behaviours(goal, list(parses), None)


NAV, DESC, INT = "action_navi", "action_desc", "action_intensity"
ACT, TO, RO, TR, RR = "action_n_navi", "target_obj", "refinement_obj", "target_rel", "refinement_rel"


def test_hard_navigation_turn_around_and_steps():
    [b], = run_tree(P("turn around", f"{NAV} {DESC}", "navigation"))
    assert (b.subgoal, b.branch, b.actions) == ("Navigate", "hard_nav", ("RotateLeft", "RotateLeft"))
    [b], = run_tree(P("walk 3 steps", f"{NAV} {INT} {INT}", "navigation"))
    assert (b.subgoal, b.branch, b.actions) == ("Navigate", "hard_nav", ("MoveAhead",) * 3)


def test_arbitrary_navigation():
    [b], = run_tree(P("walk forward a few steps", f"{NAV} {DESC} - {INT} {INT}", "navigation"))
    assert (b.subgoal, b.branch) == ("Navigate", "arbitrary_nav") and set(b.actions) == {"MoveAhead"}


def test_targeted_navigation():
    [b], = run_tree(P("go to the desk", f"{NAV} - - {TO}", "navigation"))
    assert (b.subgoal, b.branch, b.objects[0][0]) == ("GotoLocation", "targeted_nav", "Desk")


def test_pickup_names_the_object_and_where_it_lies():
    [b], = run_tree(P("pick up the pen from the table", f"{ACT} {DESC} - {TO} {RR} - {RO}"))
    assert (b.subgoal, b.branch, b.objects[0][0]) == ("PickupObject", "manip_2", "Pen")
    assert b.words["place"] == ["table"]


def test_put_with_a_landmark_follows_the_interaction_hierarchy():
    [b], = run_tree(P("put the book on the table to the right of the lamp",
                      f"{ACT} - {TO} {RR} - {RO} - - {RR} - - {RO}"))
    assert (b.subgoal, b.branch) == ("PutObject", "manip_2")
    assert b.objects[0][0] == "Book" and "DiningTable" in b.objects[1] and "DeskLamp" not in b.objects[1]


def test_toggle_look_heat():
    [b], = run_tree(P("turn on the light", f"- {ACT} - {TO}"))
    assert (b.subgoal, b.branch, b.toggle) == ("ToggleObject", "manip_1", "on")
    assert set(b.objects[0][:2]) == {"DeskLamp", "FloorLamp"}
    [b], = run_tree(P("look up", f"{NAV} {DESC}", "navigation"))
    assert (b.subgoal, b.branch, b.actions) == ("Look", "manip_0", ("LookUp",))
    [b], = run_tree(P("heat the potato in the microwave", f"{ACT} - {TO} {RR} - {RO}"))
    assert (b.subgoal, b.objects[0][0], b.objects[1]) == ("HeatObject", "Potato", ("Microwave",))
    steps = [op.action for op in planner.compose(b)]
    assert steps == ["OpenObject", "PutObject", "CloseObject", "ToggleObjectOn", "ToggleObjectOff",
                     "OpenObject", "PickupObject", "CloseObject"]


def test_put_it_in_the_sink_takes_the_held_object():
    pick, put = run_tree(P("pick up the apple", f"{ACT} {DESC} - {TO}"), P("put it in the sink", f"{ACT} - {RR} - {RO}"))
    b = planner.main_behaviour(put)
    assert (b.subgoal, b.objects[0][0]) == ("PutObject", "Apple") and "held" in b.note
    assert "SinkBasin" in b.objects[1][:2]


def test_put_into_a_microwave_then_turning_it_on_is_heating():
    bs, = run_tree(P("put the mug in the microwave and turn it on", f"{ACT} - {TO} {RR} - {RO} - {ACT} - {ACT}"))
    assert planner.main_behaviour(bs).subgoal == "HeatObject"


def test_navigation_only_sentence_goes_where_the_next_sentence_acts():
    nav, pick = run_tree(P("turn left", f"{NAV} {DESC}", "navigation"),
                         P("pick up the apple from the counter", f"{ACT} {DESC} - {TO} {RR} - {RO}"))
    assert [b.subgoal for b in nav] == ["Navigate", "GotoLocation"] and nav[1].objects[0][0] == "CounterTop"


def test_bad_sentences_are_noops_with_a_reason():
    empty = Parse([], "navigation", [], 0.0, [])
    out = run_tree(empty, P("the blorf", "- -", "navigation"))
    assert all(bs[0].subgoal == "NoOp" and bs[0].note for bs in out)
    assert planner.normalise("?!, ...") == ""


def test_names_map_every_house_type_to_itself_and_knife_to_both_knives():
    for t in planner.house_types():
        assert planner.name_candidates(planner.split_camel(t))[0][0] == t, t
    knife = [t for t, _ in planner.name_candidates(["knife"])]
    assert {"Knife", "ButterKnife"} <= set(knife[:2])
    assert planner.name_candidates(["Slices", "of", "apple"])[0][0] == "Apple"


def test_hand_names_only_add_to_the_types_own_words():
    own = planner.type_words(planner.house_types())   # "apple", "butter knife", "cellphone", ...
    assert [k for k, types in planner.NAMES.items() if own.get(k) == list(types)] == []
    for word, t in [("fridge", "Fridge"), ("apple", "Apple"), ("butter knife", "ButterKnife"), ("cellphone", "CellPhone")]:
        assert planner.name_candidates(word.split())[0][0] == t, word


def test_names_back_off_to_known_suffixes_parts_and_mined_counts():
    assert planner.name_candidates(["small", "side", "table"])[0][0] == "SideTable"
    assert planner.name_candidates(["fridge", "door"])[0][0] == "Fridge"
    assert planner.name_candidates(["shower", "door"])[0][0] == "ShowerDoor"
    assert planner.name_candidates(["door"]) == [] and planner.name_candidates(["slice"]) == []
    many = {"types": planner.house_types(), "names": {"object": {"knife": {"ButterKnife": 60, "Knife": 40}}}}
    few = {"types": planner.house_types(), "names": {"object": {"knife": {"Fork": 1}}}}
    assert planner.name_candidates(["knife"], graph=many)[0][0] == "ButterKnife"  # the data outweighs the list
    assert planner.name_candidates(["knife"], graph=few)[0][0] == "Knife"  # one use does not


def test_put_goes_into_what_was_opened_and_past_a_landmark():
    bs, = run_tree(P("open the fridge and put the egg on the top shelf",
                     f"{ACT} - {TO} - {ACT} - {TO} {RR} - - {RO}"))
    put = next(b for b in bs if b.subgoal == "PutObject")
    assert put.objects[1][0] == "Fridge" and "opened" in put.note
    graph = {"types": planner.house_types(), "nodes": {"Book": {"object": 5}, "Desk": {"receptacle": 3}}}
    bs, = planner.annotation_behaviours(None, [P("put the book beside the other book on the desk",
                                                  f"{ACT} - {TO} {RR} - - {RO} {RR} - {RO}")], graph)
    assert bs[0].objects[1][0] == "Desk" and "landmark" in bs[0].note


def test_turn_to_a_place_on_your_right_is_no_toggle():
    bs, = run_tree(P("turn to the sink on your right", f"{NAV} - - {TO} - - {DESC}", "navigation"))
    assert planner.main_behaviour(bs).subgoal == "GotoLocation"


def test_words_in_no_list_go_through_label_comparison():
    import models
    assert planner.similarity("cut", "slice") > planner.similarity("cut", "left")
    types = planner.house_types()
    sims = models.label_similarity(["kettlebell"], types)[0]
    assert planner.name_candidates(["kettlebell"])[0][0] == types[int(sims.argmax())]


def test_run_together_names_are_cut_where_the_lists_know_them():
    # label comparison alone takes "dustbin" for a VacuumCleaner; its tail "bin" is a GarbageCan
    assert planner.name_candidates(["dustbin"])[0][0] == "GarbageCan"
    assert planner.name_candidates(["coffeemug"])[0][0] == "Mug"
    assert planner.split_compound("countertop", lambda q: q in ("countertop", "top")) == ["countertop"]
    assert planner.split_compound("trashbin", lambda q: q in ("trash bin", "bin")) == ["trash", "bin"]


def test_normalise_splits_punctuation_off_alfred_words():
    assert planner.normalise("Put the Bowl, then walk to the counter.") == "put the bowl then walk to the counter"


def test_graph_builder_on_five_sentences():
    import train
    from train import GraphConfig, condense, mine_graph
    texts = ["pick up the apple from the counter", "put the apple in the fridge", "picked up the mug",
             "pick the tomato up", "put the mug on the counter"]
    gold = [("PickupObject", ["Apple"]), ("PutObject", ["Apple", "Fridge"]), ("PickupObject", ["Mug"]),
            ("PickupObject", ["Tomato"]), ("PutObject", ["Mug", "CounterTop"])]
    slots = [f"{ACT} {DESC} - {TO} {RR} - {RO}", f"{ACT} - {TO} {RR} - {RO}", f"{ACT} {DESC} - {TO}",
             f"{ACT} - {TO} {DESC}", f"{ACT} - {TO} {RR} - {RO}"]
    trajs = []
    for text, (kind, args) in zip(texts, gold):
        trajs.append({"turk_annotations": {"anns": [{"task_desc": "", "high_descs": [text]}]},
                      "plan": {"high_pddl": [{"high_idx": 0, "discrete_action": {"action": kind, "args": [a.lower() for a in args]},
                                              "planner_action": {"action": kind}}], "low_actions": []}})
    parses = {t: P(t, s) for t, s in zip(texts, slots)}
    parses[""] = Parse([], "navigation", [], 0.0, [])
    g = mine_graph(trajs, None, None, GraphConfig(min_count=1), parses=parses)
    assert {"Apple", "Mug", "Tomato", "Fridge", "CounterTop"} <= set(g["nodes"])
    assert g["nodes"]["Apple"]["object"] == 2 and g["nodes"]["Fridge"]["receptacle"] == 1
    assert g["names"]["place"]["counter"] == {"CounterTop": 1}
    assert condense({"pick": 3, "picked": 1, "put": 2}, 0.7, planner.similarity)["picked"] == "pick"
    assert json.loads(json.dumps(g)) == g and train.choose_threshold


@pytest.fixture(scope="module")
def tiny_lang_ckpt():
    """The shipped language checkpoint (a small LoRA difference on the pip package's MiniLM)."""
    path = ROOT / "checkpoints" / "lang.pt"
    assert path.exists(), "checkpoints/lang.pt is missing (see README, Language understanding)"
    return path


def run(*args, timeout=300):
    return subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout)


@pytest.mark.slow
@pytest.mark.skipif(not (ALFRED_DATA / "valid_seen.jsonl.gz").exists(), reason="DATA/alfred absent (house/config.py)")
def test_language_only_on_two_episodes_writes_json(tmp_path, tiny_lang_ckpt):
    with gzip.open(ALFRED_DATA / "valid_seen.jsonl.gz", "rt") as f:
        lines = [next(f), next(f)]
    short = json.loads(lines[1])
    short["turk_annotations"]["anns"][0]["high_descs"] = short["turk_annotations"]["anns"][0]["high_descs"][:1] + ["", "?!"]
    episodes = tmp_path / "two.jsonl"
    episodes.write_text(lines[0] + json.dumps(short) + "\n")
    out = tmp_path / "lang.json"
    p = run("eval.py", "--language-only", "--episodes", str(episodes), "--lang-ckpt", str(tiny_lang_ckpt),
            "--no-graph", "--out", str(out))
    assert p.returncode == 0, p.stderr
    m = json.loads(out.read_text())
    for key in ("subgoal_type_accuracy", "manipulation_argument_accuracy", "manipulation_argument_top2_accuracy",
                "goto_argument_accuracy", "episode_accuracy", "per_subgoal", "confusions", "sentences"):
        assert key in m, key
    assert m["annotations"] == sum(len(json.loads(x)["turk_annotations"]["anns"]) for x in lines)
    assert m["annotations_with_fewer_sentences_than_subgoals"] >= 1
    assert m["wrong_reasons"].get("no sentence for this sub-goal", 0) >= 1


@pytest.mark.slow
def test_cli_and_bad_input(tmp_path, tiny_lang_ckpt):
    p = run("planner.py", "--lang-ckpt", str(tiny_lang_ckpt), "--graph", str(tmp_path / "none.json"),
            "Pick up the alarm clock from the dresser, then turn on the lamp", "...")
    assert p.returncode == 0, p.stderr
    assert "intent:" in p.stdout and "->" in p.stdout
    p = run("planner.py", "--lang-ckpt", str(tmp_path / "missing.pt"), "go")
    assert p.returncode == 2 and "train.py lang" in p.stderr and "Traceback" not in p.stderr
    p = run("eval.py", "--language-only", "--episodes", str(tmp_path / "missing.jsonl"), "--no-graph",
            "--lang-ckpt", str(tiny_lang_ckpt))
    assert p.returncode == 2 and "--episodes" in p.stderr and "Traceback" not in p.stderr
    episodes = tmp_path / "one.jsonl"
    episodes.write_text("{}\n")
    p = run("train.py", "graph", "--episodes", str(episodes), "--lang-ckpt", str(tmp_path / "missing.pt"))
    assert p.returncode == 2 and "train.py lang" in p.stderr
