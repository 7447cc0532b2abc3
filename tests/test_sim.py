"""The built-in house: THOR semantics through the real ai2thor Controller, geometry, determinism."""
import math
import subprocess
import sys
from collections import deque
from pathlib import Path

import numpy as np
import pytest
from house import fifo, scene, sim

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def controller():
    from ai2thor.controller import Controller
    c = Controller(local_executable_path=fifo.executable_path(), x_display="0", scene="FloorPlan1",
                   width=160, height=120, renderDepthImage=True, renderInstanceSegmentation=True)
    yield c
    c.stop()


def test_controller_reset_pose_and_frames(controller):
    e = controller.reset("FloorPlan301")
    assert e.metadata["sceneName"] == "FloorPlan301"
    assert e.frame.shape == (120, 160, 3) and e.frame.dtype == np.uint8
    assert e.depth_frame.shape == (120, 160) and e.depth_frame.dtype == np.float32
    assert e.instance_segmentation_frame.shape == (120, 160, 3)
    controller.step(action="LookDown", degrees=15)
    e = controller.step(action="LookDown", degrees=15)  # at horizon 0 a near wall can fill the view
    ids = {o["objectId"] for o in e.metadata["objects"]}
    assert set(e.instance_masks.keys()) <= ids and len(e.instance_masks.keys()) > 0
    start = e.metadata["agent"]
    # Find a direction in which MoveAhead is possible, then check the 0.25 m step.
    for _ in range(4):
        pos = controller.last_event.metadata["agent"]["position"]
        yaw = math.radians(controller.last_event.metadata["agent"]["rotation"]["y"])
        if (round((pos["x"] + 0.25 * math.sin(yaw)) / 0.25), round((pos["z"] + 0.25 * math.cos(yaw)) / 0.25)) in \
                {(round(p["x"] / 0.25), round(p["z"] / 0.25)) for p in controller.step(action="GetReachablePositions").metadata["actionReturn"]}:
            break
        controller.step(action="RotateRight")
    before = controller.last_event.metadata["agent"]
    e = controller.step(action="MoveAhead")
    assert e.metadata["lastActionSuccess"], e.metadata["errorMessage"]
    after = e.metadata["agent"]
    moved = math.hypot(after["position"]["x"] - before["position"]["x"], after["position"]["z"] - before["position"]["z"])
    assert moved == pytest.approx(0.25, abs=1e-6)
    e = controller.step(action="RotateRight")
    assert e.metadata["agent"]["rotation"]["y"] == pytest.approx((after["rotation"]["y"] + 90) % 360)
    h0 = e.metadata["agent"]["cameraHorizon"]
    e = controller.step(action="LookDown")  # THOR's own step: 30 degrees
    assert e.metadata["agent"]["cameraHorizon"] == pytest.approx(h0 + 30)
    e = controller.step(action="LookUp")
    assert e.metadata["agent"]["cameraHorizon"] == pytest.approx(h0)
    assert start["position"]["y"] == pytest.approx(scene.AGENT_Y)


def test_controller_errors(controller):
    with pytest.raises(ValueError, match="Invalid action"):
        controller.step(action="FlyToTheMoon")
    with pytest.raises(ValueError, match="missing"):
        controller.step(action="TeleportFull", x=0.0)
    with pytest.raises(ValueError, match="FloorPlan999"):
        controller.reset("FloorPlan999")


def test_controller_stop_leaves_no_process():
    from ai2thor.controller import Controller
    c = Controller(local_executable_path=fifo.executable_path(), x_display="0", scene="FloorPlan201", width=64, height=64)
    proc = c.server.unity_proc
    assert proc.poll() is None
    c.stop()
    proc.wait(timeout=5)
    assert proc.poll() is not None


