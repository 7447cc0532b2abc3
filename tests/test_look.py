"""The house's two looks: plain frames exactly as before the varied look existed; the varied look's
shapes, materials, light and THOR's RandomizeMaterials / RandomizeLighting with THOR's argument checks."""
import hashlib
import math
import re

import numpy as np
import pytest
from house import episode, materials, sim
from house.config import DEV_ROOMS, UNSEEN_ROOMS, rooms

# sha256 (first 16 hex digits) of every RGB, depth and instance frame and the visible ids of plain_views,
# recorded from the renderer before the varied look was added (commit a4f2f52).
PLAIN_DIGESTS = {1: "d5f8352edfe7ce4d", 10: "b5d2fa9243151330", 25: "ba55a5c26eeaf177", 201: "9e0c83576920099d",
                 219: "fac0906a36709f4e", 305: "64a2c756a8a3975b", 316: "05a5074986a1995c", 404: "0ebd892100707355",
                 427: "22711d8cce9224f2"}
THOR_DIGESTS = {1: "977c055ad4339cef", 425: "9c7232301f756413"}  # THOR's own camera (90 degrees), 300x300


def plain_digest(room, size=96):
    """Four reachable cells x four headings x two horizons with ALFRED's camera."""
    house = sim.alfred_house(f"FloorPlan{room}", size=size, look="plain")
    h = hashlib.sha256()
    for x, z in house.reachable[np.linspace(0, len(house.reachable) - 1, 4).astype(int)]:
        for rotation in (0.0, 90.0, 180.0, 270.0):
            for horizon in (0.0, 30.0):
                e = house.step(action="TeleportFull", x=float(x), y=house.position[1], z=float(z), rotation=rotation,
                               horizon=horizon, standing=True)
                assert e.metadata["lastActionSuccess"], e.metadata["errorMessage"]
                for a in (e.frame, e.depth_frame, e.instance_segmentation_frame):
                    h.update(np.ascontiguousarray(a).tobytes())
                h.update(str(sorted(o["objectId"] for o in e.metadata["objects"] if o["visible"])).encode())
    return h.hexdigest()[:16]


def thor_digest(room, size=300):
    house = sim.House(f"FloorPlan{room}", size, size, look="plain")
    h = hashlib.sha256()
    for name in ("Pass", "RotateRight", "LookDown", "RotateRight", "LookDown"):
        e = house.step(action=name)
        for a in (e.frame, e.depth_frame, e.instance_segmentation_frame):
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


@pytest.mark.parametrize("room", sorted(PLAIN_DIGESTS))
def test_plain_frames_are_the_frames_of_before(room):
    assert plain_digest(room) == PLAIN_DIGESTS[room]


@pytest.mark.parametrize("room", sorted(THOR_DIGESTS))
def test_plain_frames_with_thor_camera_are_the_frames_of_before(room):
    assert thor_digest(room) == THOR_DIGESTS[room]


def test_varied_is_the_default_and_unknown_looks_are_refused():
    assert materials.DEFAULT_LOOK == "varied"
    assert sim.House("FloorPlan1", 8, 8).look == "varied"
    assert sim.alfred_house("FloorPlan1", size=8).look == "varied"
    assert episode.EpisodeEnv.__init__.__defaults__[-1] == "varied"
    with pytest.raises(ValueError, match="look must be one of"):
        sim.House("FloorPlan1", 8, 8, look="shiny")
    e = sim.House("FloorPlan1", 8, 8).step(action="Initialize", look="shiny")
    assert not e.metadata["lastActionSuccess"] and e.metadata["errorCode"] == "InvalidArgument"


