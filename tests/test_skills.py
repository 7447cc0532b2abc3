"""The agent's rules through its public records: planner.compose's table, skills.py's skills and
recoveries on a Memory (movilan.Memory, skills.Plan, mapping.ObjectMemory) and a fake observation, and
the helpers they use (face_mask, same_opened, failure_kind, agree_on_objects, interaction_target)."""
import dataclasses

import numpy as np
import pytest

import movilan
import planner
import skills
from mapping import ObjectEntry, Sighting
from planner import Behaviour, Op

H = W = 60


def fake_view(instances=None, types=None, depth=1.0, success=True, message=""):
    """An observation as the + GTSeg row hands it over: a grey frame at `depth` metres, with the given
    instance ids and their types."""
    return {"rgb": np.full((H, W, 3), 128, np.uint8), "depth": np.full((H, W), depth, np.float32),
            "lastActionSuccess": success, "errorMessage": message,
            "instances": np.zeros((H, W), np.int32) if instances is None else instances,
            "instance_types": types or {}}


def running(behaviours, graph=None):
    """An agent and its memory with the first behaviour started, the first survey done."""
    agent = movilan.MoViLan(graph=graph)
    memory = agent.next_behaviour(agent.start(behaviours=behaviours))
    memory.survey.surveyed = True
    return agent, memory


def steps(ops):
    return [(op.kind, op.action, op.types, op.why) for op in ops]


# --- the composition table ------------------------------------------------------------------
def test_heat_is_open_put_close_toggle_on_off_open_pickup_close():
    b = Behaviour("HeatObject", "manip_2", (("Potato",), ("Microwave",)))
    mw = ("Microwave",)
    assert steps(planner.compose(b)) == [
        ("open", "OpenObject", mw, ""), ("put", "PutObject", mw, ""), ("close", "CloseObject", (), "after put"),
        ("toggle", "ToggleObjectOn", mw, ""), ("toggle", "ToggleObjectOff", mw, ""),
        ("open", "OpenObject", mw, ""), ("pickup", "PickupObject", ("Potato",), ""),
        ("close", "CloseObject", mw, "")]


def test_cool_clean_put_slice_toggle_open_close_compositions():
    fridge, obj = ("Fridge",), ("Apple",)
    compose = lambda subgoal, *objects, **kw: steps(planner.compose(Behaviour(subgoal, "manip_2", objects, **kw)))
    assert compose("CoolObject", obj, fridge) == [
        ("open", "OpenObject", fridge, ""), ("put", "PutObject", fridge, ""), ("close", "CloseObject", (), "after put"),
        ("open", "OpenObject", fridge, ""), ("pickup", "PickupObject", obj, ""), ("close", "CloseObject", fridge, "")]
    assert compose("CleanObject", obj, ("SinkBasin",)) == [
        ("put", "PutObject", ("SinkBasin",), ""), ("close", "CloseObject", (), "after put"),
        ("toggle", "ToggleObjectOn", ("Faucet",), ""), ("toggle", "ToggleObjectOff", ("Faucet",), ""),
        ("pickup", "PickupObject", obj, "")]
    assert compose("PutObject", obj, ("Drawer", "Cabinet")) == [
        ("put", "PutObject", ("Drawer", "Cabinet"), ""), ("close", "CloseObject", (), "after put")]
    assert compose("SliceObject", obj, ("Knife",)) == [("slice", "SliceObject", obj, "")]
    assert compose("ToggleObject", ("DeskLamp",), toggle="off") == [("toggle", "ToggleObjectOff", ("DeskLamp",), "")]
    assert compose("OpenObject", ("Box",)) == [("open", "OpenObject", ("Box",), "")]
    assert compose("CloseObject", ("Box",)) == [("close", "CloseObject", ("Box",), "")]
    assert compose("GotoLocation", ("Sofa",)) == [("goto", "", ("Sofa",), "")]
    assert compose("NoOp") == []


def test_a_lamp_picked_up_is_switched_on_and_look_walks_its_actions():
    lamp = planner.compose(Behaviour("PickupObject", "manip_1", (("FloorLamp", "DeskLamp"),)))
    assert steps(lamp) == [("toggle", "ToggleObjectOn", ("FloorLamp", "DeskLamp"), "")]
    [look] = planner.compose(Behaviour("Look", "manip_0", (), actions=("LookUp", "MoveAhead")))
    assert look.kind == "look" and look.moves == ("LookUp", "MoveAhead")