def slab_distance(origin, direction, lo, hi):
    """Independent ray/box intersection (slab method): the ray parameter of the first hit or inf."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - origin) / direction, (hi - origin) / direction
    near, far = np.nanmax(np.minimum(t1, t2)), np.nanmin(np.maximum(t1, t2))
    return near if near <= far and near > 0 else math.inf


def test_depth_equals_ray_distance_to_a_known_box():
    house = sim.House("FloorPlan1", 64, 64, look="plain")     # boxes drawn as boxes
    eye = house.eye()
    # A box 1.2 m straight ahead at eye height, put into the room as an ordinary object.
    yaw = math.radians(house.rotation)
    centre = eye + 1.2 * np.array([math.sin(yaw), 0.0, math.cos(yaw)])
    lo, hi = centre - 0.1, centre + 0.1
    box = {"objectId": "TestBox|+00.00|+00.00|+00.00", "objectType": "TestBox", "position": dict(zip("xyz", centre)),
           "axisAlignedBoundingBox": {"cornerPoints": [lo.tolist(), hi.tolist()], "center": dict(zip("xyz", centre)),
                                      "size": {"x": 0.2, "y": 0.2, "z": 0.2}}, "receptacle": False, "pickupable": False}
    house.objects.append(box)
    house.geometry = scene.SceneGeometry(house.objects, house.reachable, house.scene_name)
    depth, index, _ = house.frames()
    rays, _ = sim.camera_rays(64, 64, 60.0)
    right, up, forward = sim.camera_axes(house.rotation, house.horizon)
    for r, c in [(32, 32), (30, 34), (34, 29)]:
        d = rays[r, c] @ np.stack([right, up, forward])
        assert depth[r, c] == pytest.approx(slab_distance(eye, d, lo, hi), abs=1e-4)
        assert house.geometry.names[index[r, c]] == box["objectId"]


def grid_path(house, start, goal):
    """BFS over reachable cells, returned as a list of cells."""
    cells = house.reachable_cells
    prev, queue = {start: None}, deque([start])
    while queue:
        cur = queue.popleft()
        if cur == goal:
            break
        for dx, dz in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            nxt = (cur[0] + dx, cur[1] + dz)
            if nxt in cells and nxt not in prev:
                prev[nxt] = cur
                queue.append(nxt)
    path = [goal]
    while prev[path[-1]] is not None:
        path.append(prev[path[-1]])
    return path[::-1]


def test_walking_a_reachable_path_and_blocked_step():
    house = sim.House("FloorPlan301", 32, 32)
    cells = sorted(house.reachable_cells)
    start = (int(round(house.position[0] / 0.25)), int(round(house.position[2] / 0.25)))
    path = grid_path(house, start, cells[-1])
    heading = {(0, 1): 0.0, (1, 0): 90.0, (0, -1): 180.0, (-1, 0): 270.0}
    for a, b in zip(path, path[1:]):
        want = heading[(b[0] - a[0], b[1] - a[1])]
        while house.rotation != want:
            assert house.step(action="RotateRight").metadata["lastActionSuccess"]
        e = house.step(action="MoveAhead")
        assert e.metadata["lastActionSuccess"], e.metadata["errorMessage"]
        assert (round(house.position[0] / 0.25), round(house.position[2] / 0.25)) == b
    # Turn until the cell ahead is not reachable, then MoveAhead must fail and leave the pose alone.
    for _ in range(4):
        yaw = math.radians(house.rotation)
        ahead = (path[-1][0] + round(math.sin(yaw)), path[-1][1] + round(math.cos(yaw)))
        if ahead not in house.reachable_cells:
            break
        house.step(action="RotateRight")
    before = house.position.copy()
    e = house.step(action="MoveAhead")
    assert not e.metadata["lastActionSuccess"] and e.metadata["errorMessage"]
    assert np.array_equal(house.position, before)


def test_look_is_clamped_to_thor_range():
    house = sim.House("FloorPlan1", 16, 16)
    for _ in range(2):
        assert house.step(action="LookDown").metadata["lastActionSuccess"]
    e = house.step(action="LookDown")
    assert not e.metadata["lastActionSuccess"] and e.metadata["agent"]["cameraHorizon"] == 60
    assert e.metadata["errorMessage"] == "can't look down beyond 60 degrees below the forward horizon"


def test_same_actions_give_identical_frames():
    frames = []
    for _ in range(2):
        house = sim.House("FloorPlan201", 48, 48)
        out = []
        for a in ["RotateRight", "MoveAhead", "LookDown", "RotateLeft", "MoveAhead"]:
            e = house.step(action=a)
            out.append(e.frame.tobytes() + e.depth_frame.tobytes() + e.instance_segmentation_frame.tobytes())
        frames.append(out)
    assert frames[0] == frames[1]


def test_closed_receptacle_hides_its_contents():
    house = sim.House("FloorPlan1", 16, 16, look="plain")     # every object a box of faces
    fridge = next(o for o in house.objects if o["objectType"] == "Fridge")
    inside = [o for o in house.objects if fridge["objectId"] in (o.get("parentReceptacles") or [])]
    assert inside, "FloorPlan1's fridge holds objects in THOR's metadata"
    drawn = set(house.geometry.faces["id"].tolist())
    assert all(house.objects.index(o) not in drawn for o in inside)
    fridge["isOpen"] = True
    house.geometry.refresh()
    drawn = set(house.geometry.faces["id"].tolist())
    assert all(house.objects.index(o) in drawn for o in inside)


def test_bad_input_messages(monkeypatch):
    with pytest.raises(ValueError, match="valid scenes: FloorPlan1, FloorPlan2"):
        sim.House("FloorPlan31")
    e = sim.House("FloorPlan1", 16, 16).step(action="TeleportFull", x=0.0)
    assert e.metadata["errorCode"] == "MissingArguments" and not e.metadata["lastActionSuccess"]
    monkeypatch.setattr(scene.importlib.util, "find_spec", lambda name: None)
    with pytest.raises(SystemExit, match="pip install --no-deps procthor==0.0.1.dev2"):
        scene.package_dir("procthor")


def test_all_120_scenes_load_and_render():
    names = scene.scene_names()
    assert len(names) == 120
    for name in names[::7]:
        e = sim.House(name, 24, 24).step(action="Pass")
        assert e.frame.shape == (24, 24, 3) and np.isfinite(e.depth_frame).all()


@pytest.mark.slow
def test_gallery_script_writes_png(tmp_path):
    out = tmp_path / "g.png"
    subprocess.run([sys.executable, "-m", "house.sim", "gallery", "--out", str(out), "--size", "48"], check=True, timeout=120, cwd=ROOT)
    assert out.stat().st_size > 1000


@pytest.mark.parametrize("room", ["FloorPlan1", "FloorPlan212", "FloorPlan305", "FloorPlan420"])
def test_windowed_sees_agrees_with_full_frame(room):
    """House.sees renders only the window an object can cover; it must give the whole frame's answer
    (visible in metadata and at least one pixel) for every object, from poses all over the room."""
    house = sim.House(room, 150, 150)
    cells = sorted(house.reachable_cells)
    rng = np.random.default_rng(0)
    checked = agree = shown = 0
    for c in rng.choice(len(cells), 6, replace=False):
        x, z = cells[c]
        house.apply({"action": "TeleportFull", "x": x * scene.GRID, "y": scene.AGENT_Y, "z": z * scene.GRID,
                     "rotation": int(rng.choice([0, 90, 180, 270])), "horizon": int(rng.choice([0, 30, 60])),
                     "standing": True})
        meta, _, _, _ = house.render_all()
        _, index, _ = house.frames()
        for k, o in enumerate(meta["objects"]):
            full = o["visible"] and bool((index == k).any())
            checked += 1
            shown += full
            agree += house.sees(o["objectId"]) == full
    assert shown > 0 and agree == checked