# ---------------------------------------------------------------------------------------------
def aim_at(house, object_id, distance=0.8):
    """Stand on the reachable cell nearest `distance` metres from the object and look straight at it."""
    o = house.object(object_id)
    p = o["axisAlignedBoundingBox"]["center"]
    d = np.hypot(house.reachable[:, 0] - p["x"], house.reachable[:, 1] - p["z"])
    x, z = house.reachable[np.argmin(np.abs(d - distance))]
    eye_y = house.position[1] + house.camera_height
    rotation = math.degrees(math.atan2(p["x"] - x, p["z"] - z))
    horizon = math.degrees(math.atan2(eye_y - p["y"], float(np.hypot(p["x"] - x, p["z"] - z))))
    e = house.step(action="TeleportFull", x=float(x), y=house.position[1], z=float(z), rotation=rotation,
                   horizon=horizon, standing=True, forceAction=True)
    assert e.metadata["lastActionSuccess"], e.metadata["errorMessage"]
    return e


MUG = "Mug|-01.76|+00.90|-00.62"   # on FloorPlan1's counter


def mug_frames(look, hide=False):
    house = sim.alfred_house("FloorPlan1", size=160, look=look)
    if hide:   # what lies behind the mug: the same room without it
        house.object(MUG)["isPickedUp"] = True
        house.geometry.refresh()
    e = aim_at(house, MUG)
    k = [o["objectId"] for o in house.objects].index(MUG)
    _, index, _ = house.frames()
    return e, index == k


def test_a_mug_drawn_as_a_cylinder_leaves_its_box_corners_empty():
    plain, box = mug_frames("plain")
    varied, cylinder = mug_frames("varied")
    behind, _ = mug_frames("varied", hide=True)
    assert box.sum() > 200 and (cylinder & ~box).sum() == 0
    assert 0.55 < cylinder.sum() / box.sum() < 0.95           # a cylinder seen from above its rim: less than its box
    corners = box & ~cylinder
    assert corners.sum() > 20
    # At the box's corners the frames show what lies behind the mug, in RGB, depth and instances alike.
    for a, b in ((varied.frame, behind.frame), (varied.depth_frame, behind.depth_frame),
                 (varied.instance_segmentation_frame, behind.instance_segmentation_frame)):
        assert np.array_equal(a[corners], b[corners])
    assert (varied.depth_frame[corners] > plain.depth_frame[corners]).all()
    mug_colour = varied.object_id_to_color[MUG]
    assert (varied.instance_segmentation_frame[cylinder] == mug_colour).all()
    assert not (varied.instance_segmentation_frame[corners] == mug_colour).all(-1).any()
    # Inside the cylinder's pixels its surface lies in its box: never nearer than the box's faces.
    assert (varied.depth_frame[cylinder] >= plain.depth_frame[cylinder] - 1e-5).all()


def test_the_mask_protocol_and_visibility_follow_the_drawn_pixels():
    plain, box = mug_frames("plain")
    varied, cylinder = mug_frames("varied")
    assert episode.mask_target(plain, box & ~cylinder) == MUG   # the corners are the mug's in the plain frame ...
    assert episode.mask_target(varied, box & ~cylinder) != MUG  # ... and not in the varied one
    assert episode.mask_target(varied, cylinder) == MUG
    assert next(o for o in varied.metadata["objects"] if o["objectId"] == MUG)["visible"]


def test_small_objects_take_their_shapes():
    house = sim.alfred_house("FloorPlan1", size=32, look="varied")
    g = house.geometry
    shaped = {house.objects[k]["objectType"]: kind for k, kind in zip(g.shapes["id"], g.shapes["kind"])}
    assert shaped["Mug"] == 1 and shaped["Apple"] == 2
    assert "Cabinet" not in shaped and "CounterTop" not in shaped


# ---------------------------------------------------------------------------------------------
def frames(e):
    return e.frame.copy(), e.depth_frame.copy(), e.instance_segmentation_frame.copy()


def test_randomize_materials_changes_rgb_only_and_initialize_restores_the_room():
    house = sim.alfred_house("FloorPlan201", size=64, look="varied")
    house.step(action="LookDown", degrees=30)
    rgb, depth, seg = frames(house.step(action="Pass"))
    e = house.step(action="RandomizeMaterials")
    assert e.metadata["lastActionSuccess"], e.metadata["errorMessage"]
    assert e.metadata["actionReturn"]["useTrainMaterials"] is True and e.metadata["actionReturn"]["useValMaterials"] is False
    assert not np.array_equal(e.frame, rgb)
    assert np.array_equal(e.depth_frame, depth) and np.array_equal(e.instance_segmentation_frame, seg)
    e = house.step(action="Initialize")
    assert np.array_equal(e.frame, rgb)