def test_interaction_target_is_the_first_thing_acted_on():
    heat = Behaviour("HeatObject", "manip_2", (("Potato",), ("Microwave",)))
    assert movilan.interaction_target(heat) == ("Microwave",)
    assert movilan.interaction_target(Behaviour("PutObject", "manip_2", (("Apple",), ("Bowl",)))) == ("Bowl",)
    assert movilan.interaction_target(Behaviour("GotoLocation", "targeted_nav", (("Sofa",),))) == ()


def test_a_goto_walks_to_what_the_next_behaviour_handles():
    goto = Behaviour("GotoLocation", "targeted_nav", (("CounterTop",),))
    pick = Behaviour("PickupObject", "manip_1", (("Apple",),))
    _, memory = running([goto, pick])
    assert steps(memory.plan.ops) == [("goto", "", ("Apple", "CounterTop"), "")]
    assert memory.plan.hint == ("CounterTop",)


# --- THOR's failure texts -------------------------------------------------------------------
@pytest.mark.parametrize("message, kind", [
    ("can't toggle object on if it's already on!", skills.IN_GOAL_STATE),
    ("Cabinet is already open", skills.IN_GOAL_STATE),
    ("Drawer is closed: open it before putting anything in", skills.CLOSED),
    ("Mug must have the property CanPickup to be picked up.", skills.CANNOT_PICK_UP),
    ("This target object is NOT a receptacle!", skills.NOT_A_RECEPTACLE),
    ("Apple is not a valid Object Type to be placed in Toilet", skills.WRONG_TYPE),
    ("Bad interact mask", skills.NOTHING_THERE),
    ("Agent hand has something in it already! Can't pick up anything else", ""),
])
def test_failure_texts_have_one_meaning_each(message, kind):
    assert skills.failure_kind(message) == kind
    assert skills.wrong_kind(message) == (kind in (skills.CANNOT_PICK_UP, skills.WRONG_TYPE, skills.NOT_A_RECEPTACLE))


# --- recoveries, through a failed interaction in the observation ----------------------------
def test_a_pickup_refused_for_a_pickupable_type_keeps_the_type():
    graph = {"lies_on": {"Pot": {"StoveBurner": 3}}}
    agent, memory = running([Behaviour("PickupObject", "manip_1", (("Pot", "Pan"),))], graph)
    memory.last = movilan.LastAction("PickupObject", "Pot", 2.4, 1.2, 1.25)
    refusal = "the object must have the property CanPickup to be picked up."
    after, _, _ = agent.perceive(fake_view(success=False, message=refusal), memory)
    assert after.plan.ops[0].types == ("Pot", "Pan")   # the mask hit a microwave door, not a pot
    assert after.objects.ruled_out[-1][0] == "Pot"
    memory.last = movilan.LastAction("PickupObject", "Pan", 2.4, 1.2, 1.25)
    memory.plan.ops = [Op("pickup", "PickupObject", ("Pan", "Pot"))]
    after, _, _ = agent.perceive(fake_view(success=False, message=refusal), memory)
    assert after.plan.ops[0].types == ("Pot",)   # no Pan picked up in the graph: the next ranked type


def test_a_put_refused_as_not_a_receptacle_keeps_a_type_things_go_into():
    graph = {"lies_on": {"Egg": {"SinkBasin": 4}}}
    put = Behaviour("PutObject", "manip_2", (("Egg",), ("SinkBasin", "CounterTop")))
    agent, memory = running([put], graph)
    memory.held = "Egg"
    memory.last = movilan.LastAction("PutObject", "SinkBasin", 1.0, 1.0, 0.8)
    refusal = "This target object is NOT a receptacle!"
    after, _, _ = agent.perceive(fake_view(success=False, message=refusal), memory)
    assert after.plan.ops[0].types == ("SinkBasin", "CounterTop")   # the mask hit the sink's rim
    assert after.objects.ruled_out[-1][0] == "SinkBasin"
    memory.last = movilan.LastAction("PutObject", "CounterTop", 1.0, 1.0, 0.8)
    memory.plan.ops = [Op("put", "PutObject", ("CounterTop", "SinkBasin"))]
    after, _, _ = agent.perceive(fake_view(success=False, message=refusal), memory)
    assert after.plan.ops[0].types == ("SinkBasin",)   # nothing put on a counter in the graph: the next type


