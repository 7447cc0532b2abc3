"""AI2-THOR 5.0 conformance of the built-in house, through the real ai2thor Controller: THOR's metadata
schema (tests/data/metadata-schema.json, from allenai/ai2thor), THOR's defaults, argument handling,
failure semantics and wording, as THOR's documentation and source describe them."""
import json
import math
from pathlib import Path

import numpy as np
import pytest
from house import episode, sim
from house.controller import house_controller

jsonschema = pytest.importorskip("jsonschema")  # test-only requirement (requirements-test.txt)
SCHEMA = json.loads((Path(__file__).parent / "data" / "metadata-schema.json").read_text())
ROOMS = ("FloorPlan1", "FloorPlan201", "FloorPlan301", "FloorPlan401")


def violations(metadata):
    return [f"{'/'.join(map(str, e.absolute_path))}: {e.message}"
            for e in jsonschema.Draft7Validator(SCHEMA).iter_errors(metadata)]


@pytest.fixture(scope="module")
def controller():
    """THOR's own defaults: no depth, no instance segmentation, THOR's field of view."""
    c = house_controller(scene="FloorPlan1", width=64, height=64)
    yield c
    c.stop()


def far_object(meta, flag):
    """The object with `flag` farthest from the agent (never visible from where it stands)."""
    return max((o for o in meta["objects"] if o.get(flag) and not o["visible"]), key=lambda o: o["distance"])


def tour(meta, i):
    """The i-th action of a tour that walks, turns, looks, teleports and touches objects."""
    objects = meta["objects"]
    pickups = [o["objectId"] for o in objects if o["pickupable"]]
    openables = [o["objectId"] for o in objects if o["openable"]]
    toggles = [o["objectId"] for o in objects if o["toggleable"]]
    receptacles = [o["objectId"] for o in objects if o["receptacle"] and o["objectType"] in ("CounterTop", "Bed", "Sofa", "Desk", "DiningTable", "Dresser", "Toilet", "Shelf", "SideTable", "Floor")]
    step = i % 16
    if step == 3 and pickups:
        return {"action": "PickupObject", "objectId": pickups[i % len(pickups)], "forceAction": True}
    if step == 7 and receptacles:
        return {"action": "PutObject", "objectId": receptacles[i % len(receptacles)], "forceAction": True}
    if step == 9 and openables:
        return {"action": "OpenObject", "objectId": openables[i % len(openables)], "forceAction": True, "openness": 0.5}
    if step == 10 and openables:
        return {"action": "CloseObject", "objectId": openables[i % len(openables)], "forceAction": True}
    if step == 11 and toggles:
        return {"action": "ToggleObjectOn", "objectId": toggles[i % len(toggles)]}
    if step == 13:
        return {"action": "RotateLook", "rotation": 90.0 * (i % 4), "horizon": 30.0}
    if step == 14:
        return {"action": "Teleport", "horizon": 0.0}
    return {"action": ("MoveAhead", "RotateRight", "LookDown", "MoveAhead", "LookUp", "MoveBack", "MoveAhead",
                       "RotateLeft", "Pass", "MoveRight", "MoveLeft", "MoveAhead", "Pass", "Pass", "Pass", "Pass")[step]}


@pytest.mark.slow
def test_metadata_schema_over_a_200_step_tour(controller):
    found, steps = [], 0
    for room in ROOMS:
        e = controller.reset(room)
        found += violations(e.metadata)
        for i in range(50):
            e = controller.step(tour(e.metadata, i))
            steps += 1
            found += [f"{room} step {i} {e.metadata['lastAction']}: {v}" for v in violations(e.metadata)]
    assert steps == 200 and found == []


def test_schema_holds_for_a_failed_action_and_a_held_object(controller):
    e = controller.reset("FloorPlan1")
    mug = far_object(e.metadata, "pickupable")
    e = controller.step(action="PickupObject", objectId=mug["objectId"], forceAction=True)
    assert e.metadata["lastActionSuccess"] and violations(e.metadata) == []
    e = controller.step(action="PickupObject", objectId=mug["objectId"], forceAction=True)
    assert not e.metadata["lastActionSuccess"] and e.metadata["errorCode"] is None and violations(e.metadata) == []