def test_randomize_lighting_changes_rgb_only_and_reset_restores_the_room():
    house = sim.alfred_house("FloorPlan301", size=64, look="varied")
    house.step(action="LookDown", degrees=30)
    rgb, depth, seg = frames(house.step(action="Pass"))
    e = house.step(action="RandomizeLighting", brightness=[0.5, 0.6], synchronized=True)
    assert e.metadata["lastActionSuccess"], e.metadata["errorMessage"]
    assert e.frame.mean() < rgb.mean() - 10
    assert np.array_equal(e.depth_frame, depth) and np.array_equal(e.instance_segmentation_frame, seg)
    house.reset("FloorPlan301")
    house.step(action="LookDown", degrees=30)
    assert np.array_equal(house.step(action="Pass").frame, rgb)


def test_same_room_and_seed_render_the_same_frames_twice():
    def run():
        house = sim.alfred_house("FloorPlan10", size=64, look="varied")
        out = [frames(house.step(action="LookDown", degrees=15))]
        for action in ({"action": "RandomizeMaterials"}, {"action": "RotateRight", "degrees": 90},
                       {"action": "RandomizeLighting"}, {"action": "MoveAhead"}):
            out.append(frames(house.step(action)))
        return out
    for a, b in zip(run(), run()):
        for x, y in zip(a, b):
            assert np.array_equal(x, y)


def test_looks_differ_and_seeds_differ():
    a = sim.alfred_house("FloorPlan10", size=48, look="varied").step(action="Pass")
    b = sim.alfred_house("FloorPlan10", size=48, look="varied",
                         look_config=materials.LookConfig(seed=1)).step(action="Pass")
    c = sim.alfred_house("FloorPlan10", size=48, look="plain").step(action="Pass")
    assert not np.array_equal(a.frame, b.frame) and not np.array_equal(a.frame, c.frame)
    assert np.array_equal(a.depth_frame, b.depth_frame)


# ---------------------------------------------------------------------------------------------
# THOR's checks (https://ai2thor.allenai.org/ithor/documentation/objects/domain-randomization): a bad
# action fails with THOR's message and changes nothing, not even the next randomization. An argument THOR
# cannot take is InvalidArgument (the Controller raises ValueError); what THOR's action itself throws is
# a failed action (UnhandledException, returned by the Controller).
TYPE, THROWN = "InvalidArgument", "UnhandledException"
BAD_ACTIONS = [
    (1, {"action": "RandomizeMaterials", "useTrainMaterial": True}, TYPE, "invalid argument"),
    (1, {"action": "RandomizeMaterials", "useTrainMaterials": "yes"}, TYPE, "must be true, false or null"),
    (1, {"action": "RandomizeMaterials", "inRoomTypes": "Kitchen"}, TYPE, "must be a list of strings"),
    (1, {"action": "RandomizeMaterials", "useTrainMaterials": False}, THROWN,
     "cannot set useTrainMaterials=false inside of a train scene"),
    (5, {"action": "RandomizeMaterials", "useValMaterials": False}, THROWN,
     "cannot set useValMaterials=false inside of a val scene"),
    (9, {"action": "RandomizeMaterials", "useTestMaterials": False}, THROWN,
     "cannot set useTestMaterials=false inside of a test scene"),
    (1, {"action": "RandomizeMaterials", "inRoomTypes": []}, THROWN, "inRoomTypes must have a non-zero length"),
    (1, {"action": "RandomizeMaterials", "inRoomTypes": ["Garage"]}, THROWN, "unknown room type: Garage"),
    (1, {"action": "RandomizeMaterials", "inRoomTypes": ["Bedroom"]}, THROWN,
     'must include "kitchen" inside of a kitchen scene'),
    (1, {"action": "RandomizeLighting", "colour": True}, TYPE, "invalid argument"),
    (1, {"action": "RandomizeLighting", "brightness": 1.0}, TYPE, "must be a list of numbers"),
    (1, {"action": "RandomizeLighting", "synchronized": "no"}, TYPE, "must be true, false or null"),
    (1, {"action": "RandomizeLighting", "brightness": [-0.5, 1.0]}, THROWN, "Each brightness must be >= 0"),
    (1, {"action": "RandomizeLighting", "hue": [0.2, 1.5]}, THROWN, r"hue range must be in \[0:1\]"),
    (1, {"action": "RandomizeLighting", "saturation": [-0.1, 0.5]}, THROWN, r"saturation range must be in \[0:1\]"),
    (1, {"action": "RandomizeLighting", "brightness": [0.5, 1.0, 1.5]}, THROWN, "must each have 2 values"),
    (1, {"action": "RandomizeLighting", "randomizeColor": False, "hue": [0, 1]}, THROWN,
     "Cannot pass in randomizeColor=False"),
    (1, {"action": "RandomizeLighting", "brightness": [float("nan"), 1.0]}, TYPE, "must be a finite number"),
    (1, {"action": "RandomizeLighting", "hue": [0.0, float("inf")]}, TYPE, "must be a finite number"),
]