def test_a_put_into_a_closed_receptacle_opens_it_first():
    agent, memory = running([Behaviour("PutObject", "manip_2", (("Apple",), ("Drawer",)))])
    memory.held = "Apple"
    memory.last = movilan.LastAction("PutObject", "Drawer", 1.0, 1.0, 0.5)
    after, _, _ = agent.perceive(fake_view(success=False, message="Drawer is closed: open it first"), memory)
    assert steps(after.plan.ops[:2]) == [("open", "OpenObject", ("Drawer",), "closed"),
                                         ("put", "PutObject", ("Drawer",), "")]


def test_retries_end_in_giving_up():
    agent, memory = running([Behaviour("SliceObject", "manip_2", (("Apple",), ("Knife",)))])
    memory.held = "Knife"
    for k in range(agent.cfg.max_retries + 1):
        memory.last = movilan.LastAction("SliceObject", "Apple", 1.0, 1.0, 0.9)
        memory, _, _ = agent.perceive(fake_view(success=False, message="something in the way"), memory)
    assert memory.plan.at == len(memory.plan.ops) and "failed 4 times" in memory.failed_behaviours[-1][1]


def test_a_put_into_a_fridge_is_followed_by_closing_it_and_onto_a_counter_by_nothing():
    cool = Behaviour("CoolObject", "manip_2", (("Apple",), ("Fridge",)))
    agent, memory = running([cool])
    memory.plan.at, memory.held = 1, "Apple"
    memory.last = movilan.LastAction("PutObject", "Fridge", 1.0, 1.0, 0.9)
    after, _, _ = agent.perceive(fake_view(), memory)
    assert after.held == "" and steps(after.plan.ops[2:3]) == [("close", "CloseObject", ("Fridge",), "")]
    assert after.plan.ops[4].why == "stowed" and after.plan.ops[4].place[:2] == (1.0, 1.0)
    put = Behaviour("PutObject", "manip_2", (("Apple",), ("CounterTop",)))
    agent, memory = running([put])
    memory.held = "Apple"
    memory.last = movilan.LastAction("PutObject", "CounterTop", 1.0, 1.0, 0.9)
    after, _, _ = agent.perceive(fake_view(), memory)
    assert after.plan.ops == [Op("put", "PutObject", ("CounterTop",))] and after.plan.at == 1
    assert after.objects.entries[-1].placed   # the apple, marked where it went (a pick-two task leaves it)


# --- preconditions and choices of the skills ------------------------------------------------
def test_slicing_without_a_knife_picks_one_up_and_a_full_hand_puts_down_first():
    agent, memory = running([Behaviour("SliceObject", "manip_2", (("Apple",), ("Knife",)))])
    memory.held = "Apple"
    action, memory = agent.act(fake_view(), memory)
    assert steps(memory.plan.ops[:3]) == [("put", "PutObject", skills.SURFACES, ""),
                                          ("pickup", "PickupObject", skills.KNIVES, ""),
                                          ("slice", "SliceObject", ("Apple",), "")]
    assert isinstance(action, str)   # walking or looking for a surface: nothing in view


def test_a_pickup_of_what_is_in_hand_is_done_at_once():
    agent, memory = running([Behaviour("PickupObject", "manip_1", (("Potato",),)),
                             Behaviour("PutObject", "manip_1", (("Potato",), ("Sink",)))])
    memory.held = "PotatoSliced"   # a piece counts as its whole's type
    _, memory = agent.act(fake_view(), memory)
    assert memory.plan.index == 1 and not memory.failed_behaviours   # on to the put, nothing given up


def test_a_thing_in_its_destination_is_fetched_when_a_heat_cool_or_clean_comes_first():
    pick = Behaviour("PickupObject", "manip_1", (("Pot",),))
    put = Behaviour("PutObject", "manip_1", (("Pot",), ("StoveBurner",)))
    cool = Behaviour("CoolObject", "manip_2", (("Pot",), ("Fridge",)))
    agent, memory = running([pick, put])
    memory.objects.entries = [ObjectEntry("StoveBurner", 1.0, 1.0, 0.9, key=1)]
    assert skills.destination(agent, memory, "PickupObject") == [(1.0, 1.0)]   # pick and place: not from there
    memory.behaviours = [pick, cool, put]
    assert skills.destination(agent, memory, "PickupObject") == []             # a cool first: the pot on the stove