def test_thor_defaults(controller):
    e = controller.reset("FloorPlan1")
    meta = e.metadata
    assert meta["fov"] == 90.0
    assert meta["cameraPosition"]["y"] - meta["agent"]["position"]["y"] == pytest.approx(sim.THOR_CAMERA_HEIGHT)
    assert e.depth_frame is None and e.instance_segmentation_frame is None and meta["colors"] is None
    h = controller.step(action="Teleport", horizon=0.0).metadata["agent"]["cameraHorizon"]
    assert controller.step(action="LookDown").metadata["agent"]["cameraHorizon"] == pytest.approx(h + 30)
    assert controller.step(action="LookUp").metadata["agent"]["cameraHorizon"] == pytest.approx(h)
    y = controller.last_event.metadata["agent"]["rotation"]["y"]
    assert controller.step(action="RotateRight").metadata["agent"]["rotation"]["y"] == pytest.approx((y + 90) % 360)
    assert meta["errorCode"] is None and meta["errorMessage"] == ""


def test_rotate_look_sets_heading_and_horizon(controller):
    controller.reset("FloorPlan201")
    a = controller.step(action="RotateLook", rotation=270, horizon=15).metadata["agent"]
    assert a["rotation"]["y"] == pytest.approx(270) and a["cameraHorizon"] == pytest.approx(15)
    a = controller.step(action="RotateLook", rotation=dict(x=0, y=90, z=0), horizon=-30).metadata["agent"]
    assert a["rotation"]["y"] == pytest.approx(90) and a["cameraHorizon"] == pytest.approx(-30)


def test_partial_teleport_keeps_what_it_is_not_given(controller):
    before = controller.reset("FloorPlan301").metadata["agent"]
    after = controller.step(action="Teleport", horizon=10).metadata["agent"]
    assert after["position"] == before["position"] and after["rotation"] == before["rotation"]
    assert after["cameraHorizon"] == pytest.approx(10)
    after = controller.step(action="Teleport", rotation=dict(x=0, y=180, z=0)).metadata["agent"]
    assert after["rotation"]["y"] == pytest.approx(180) and after["cameraHorizon"] == pytest.approx(10)
    with pytest.raises(ValueError, match="horizon"):  # THOR 5.0's TeleportFull needs all of its pose
        controller.step(action="TeleportFull", x=before["position"]["x"], y=before["position"]["y"],
                        z=before["position"]["z"], rotation=dict(x=0, y=0, z=0))
    p = before["position"]
    e = controller.step(action="TeleportFull", position=p, rotation=dict(x=0, y=90, z=0), horizon=30, standing=True)
    assert e.metadata["lastActionSuccess"] and e.metadata["agent"]["rotation"]["y"] == pytest.approx(90)


def test_force_action_reaches_an_object_out_of_sight(controller):
    e = controller.reset("FloorPlan1")
    target = far_object(e.metadata, "pickupable")
    e = controller.step(action="PickupObject", objectId=target["objectId"])
    assert not e.metadata["lastActionSuccess"]
    assert e.metadata["errorMessage"] == f"{target['objectId']} is not interactable and (perhaps it is occluded by something)."
    e = controller.step(action="PickupObject", objectId=target["objectId"], forceAction=True)
    assert e.metadata["lastActionSuccess"] and e.metadata["inventoryObjects"][0]["objectId"] == target["objectId"]
    assert e.metadata["heldObjectPose"]["localPosition"] == {"x": 0.0, "y": -0.2, "z": 0.4}


def test_unknown_object_is_a_failed_event_not_an_exception(controller):
    controller.reset("FloorPlan1")
    e = controller.step(action="PickupObject", objectId="Mug|+09.99|+09.99|+09.99")
    assert not e.metadata["lastActionSuccess"]
    assert e.metadata["errorMessage"] == "objectId: Mug|+09.99|+09.99|+09.99 is not the objectId on any object in the scene!"


def test_unknown_arguments_and_actions_raise_as_thor_does(controller):
    controller.reset("FloorPlan1")
    with pytest.raises(ValueError, match="invalid argument.*z"):
        controller.step(action="PutObject", x=0, y=0, z=1)
    with pytest.raises(ValueError, match="Invalid action"):
        controller.step(action="FlyToTheMoon")
    with pytest.raises(ValueError, match="missing"):
        controller.step(action="RotateLook", rotation=90)
    with pytest.raises(ValueError, match="InvalidArgument|invalid argument"):
        controller.step(action="MoveAhead", moveMagnitude="far")
    assert controller.step(action="Pass").metadata["lastActionSuccess"]