@pytest.mark.parametrize("room, action, code, message", BAD_ACTIONS)
def test_thor_argument_checks_fail_the_event_and_change_nothing(room, action, code, message):
    def house():
        h = sim.alfred_house(f"FloorPlan{room}", size=32, look="varied")
        h.step(action="LookDown", degrees=30)
        return h
    clean, checked = house(), house()
    before = checked.step(action="Pass").frame.copy()
    e = checked.step(dict(action))
    assert not e.metadata["lastActionSuccess"] and e.metadata["errorCode"] == code
    assert re.search(message, e.metadata["errorMessage"]), e.metadata["errorMessage"]
    assert np.array_equal(e.frame, before)
    for follow in ({"action": action["action"]}, {"action": "Pass"}):   # the failed call drew nothing
        assert np.array_equal(checked.step(dict(follow)).frame, clean.step(dict(follow)).frame)


def test_randomize_needs_the_varied_look_and_the_controller_takes_the_look_key():
    e = sim.House("FloorPlan1", 8, 8, look="plain").step(action="RandomizeMaterials")
    assert not e.metadata["lastActionSuccess"] and "plain look" in e.metadata["errorMessage"]
    from house.controller import house_controller
    c = house_controller(scene="FloorPlan1", width=48, height=48, renderDepthImage=True,
                         renderInstanceSegmentation=True, look="varied")
    try:
        varied = c.step(action="Pass").frame.copy()
        e = c.step(action="RandomizeMaterials", useTrainMaterials=False)   # THOR returns this failure ...
        assert not e.metadata["lastActionSuccess"] and "cannot set useTrainMaterials=false" in e.metadata["errorMessage"]
        with pytest.raises(ValueError, match="must be true, false or null"):   # ... and raises for this one
            c.step(action="RandomizeMaterials", useTrainMaterials="no")
        assert c.step(action="RandomizeMaterials").metadata["lastActionSuccess"]
        assert np.array_equal(c.reset("FloorPlan1").frame, varied)   # reset: the room's own draw again
        plain = c.reset("FloorPlan1", look="plain").frame
        assert np.array_equal(plain, sim.House("FloorPlan1", 48, 48, look="plain").step(action="Pass").frame)
    finally:
        c.stop()


# ---------------------------------------------------------------------------------------------
VARYING = ("Wall", "Floor", "Cabinet", "CounterTop", "DiningTable", "Sofa", "Bed", "Mug", "Cup", "Bowl", "Plate",
           "Pot", "Pan", "Towel", "Book", "Vase")


def test_palettes_share_materials_and_hold_every_set():
    for t in VARYING:
        assert len(materials.palette(t)) >= 4, t
    for t in set(materials.TYPE_FAMILIES) | {"SomethingElse"}:
        assert {materials.MATERIALS[i].set for i in materials.palette(t)} == set(materials.SETS), t
    assert set(materials.palette("Mug")) & set(materials.palette("Plate"))
    assert set(materials.palette("Cabinet")) & set(materials.palette("Drawer")) & set(materials.palette("DiningTable"))