def test_a_pickup_looks_for_the_likely_types_first():
    agent, memory = running([Behaviour("PickupObject", "manip_1", (("TissueBox", "ToiletPaper"),), close=(1,))])
    assert skills.likely(agent, memory, ("TissueBox", "ToiletPaper")) == ("TissueBox",)
    memory.plan.wide = True   # the search for a tissue box failed
    assert skills.likely(agent, memory, ("TissueBox", "ToiletPaper")) == ("TissueBox", "ToiletPaper")


def test_the_pieces_are_taken_where_the_agent_cut_whatever_their_class():
    agent, memory = running([Behaviour("PickupObject", "manip_1", (("Potato", "Egg"),))])
    memory.objects.sliced, memory.objects.slice_points = ("Potato",), (("Potato", 1.0, 2.0, 0.9),)
    at = (1.0, 2.0, agent.cfg.piece_radius, 0.9)
    memory.plan.ops = [Op("pickup", "PickupObject", ("Potato", "Egg"), "pieces", at)]
    stats = [Sighting("Knife", 300, 300, 1, 1.02, 2.0, 0.9),      # the knife that cut lies on the pieces
             Sighting("Shelf", 200, 220, 2, 1.05, 2.05, 0.92),    # a piece, called a shelf
             Sighting("Bowl", 200, 200, 3, 1.6, 2.0, 0.9),        # farther than cfg.piece_radius
             Sighting("Potato", 900, 900, 4, 3.0, 2.0, 0.9)]      # a whole potato elsewhere
    types = ("PotatoSliced", "Potato", "Egg")
    assert skills.in_reach(agent, stats, types, memory, "PickupObject", at) == ("PotatoSliced", 2, 1.05, 2.05, 0.92)
    memory.plan.ops = [Op("pickup", "PickupObject", ("Potato", "Egg"))]   # no place: the whole potato, by its class
    assert skills.in_reach(agent, stats, types, memory, "PickupObject").id == 4


def test_a_put_takes_the_receptacle_it_set_down_itself():
    agent, memory = running([Behaviour("PutObject", "manip_2", (("Apple",), ("Bowl",)))])
    memory.objects.entries = [ObjectEntry("Bowl", 2.0, 0.0, 0.9, placed=True, key=1)]
    stats = [Sighting("Bowl", 900, 900, 1, 0.5, 0.0, 0.9), Sighting("Bowl", 400, 400, 2, 2.1, 0.0, 0.9)]
    assert skills.in_reach(agent, stats, ("Bowl",), memory, "PutObject").id == 2   # not the bigger one
    assert skills.in_reach(agent, stats, ("Bowl",), memory, "PickupObject").id == 1   # never pick it up again


# --- helpers ------------------------------------------------------------------------------
def test_face_mask_drops_what_stands_in_front_of_the_door():
    cfg = movilan.AgentConfig()
    depth = np.full((20, 20), 2.0, np.float32)
    mask = np.zeros((20, 20), bool)
    mask[2:18, 2:18] = True
    depth[12:18, 8:12] = 1.2   # a pepper shaker before the cabinet door
    face = skills.face_mask(mask, depth, cfg)
    assert face.sum() == mask.sum() - 24 and not face[12:18, 8:12].any()
    tiny = np.zeros((20, 20), bool)
    tiny[0, 0] = True
    assert skills.face_mask(tiny, depth, cfg).sum() == 1   # too few face pixels: the whole mask


def test_same_opened_tells_stacked_drawers_apart_and_follows_a_fridge_door():
    cfg = movilan.AgentConfig()
    drawer = ("Drawer", 1.0, 1.0, 0.3)
    assert skills.same_opened(cfg, drawer, "Drawer", (1.1, 1.0, 0.32))
    assert not skills.same_opened(cfg, drawer, "Drawer", (1.1, 1.0, 0.6))     # the one above it
    assert not skills.same_opened(cfg, drawer, "Drawer", (1.8, 1.0, 0.3))     # beyond the drawer radius
    assert not skills.same_opened(cfg, drawer, "Cabinet", (1.0, 1.0, 0.3))
    fridge = ("Fridge", 1.0, 1.0, 0.9)
    assert skills.same_opened(cfg, fridge, "Fridge", (1.8, 1.0, 1.5))        # its centre moved with the door