def test_per_step_render_flags(controller):
    controller.reset("FloorPlan1")
    e = controller.step(action="Pass", renderInstanceSegmentation=True, renderDepthImage=True)
    assert e.instance_segmentation_frame is not None and e.instance_segmentation_frame.shape == (64, 64, 3)
    assert e.depth_frame is not None and e.depth_frame.shape == (64, 64)
    assert e.metadata["colors"] and len(e.instance_masks.keys()) > 0
    e = controller.step(action="Pass")  # the flags hold for their own step only
    assert e.instance_segmentation_frame is None and e.depth_frame is None and e.metadata["colors"] is None


def test_openness(controller):
    e = controller.reset("FloorPlan1")
    fridge = next(o for o in e.metadata["objects"] if o["objectType"] == "Fridge")
    e = controller.step(action="OpenObject", objectId=fridge["objectId"], openness=0.5, forceAction=True)
    assert e.metadata["lastActionSuccess"], e.metadata["errorMessage"]
    o = e.get_object(fridge["objectId"])
    assert o["isOpen"] and o["openness"] == pytest.approx(0.5)
    with pytest.raises(ValueError, match="openness"):
        controller.step(action="OpenObject", objectId=fridge["objectId"], openness=1.5, forceAction=True)
    o = controller.step(action="CloseObject", objectId=fridge["objectId"], forceAction=True).get_object(fridge["objectId"])
    assert not o["isOpen"] and o["openness"] == 0.0


def test_distance_is_measured_from_the_agent(controller):
    meta = controller.reset("FloorPlan201").metadata
    agent = np.array([meta["agent"]["position"][a] for a in "xyz"])
    for o in meta["objects"][:10]:
        assert o["distance"] == pytest.approx(float(np.linalg.norm(np.array([o["position"][a] for a in "xyz"]) - agent)))


def test_blocked_move_wording_and_collided(controller):
    controller.reset("FloorPlan1")
    for _ in range(40):  # walk ahead until something stops the agent
        e = controller.step(action="MoveAhead")
        if not e.metadata["lastActionSuccess"]:
            break
    else:
        pytest.fail("40 steps ahead and nothing in the way")
    assert e.metadata["errorMessage"].endswith(" is blocking Agent 0 from moving 0")
    assert e.metadata["errorCode"] is None
    if e.metadata["collidedObjects"]:
        assert e.metadata["collided"]
    e = controller.step(action="Pass")
    assert not e.metadata["collided"] and e.metadata["collidedObjects"] == []


def test_alfred_settings_are_passed_explicitly_by_the_wrapper():
    init = {"action": "TeleportFull", "horizon": 30, "rotateOnTeleport": True, "rotation": 90, "x": 0.25, "y": 0.9, "z": 1.0}
    thor = episode.alfred_action(init)
    assert thor["standing"] is True and thor["forceAction"] is True and "rotateOnTeleport" not in thor
    put = episode.alfred_action({"action": "PutObject", "objectId": "Mug|1|2|3", "receptacleObjectId": "Sink|4|5|6",
                                 "forceAction": True, "placeStationary": True})
    assert put["objectId"] == "Sink|4|5|6" and "receptacleObjectId" not in put
    toggle = episode.alfred_action({"action": "ToggleObjectOn", "objectId": "Faucet|1|2|3", "forceVisible": True,
                                    "coordinateReceptacleObjectId": ["Sink", [0, 0, 0]]})
    assert set(toggle) == {"action", "objectId"}
    assert episode.alfred_action({"action": "LookDown", "forceAction": True})["degrees"] == 15
    for a in (thor, put, toggle):
        sim.check_arguments(a)  # THOR 5.0's argument lists accept the translated actions


def test_camera_height_and_look_step_differ_between_thor_and_alfred():
    thor = sim.House("FloorPlan1", 16, 16)
    h0 = thor.horizon
    thor.step(action="LookDown")
    assert thor.horizon == h0 + sim.THOR_LOOK_STEP and thor.camera_height == sim.THOR_CAMERA_HEIGHT
    assert math.isclose(thor.camera.fov, sim.THOR_FOV)