def test_dev_and_unseen_rooms_wear_no_training_material():
    for room in DEV_ROOMS + UNSEEN_ROOMS + tuple(rooms("training")[:6]):
        house = sim.alfred_house(f"FloorPlan{room}", size=8, look="varied")
        worn = {materials.MATERIALS[i].set for i in house.geometry.material}
        assert worn == {"val" if room in DEV_ROOMS else "test" if room in UNSEEN_ROOMS else "train"}, room


@pytest.mark.slow
def test_colour_lookup_reads_the_plain_look_and_not_the_varied_one():
    import eval as evaluation
    scores = {look: evaluation.eval_colour_lookup("dev", 12, 0, look, n_train=24)["colour_lookup"]
              for look in ("plain", "varied")}
    assert scores["plain"]["pixel_accuracy"] > 0.7
    assert scores["varied"]["pixel_accuracy"] < scores["plain"]["pixel_accuracy"] - 0.2
    assert scores["varied"]["miou"] < 0.15


def test_colour_lookup_row_is_computed_from_the_frames(monkeypatch, capsys):
    """The colour-lookup row of --perception comes from the frames it is shown, never from a stored figure:
    frames whose colour names their type score 100, the same frames with one colour for every type score
    what guessing the commonest type does."""
    from house import reports, scoring
    from house.samples import PerceptionFrame

    def frames(colours):
        def make(split, n, seed, look="plain"):
            entity = np.repeat(np.arange(4, dtype=np.int32), 4).reshape(4, 4)
            for _ in range(n):
                rgb = np.asarray(colours, np.uint8)[entity]
                yield PerceptionFrame(rgb, np.ones((4, 4), np.float32), entity, ["Mug", "Cup", "Floor", "Wall"],
                                      np.arange(4), 1)
        return make
    monkeypatch.setattr(scoring, "perception_frames", frames([[255, 0, 0], [0, 255, 0], [0, 0, 255], [9, 9, 9]]))
    told = scoring.eval_colour_lookup("dev", 3, 0, "varied", n_train=3)
    monkeypatch.setattr(scoring, "perception_frames", frames([[90, 90, 90]] * 4))
    blind = scoring.eval_colour_lookup("dev", 3, 0, "varied", n_train=3)
    assert told["colour_lookup"]["miou"] == 1.0 and blind["colour_lookup"]["miou"] == pytest.approx(0.25 / 4)
    segmentation = {"frames": 3, "split": "dev", "per_class_iou": {"Mug": 0.5}, "instances": 4, "miou": 0.5,
                    "miou_small": 0.4, "instance_recall": 0.3,
                    "jitter": {"miou": 0.2, "miou_small": 0.1, "instance_recall": 0.1}}
    capsys.readouterr()
    reports.print_perception_report({**blind, "segmentation": segmentation})
    lines = capsys.readouterr().out.splitlines()
    assert lines[2].startswith("colour lookup") and "6.25%" in lines[2] and lines[3].startswith("U-Net ")


def test_a_checkpoint_of_another_look_is_named_in_one_line(tmp_path):
    """A checkpoint records the look it was trained on (one from before the key: plain); a run on the other
    look says so in one line, and says nothing when they agree."""
    import torch
    from house.cli import look_mismatch
    from eval import CHECKPOINTS
    shipped = CHECKPOINTS / "seg.pt"
    varied = tmp_path / "seg.pt"
    torch.save({"model": {"w": torch.ones(1)}, "look": "varied"}, varied)
    assert look_mismatch(varied, "varied") == ""
    line = look_mismatch(varied, "plain")
    assert str(varied) in line and "the varied look" in line and "the plain one" in line and "\n" not in line
    trained = torch.load(shipped, map_location="cpu", weights_only=True).get("look", "plain")
    assert look_mismatch(shipped, trained) == "" and str(shipped) in look_mismatch(
        shipped, "plain" if trained == "varied" else "varied")