def test_agree_on_objects_takes_the_later_sentences_name():
    pick = Behaviour("PickupObject", "manip_1", (("Bottle", "SprayBottle"),), close=(2,))
    put = Behaviour("PutObject", "manip_2", (("SprayBottle",), ("Toilet",)), close=(1, 1))
    first, second = movilan.agree_on_objects([pick, put])
    assert first.objects == (("SprayBottle", "Bottle"),) and first.close == (1,) and second is put
    unchanged = Behaviour("PickupObject", "manip_1", (("Apple", "Tomato"),))
    assert movilan.agree_on_objects([unchanged, Behaviour("PickupObject", "manip_1", (("Tomato",),))])[0] is unchanged


@pytest.mark.parametrize("action, message", [("ToggleObjectOn", "can't toggle object on if it's already on!"),
                                             ("ToggleObjectOff", "can't toggle object off if it's already off!"),
                                             ("CloseObject", "the object is already closed")])
def test_a_toggle_or_close_whose_goal_state_holds_is_done_not_failed(action, message):
    subgoal = "CloseObject" if action == "CloseObject" else "ToggleObject"
    b = Behaviour(subgoal, "manip_1", (("Drawer",) if action == "CloseObject" else ("DeskLamp",),),
                  toggle="off" if action == "ToggleObjectOff" else "on")
    agent, memory = running([b, Behaviour("PickupObject", "manip_1", (("Book",),))])
    memory.objects.opened = [("Drawer", 1.0, 1.0, 0.3)]
    memory.last = movilan.LastAction(action, memory.plan.ops[0].types[0], 1.0, 1.0, 0.3)
    after, _, _ = agent.perceive(fake_view(success=False, message=message), memory)
    assert after.plan.at == 1 and after.plan.retries == 0 and not after.failed_behaviours
    assert "already: done" in after.log[-1][2]
    assert after.objects.opened == ([] if action == "CloseObject" else [("Drawer", 1.0, 1.0, 0.3)])


def test_an_open_whose_goal_state_holds_is_done_and_remembered_open():
    agent, memory = running([Behaviour("OpenObject", "manip_1", (("Cabinet",),))])
    memory.last = movilan.LastAction("OpenObject", "Cabinet", 1.0, 1.0, 1.5)
    after, _, _ = agent.perceive(fake_view(success=False, message="the object is already open"), memory)
    assert after.plan.at == 1 and after.objects.opened == [("Cabinet", 1.0, 1.0, 1.5)]


def test_the_rules_page_names_functions_and_tests_that_exist():
    import importlib
    import re
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    page = (root / "docs" / "agent_rules.md").read_text()
    tests = "".join(p.read_text() for p in (root / "tests").glob("test_*.py"))
    for name in set(re.findall(r"\b(test_\w+)\b(?!\.py)", page)):
        assert f"def {name}(" in tests, name
    for module, name in set(re.findall(r"`(mapping|skills|movilan|planner)\.(?!py`)(\w+)", page)):
        assert hasattr(importlib.import_module(module), name), f"{module}.{name}"
    for group in skills.RULE_GROUPS:   # every switch is on the page, with what it is worth
        assert f"`{group}`" in page, group
    for name in set(re.findall(r"`(\w+)`", page)) & {"min_pixels", "receptacle_pixels", "search_steps",
                                                      "narrow_steps", "max_retries"}:
        assert hasattr(movilan.AgentConfig, name), name


# --- the rule groups' switches (AgentConfig.rules_off / rules_on) ----------------------------
def off(groups, behaviours, graph=None):
    """`running` with the rule groups `groups` switched off."""
    agent = movilan.MoViLan(movilan.AgentConfig(rules_off=frozenset(groups)), graph=graph)
    memory = agent.next_behaviour(agent.start(behaviours=behaviours))
    memory.survey.surveyed = True
    return agent, memory


def test_an_unknown_rule_group_is_refused_by_name():
    with pytest.raises(ValueError, match="'paths'"):
        movilan.AgentConfig(rules_off={"paths"})
    assert movilan.AgentConfig(rules_off={"segmentation_trust"}).min_pixels == 1   # every speck counts
    assert skills.rule(movilan.MoViLan(), "search") and not skills.rule(movilan.MoViLan(), "disambiguation")


def test_without_targeted_navigation_a_goto_walks_to_its_own_place():
    goto = Behaviour("GotoLocation", "targeted_nav", (("CounterTop",),))
    _, memory = off({"targeted_navigation"}, [goto, Behaviour("PickupObject", "manip_1", (("Apple",),))])
    assert steps(memory.plan.ops) == [("goto", "", ("CounterTop",), "")]


def test_without_thor_answers_a_goal_state_failure_is_retried():
    b = Behaviour("ToggleObject", "manip_1", (("DeskLamp",),), toggle="on")
    agent, memory = off({"thor_answers"}, [b])
    memory.last = movilan.LastAction("ToggleObjectOn", "DeskLamp", 1.0, 1.0, 0.3)
    after, _, _ = agent.perceive(fake_view(success=False, message="can't toggle object on if it's already on!"), memory)
    assert after.plan.at == 0 and after.plan.retries == 1


def test_without_slicing_rules_a_full_hand_and_no_knife_are_left_to_thor():
    agent, memory = off({"slicing"}, [Behaviour("SliceObject", "manip_2", (("Apple",), ("Knife",)))])
    memory.held = "Apple"
    agent.act(fake_view(), memory)
    assert steps(memory.plan.ops) == [("slice", "SliceObject", ("Apple",), "")]


def test_without_ranked_types_a_pickup_takes_every_type_at_once():
    pick = Behaviour("PickupObject", "manip_1", (("TissueBox", "ToiletPaper"),), close=(1,))
    agent, memory = off({"ranked_types"}, [pick])
    assert skills.likely(agent, memory, ("TissueBox", "ToiletPaper")) == ("TissueBox", "ToiletPaper")
    agent, memory = running([pick])
    assert skills.likely(agent, memory, ("TissueBox", "ToiletPaper")) == ("TissueBox",)


def test_without_receptacle_state_a_put_into_a_fridge_is_not_closed_after():
    cool = Behaviour("CoolObject", "manip_2", (("Apple",), ("Fridge",)))
    agent, memory = off({"receptacle_state", "state_changes"}, [cool])
    memory.plan.at, memory.held = 1, "Apple"
    memory.last = movilan.LastAction("PutObject", "Fridge", 1.0, 1.0, 0.9)
    after, _, _ = agent.perceive(fake_view(), memory)
    assert [op.kind for op in after.plan.ops[2:]] == ["open", "pickup", "close"]   # no close, no "stowed" place
    assert not after.plan.ops[3].why


def test_disambiguation_at_run_time_takes_the_seen_type_the_words_name():
    put = Behaviour("PutObject", "manip_2", (("Apple",), ("Dresser",)), words={"place": ["couch"]})
    agent = movilan.MoViLan(movilan.AgentConfig(rules_on={"disambiguation"}))
    memory = agent.next_behaviour(agent.start(behaviours=[put]))
    memory.survey.surveyed, memory.held = True, "Apple"
    memory.survey.panoramas, memory.survey.level_panoramas = [(0.0, 0.0)], [(0.0, 0.0)]   # nothing left to explore
    memory.objects.entries = [ObjectEntry("Sofa", 3.0, 1.0, 0.4, key=1), ObjectEntry("Bed", 3.0, 3.0, 0.5, key=2)]
    _, memory = skills.search(agent, memory, ("Dresser",), set(), ((0, 0), 0))
    assert steps(memory.plan.ops[:1]) == [("put", "PutObject", ("Sofa",), "disambiguated")]
    icebox = dataclasses.replace(put, words={"place": ["icebox"]})   # no seen type's name is like it
    agent, memory = running([icebox])
    memory.objects.entries = [ObjectEntry("Sofa", 3.0, 1.0, 0.4, key=1)]
    assert agent.disambiguated(memory, memory.plan.ops[0]) is None
    agent = movilan.MoViLan(movilan.AgentConfig(rules_on={"disambiguation"}))
    assert agent.disambiguated(memory, memory.plan.ops[0]) is None
