"""The built-in house: AI2-THOR's 120 iTHOR rooms as boxes (drawn by renderer.py), THOR's action
semantics; house/fifo.py serves it to the unmodified `ai2thor.controller.Controller` over THOR's own
FIFO protocol (docs/DESIGN.md, "AI2-THOR and ALFRED facts the code matches").

Why: Unity AI2-THOR cannot be downloaded on a laptop without an X server. The agent talks to this
house through `controller.step(dict) -> ai2thor.server.Event`, exactly as it talks to Unity THOR.

Three ways in:
    House("FloorPlan1").step({"action": "MoveAhead"})          # in-process, returns an Event
    Controller(local_executable_path=fifo.executable_path(), x_display="0", scene="FloorPlan1")
    python -m house.fifo                                         # what the Controller launches
"""
import argparse
import math
import sys
from functools import lru_cache

import numpy as np

from house import materials, varied
from house.alfred import set_object_poses, set_object_toggles, set_state_of_all_objects
from house.arguments import (ActionError, check_horizon, cs, look_step, number, openness_of, vector3,
                             yaw_of)
from house.cli import add_debug_flag, atomic_write, check_output_path, cli_errors, positive_int
from house.config import ALFRED_CAMERA, room_number
from house.materials import DEFAULT_LOOK, LookConfig, MaterialDraw
from house.openings import opened_box
from house.renderer import FAR, NEAR, Camera, box_faces, camera_axes, camera_rays, face_rects, render, shade, visibility_depth
from house.scene import (AGENT_Y, CLOSING_TYPES, GRID, HORIZON_RANGE, ROTATE_STEP, VISIBILITY_DISTANCE,
                         SceneGeometry, aabb, attach, carry, contents, detach, fits, grid_reach, nearest_of_type,
                         normalize_scene, place_spot, reachable_positions, scene_objects, seen_points,
                         slice_pieces, surface_below)

MAX_PIXELS = 4096  # the largest frame side ChangeResolution and the server accept

# THOR 5.0's defaults for its default (standing) agent; ALFRED's own settings are in house/config.py.
THOR_FOV = 90.0            # Controller(fieldOfView=90)
THOR_CAMERA_HEIGHT = 0.675 # the standing camera's height above the agent position (SetAgentMode "default")
THOR_LOOK_STEP = 30.0      # LookUp / LookDown without degrees
AGENT_RADIUS = 0.2         # the default agent's capsule radius: what a blocked move reports running into

# Flags any action may carry to render that one step's image differently (THOR reads them per step).
STEP_RENDER_FLAGS = ("renderDepthImage", "renderInstanceSegmentation", "renderObjectImage")
# Arguments every action may carry: the Controller's bookkeeping and the per-step render flags.
COMMON_ARGUMENTS = {"action", "sequenceId", "renderImage", "agentId", "renderSemanticSegmentation",
                    "renderClassImage", "renderNormalsImage", "renderFlowImage", *STEP_RENDER_FLAGS}
_MOVE = {"moveMagnitude", "forceAction", "manualInteract", "allowAgentsToIntersect"}
_TURN = {"degrees", "forceAction", "manualInteract"}
_TELEPORT = {"x", "y", "z", "position", "rotation", "horizon", "standing", "forceAction"}
_TOUCH = {"objectId", "forceAction", "x", "y"}
_DROP = {"forceAction", "autoSimulation"}
# THOR 5.0's arguments per action; anything else is rejected as THOR's dispatcher rejects it
# (errorCode InvalidArgument: a ValueError from the Controller). None: any (Initialize).
ARGUMENTS = {
    "MoveAhead": _MOVE, "MoveBack": _MOVE, "MoveLeft": _MOVE, "MoveRight": _MOVE,
    "RotateLeft": _TURN, "RotateRight": _TURN, "LookUp": _TURN, "LookDown": _TURN,
    "RotateLook": {"rotation", "horizon"}, "TeleportFull": _TELEPORT, "Teleport": _TELEPORT,
    "GetReachablePositions": {"maxStepCount", "directionsRelativeAgent", "gridSize"},
    "Pass": set(), "Done": set(), "NoOp": set(), "Stop": set(),
    "PickupObject": _TOUCH | {"manualInteract"},
    "PutObject": _TOUCH | {"placeStationary", "randomSeed", "putNearXY"},
    "OpenObject": _TOUCH | {"openness", "moveMagnitude"}, "CloseObject": _TOUCH,
    "DropHeldObject": _DROP, "DropHandObject": _DROP,  # DropHandObject: THOR 5.0's deprecated name
    "SetObjectFilter": {"objectIds"}, "ResetObjectFilter": set(),
    "ToggleObjectOn": _TOUCH, "ToggleObjectOff": _TOUCH, "SliceObject": _TOUCH,
    "SetObjectPoses": {"objectPoses", "placeStationary", "receptacleHints", "planObjectIds"},
    "SetObjectToggles": {"objectToggles"}, "SetStateOfAllObjects": {"StateChange", "forceAction"},
    "Initialize": None, "ChangeResolution": {"x", "y"},
    "RandomizeMaterials": {"useTrainMaterials", "useValMaterials", "useTestMaterials", "inRoomTypes"},
    "RandomizeLighting": {"brightness", "randomizeColor", "hue", "saturation", "synchronized"},
    "ResetMaterials": set(), "ResetLighting": set(),
}


def check_arguments(action):
    """THOR's dispatcher: an unknown action is InvalidAction, an unknown argument InvalidArgument."""
    name = action["action"]
    if name not in ARGUMENTS:
        raise ActionError(f"Invalid action: {name}", "InvalidAction")
    allowed = ARGUMENTS[name]
    unknown = sorted(set(action) - COMMON_ARGUMENTS - allowed) if allowed is not None else []
    if unknown:
        raise ActionError(f"{name}: invalid argument(s) {', '.join(unknown)}; its arguments are "
                          f"{', '.join(sorted(allowed)) or 'none'}", "InvalidArgument")


def require(action, *names):
    missing = [n for n in names if n not in action]
    if missing:
        raise ActionError(f"action: {action['action']} is missing the following arguments: {','.join(missing)}",
                          "MissingArguments")


def non_finite(value, key=""):
    """The (dotted) name of the first NaN or infinite number in an action's arguments, or None."""
    if isinstance(value, float) and not math.isfinite(value):
        return key or "value"
    if isinstance(value, dict):
        return next((k for name, v in value.items() if (k := non_finite(v, f"{key}.{name}" if key else str(name)))), None)
    if isinstance(value, (list, tuple)):
        return next((k for i, v in enumerate(value) if (k := non_finite(v, f"{key}[{i}]"))), None)
    return None


def check_camera(width, height, fov):
    """THOR's limits on a resolution and a field of view (positive pixels, fov in (0, 180))."""
    if not (isinstance(width, int) and isinstance(height, int) and 0 < width <= MAX_PIXELS and 0 < height <= MAX_PIXELS):
        raise ActionError(f"resolution must be whole numbers of pixels in [1, {MAX_PIXELS}], got {width!r} x {height!r}",
                          "InvalidArgument")
    if not 0 < fov < 180:
        raise ActionError(f"fov must be set to (0, 180) noninclusive, got {fov!r}", "InvalidArgument")


def whole(value, name):
    """An integer argument: ints, and floats with no fraction (JSON may carry 300 as 300.0)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value):
        raise ActionError(f"{name} must be a whole number, got {value!r}", "InvalidArgument")
    return int(value)


class House:
    """One room of the built-in house. `step(dict)` returns a real `ai2thor.server.Event`.

    Defaults are THOR 5.0's (90 degree field of view, the standing camera 0.675 m above the agent,
    30 degree look steps, 90 degree turns); ALFRED's settings are passed explicitly by its episode
    wrapper (house/episode.py, house/config.py). The in-process house renders depth and instances
    unless told not to; over the Controller, THOR's Initialize flags decide.

    `look`: "plain" (one colour per type, boxes) or "varied" (materials, textures, light and shapes:
    varied.py, with `look_config`'s settings); Initialize may switch it with its `look` key."""

    def __init__(self, scene="FloorPlan1", width=300, height=300, fov=THOR_FOV, objects=None,
                 render_depth=True, render_instance=True, receptacle_objects=None, camera_height=THOR_CAMERA_HEIGHT,
                 look=DEFAULT_LOOK, look_config=LookConfig()):
        self.look, self.look_config = materials.check_look(look), look_config
        self.camera = Camera(width, height, fov)
        # Which object types each receptacle type accepts ({receptacle type: types}); None (the default,
        # and what the episode wrapper uses) lets any receptacle take any pickupable object that fits, as
        # THOR does: ALFRED's lists constrain its task sampler, not THOR's PutObject.
        self.receptacle_objects = receptacle_objects
        self.render_depth, self.render_instance = render_depth, render_instance
        self.camera_height = camera_height
        self.visibility_distance = VISIBILITY_DISTANCE
        self.actions = {
            "MoveAhead": self.move, "MoveBack": self.move, "MoveLeft": self.move, "MoveRight": self.move,
            "RotateLeft": self.rotate, "RotateRight": self.rotate, "LookUp": self.tilt, "LookDown": self.tilt,
            "RotateLook": self.rotate_look, "TeleportFull": self.teleport, "Teleport": self.teleport,
            "GetReachablePositions": self.get_reachable, "Pass": self.noop, "Done": self.noop, "NoOp": self.noop,
            "Stop": self.noop, "PickupObject": self.pickup, "PutObject": self.put, "OpenObject": self.open_close,
            "CloseObject": self.open_close, "ToggleObjectOn": self.toggle, "ToggleObjectOff": self.toggle,
            "SliceObject": self.slice, "DropHeldObject": self.drop, "DropHandObject": self.drop,
            "SetObjectFilter": self.set_object_filter, "ResetObjectFilter": self.reset_object_filter,
            "SetObjectPoses": self.set_object_poses,
            "SetObjectToggles": self.set_object_toggles, "SetStateOfAllObjects": self.set_state_of_all_objects,
            "RandomizeMaterials": self.randomize_materials, "RandomizeLighting": self.randomize_lighting,
            "ResetMaterials": self.reset_materials, "ResetLighting": self.reset_lighting,
        }
        self.reset(scene, objects)

    # -- state ---------------------------------------------------------------------------------
    def reset(self, scene, objects=None):
        """Load a room; `objects` (THOR metadata dicts) replaces its objects, e.g. an ALFRED episode's.
        Nothing is rendered here: the next `step` or `event()` renders the first frame."""
        name = normalize_scene(scene)  # raises before anything changes: a bad scene keeps the old room
        self.scene_name = name
        self.objects = scene_objects(self.scene_name) if objects is None else objects
        self.reachable = reachable_positions(self.scene_name)
        self.reachable_cells = {(int(round(x / GRID)), int(round(z / GRID))) for x, z in self.reachable}
        self.restore_look()
        self.geometry = self.new_geometry()
        start = self.reachable[np.argmin(((self.reachable - self.reachable.mean(0)) ** 2).sum(1))]
        self.position = np.array([start[0], AGENT_Y, start[1]])
        self.rotation, self.horizon = 0.0, 0.0
        self.held = None
        self.visible_ids = None  # what the last rendered frame shows; None: nothing rendered yet
        self.collided = []       # objectIds the last move ran into
        self.step_render = {}    # per-step render flags of the last action (THOR: for that step only)
        self.object_filter = None  # SetObjectFilter's objectIds: the only objects the metadata lists
        self._last = ("Reset", True, "", None, None)

    @property
    def last_success(self):
        """Whether the last action succeeded (without rendering a frame)."""
        return self._last[1]

    def eye(self):
        return self.position + [0.0, self.camera_height, 0.0]

    def is_reachable(self, x, z):
        """A position the agent can walk to: on the 0.25 m grid and in a reachable cell."""
        cell = (int(round(x / GRID)), int(round(z / GRID)))
        on_grid = abs(x - cell[0] * GRID) < 1e-3 and abs(z - cell[1] * GRID) < 1e-3
        return on_grid and cell in self.reachable_cells

    def blocker(self, x, z):
        """The object (metadata dict) whose footprint, grown by THOR's agent radius, holds (x, z) at the
        agent's body height, nearest first; None when nothing does (the edge of the walkable floor)."""
        best, best_gap = None, math.inf
        for o in self.objects:
            if o.get("pickupable") or o["objectType"] == "Floor":
                continue
            lo, hi = aabb(o)
            if hi[1] < self.position[1] - 0.75 or lo[1] > self.position[1] + 0.9:
                continue
            gap = math.hypot(max(lo[0] - x, 0.0, x - hi[0]), max(lo[2] - z, 0.0, z - hi[2]))
            if gap <= AGENT_RADIUS and gap < best_gap:
                best, best_gap = o, gap
        return best

    # -- navigation actions (THOR semantics) ---------------------------------------------------
    def move(self, action):
        magnitude = number(action, "moveMagnitude", GRID)
        if magnitude <= 0:  # THOR 5.0: InvalidOperationException, a failed action (no errorCode)
            raise ActionError("moveMagnitude must be > 0")
        turn = {"MoveAhead": 0.0, "MoveRight": 90.0, "MoveBack": 180.0, "MoveLeft": 270.0}[action["action"]]
        yaw = math.radians(self.rotation + turn)
        x = round(self.position[0] + magnitude * math.sin(yaw), 4)
        z = round(self.position[2] + magnitude * math.cos(yaw), 4)
        if not self.is_reachable(x, z):
            hit = self.blocker(x, z)
            self.collided = [hit["objectId"]] if hit else []
            name = hit.get("name", hit["objectId"]) if hit else "Wall"
            raise ActionError(f"{name} is blocking Agent 0 from moving {int(turn)}")
        self.position[0], self.position[2] = x, z

    def rotate(self, action):
        step = number(action, "degrees", ROTATE_STEP)
        if step == 0:  # THOR 5.0's RotateRight / RotateLeft (sic)
            raise ActionError("Cannot rotate by 0 degrees as this previously defaulted to rotating by a diferent amount.")
        self.rotation = (self.rotation + (step if action["action"] == "RotateRight" else -step)) % 360.0

    def tilt(self, action):
        step = look_step(action, THOR_LOOK_STEP)
        new = self.horizon + (step if action["action"] == "LookDown" else -step)
        # THOR 5.0 sets errorCode LookDownCantExceedMin at either end of the range (PhysicsRemoteFPSAgentController)
        if new < HORIZON_RANGE[0] - 1e-3:
            raise ActionError(f"can't look up beyond {-HORIZON_RANGE[0]:g} degrees above the forward horizon",
                              "LookDownCantExceedMin")
        if new > HORIZON_RANGE[1] + 1e-3:
            raise ActionError(f"can't look down beyond {HORIZON_RANGE[1]:g} degrees below the forward horizon",
                              "LookDownCantExceedMin")
        self.horizon = new

    def rotate_look(self, action):
        """THOR's RotateLook: the absolute heading `rotation` and camera `horizon` at once. THOR itself
        does not check the horizon (Unity wraps the angle); the house keeps it in THOR's camera range."""
        require(action, "rotation", "horizon")
        rotation = yaw_of(action, self.rotation)
        horizon = number(action, "horizon")
        check_horizon(horizon)
        self.rotation, self.horizon = rotation, horizon

    def teleport(self, action):
        """TeleportFull needs a position (x, y, z or `position`), rotation and horizon, as THOR 5.0 does
        (THOR 5.0 also requires `standing`; the house, whose agent only stands, takes True when it is
        absent, so callers written for ALFRED's THOR 2.1 keep working); Teleport keeps whatever it is not
        given. Without forceAction THOR checks the pose (check_teleport) and lets the agent fall to the
        floor; with it the agent goes exactly where it is sent, y included (over the floor, for the house)."""
        name = action["action"]
        position = action.get("position")
        if name == "TeleportFull":
            if position is None:
                require(action, "x", "y", "z")
            require(action, "rotation", "horizon")
        if position is not None and not isinstance(position, dict):
            raise ActionError(f"{name}: position must be a dict with x, y, z", "InvalidArgument")
        position = dict(zip("xyz", map(float, self.position)), **(position or {}))
        x, y, z = (number(action, a, number(action, a, None, position)) for a in "xyz")
        rotation = yaw_of(action, self.rotation)
        horizon = number(action, "horizon", self.horizon)
        if action.get("standing") is False:
            raise ActionError(f"{name}: the house's agent only stands (standing=False is not modelled)")
        if action.get("forceAction"):
            lo, hi = self.geometry.floor_lo, self.geometry.floor_hi
            if not (lo[0] <= x <= hi[0] and lo[2] <= z <= hi[2]):
                raise ActionError(f"{name} failed: ({x:.2f}, {z:.2f}) is outside the room")
        else:
            self.check_teleport(action, x, y, z, horizon)
            y = AGENT_Y  # THOR: the agent falls onto the floor, to its standing height
        self.position = np.array([x, y, z])
        self.rotation, self.horizon = rotation, horizon

    def check_teleport(self, action, x, y, z, horizon):
        """THOR 5.0's checks of a teleport without forceAction, in its order (BaseFPSAgentController.
        teleportFull, then assertTeleportedNearGround): pitch and roll, horizon, scene bounds, the 0.25 m
        grid (THOR's default snapToGrid), the agent's capsule against objects and walls, the fall to the floor."""
        rotation = action.get("rotation")
        if isinstance(rotation, dict) and max(abs(number(action, a, 0.0, rotation)) for a in "xz") >= 1e-2:
            raise ActionError("No agents currently can change in pitch or roll. So, you must set rotation(x=0, y=yaw, "
                              f"z=0). You gave {vector3(rotation)}.")
        check_horizon(horizon)
        lo, hi = self.geometry.floor_lo, self.geometry.floor_hi
        if not (lo[0] <= x <= hi[0] and lo[2] <= z <= hi[2] and lo[1] <= y <= max(hi[1], self.geometry.ceiling_y)):
            raise ActionError(f"Teleport position {vector3(dict(x=x, y=y, z=z))} out of scene bounds! Ignore this by "
                              "setting forceAction=true.")
        if not self.on_grid(x, z):
            raise ActionError(f"Teleport position {vector3(dict(x=x, y=y, z=z))} is not on the grid of size {cs(GRID)}.")
        if not self.is_reachable(x, z):
            hit = self.capsule_hit(x, z)
            if hit:
                raise ActionError(f"Collided with: {hit}.")
            raise ActionError(f"{action['action']} failed: ({x:.2f}, {z:.2f}) is not a reachable position of the agent "
                              "(forceAction=True skips this check)")
        if abs(y - AGENT_Y) > 0.05:
            raise ActionError("After teleporting and adjusting agent position to floor, there was too large a change"
                              f"({cs(abs(y - AGENT_Y))} > 0.05) in the y component. Consider using `forceAction=true` "
                              "if you'd like to teleport anyway.")

    def on_grid(self, x, z):
        return abs(x / GRID - round(x / GRID)) < 4e-3 and abs(z / GRID - round(z / GRID)) < 4e-3

    def capsule_hit(self, x, z):
        """What THOR's capsule (radius AGENT_RADIUS) would overlap at (x, z): an objectId, 'Wall', or None."""
        hit = self.blocker(x, z)
        if hit is not None:
            return hit["objectId"]
        g = self.geometry
        gap = np.hypot(np.maximum(np.maximum(g.wall_lo[:, 0] - x, 0.0), x - g.wall_hi[:, 0]),
                       np.maximum(np.maximum(g.wall_lo[:, 2] - z, 0.0), z - g.wall_hi[:, 2]))
        return "Wall" if (gap < AGENT_RADIUS).any() else None

    def get_reachable(self, action):
        """THOR 5.0's GetReachablePositions(maxStepCount, directionsRelativeAgent, gridSize): a search from
        the agent's position in steps of gridSize; it fails when it takes more than maxStepCount / gridSize²
        steps (default maxStepCount 10000). The house's steps are whole cells of its 0.25 m grid."""
        step = number(action, "gridSize", GRID)
        max_steps = whole(action.get("maxStepCount", 10000), "maxStepCount")
        cells = round(step / GRID)
        if step <= 0 or abs(step - cells * GRID) > 1e-6:
            raise ActionError(f"GetReachablePositions: the built-in house walks a {GRID:g} m grid; gridSize must be a "
                              f"positive multiple of {GRID:g}, got {cs(step)}")
        if action.get("directionsRelativeAgent") and self.rotation % 90.0 > 1e-6:
            raise ActionError("GetReachablePositions: directionsRelativeAgent needs a heading that is a multiple of 90 "
                              "degrees in the built-in house")
        if not self.on_grid(self.position[0], self.position[2]):
            raise ActionError(f"GetReachablePositions: the agent stands off the house's {GRID:g} m grid")
        start = (int(round(self.position[0] / GRID)), int(round(self.position[2] / GRID)))
        found = grid_reach(self.reachable_cells, start, cells)
        if len(found) > math.floor(max_steps / (step * step)):
            raise ActionError("Too many steps taken in GetReachablePositions.")
        return [{"x": c[0] * GRID, "y": float(self.position[1]), "z": c[1] * GRID} for c in found]

    def noop(self, action):
        return None

    # -- object interactions (THOR semantics) --------------------------------------------------
    def object(self, object_id):
        """The object with this id. THOR 5.0 throws ArgumentException for an unknown id; its dispatcher turns
        an exception inside an action into a failed action and sets no errorCode (the metadata's null)."""
        for o in self.objects:
            if o["objectId"] == object_id:
                return o
        raise ActionError(f"objectId: {object_id} is not the objectId on any object in the scene!")

    def screen_object(self, action):
        """The objectId at THOR's screen point (x, y in [0, 1], origin top left) of the current frame."""
        x, y = number(action, "x"), number(action, "y")
        if not (0 <= x <= 1 and 0 <= y <= 1):  # THOR 5.0: ArgumentOutOfRangeException, a failed action
            raise ActionError("x/y must be in [0:1]")
        _, index = self.render_visibility()
        k = int(index[min(int(y * self.camera.height), self.camera.height - 1),
                      min(int(x * self.camera.width), self.camera.width - 1)])
        if k >= len(self.objects):
            raise ActionError("Could not find a target object at the specified location")
        return self.objects[k]["objectId"]

    def target(self, action, flag, message):
        """The action's object (objectId, or the object at screen point x, y): it must exist, have the
        capability `flag` (else `message`), and, unless forceAction, be visible within reach."""
        if "objectId" not in action and "x" in action and "y" in action:
            action = dict(action, objectId=self.screen_object(action))
        require(action, "objectId")
        obj = self.object(action["objectId"])
        if not obj.get(flag):
            raise ActionError(message.format(id=obj["objectId"], name=obj.get("name", obj["objectId"])))
        if action.get("forceAction"):
            return obj
        if self.visible_ids is None:
            self.render_all()  # the first action after a reset: look before touching
        if obj["objectId"] not in self.visible_ids:
            raise ActionError(f"{obj['objectId']} is not interactable and (perhaps it is occluded by something).")
        return obj

    def hand(self):
        """Where a held object is carried: 0.4 m in front of the camera, 0.2 m below it."""
        yaw = math.radians(self.rotation)
        return self.eye() + 0.4 * np.array([math.sin(yaw), 0.0, math.cos(yaw)]) - [0.0, 0.2, 0.0]

    def pickup(self, action):
        obj = self.target(action, "pickupable", "{id} must have the property CanPickup to be picked up.")
        if self.held is not None:
            raise ActionError("Agent hand has something in it already! Can't pick up anything else")
        detach(self.objects, obj)
        obj["isPickedUp"] = True
        self.held = obj["objectId"]
        carry(self.objects, obj, self.hand())
        self.geometry.refresh()

    def put(self, action):
        """PutObject: THOR 5.0 names the receptacle `objectId` (ALFRED's THOR 2.1 named it
        `receptacleObjectId`; its episode wrapper translates). forceAction lifts the receptacle-type
        restriction and the visibility check."""
        if self.held is None:
            raise ActionError("Agent is not holding any object, so there is nothing to put")
        receptacle = self.target(dict(action, action="PutObject"), "receptacle", "This target object is NOT a receptacle!")
        held = self.object(self.held)
        if receptacle["objectType"] in CLOSING_TYPES and not receptacle.get("isOpen"):
            raise ActionError(f"{receptacle['objectId']} is closed: open it before putting anything in")
        accepts = None if self.receptacle_objects is None else self.receptacle_objects.get(receptacle["objectType"])
        if accepts is not None and held["objectType"] not in accepts and not action.get("forceAction"):
            raise ActionError(f"{held.get('name', held['objectType'])} is not a valid Object Type to be placed in "
                              f"{receptacle.get('name', receptacle['objectType'])}")
        if not fits(held, receptacle):
            raise ActionError("No valid positions to place object found")
        spot = place_spot(self.objects, held, receptacle, self.eye(), self.rotation, self.horizon, self.camera)
        held["isPickedUp"] = False
        self.held = None
        carry(self.objects, held, spot)
        attach(self.objects, held, receptacle)
        self.geometry.refresh()

    def open_close(self, action):
        """OpenObject to an openness; THOR 5.0's CloseObject is OpenObject with openness 0, so openness 0
        closes. Opening or closing what already is so fails (ALFRED's THOR 2.1 rule, which its agents read)."""
        obj = self.target(action, "openable", "{id} is not an Openable object")
        openness = openness_of(action) if action["action"] == "OpenObject" else 0.0
        closing = openness == 0.0
        if (closing and not obj.get("isOpen")) or (obj.get("isOpen") and obj.get("openness", 1.0) == openness):
            raise ActionError(f"{obj['objectId']} is already {'closed' if closing else 'open'}")
        if closing and self.held is not None and self.held in (obj.get("receptacleObjectIds") or []):
            raise ActionError("cannot close a receptacle around the held object")
        obj["isOpen"] = not closing
        obj["openness"] = openness
        if closing and obj["objectType"] == "Fridge":
            for c in contents(self.objects, obj):  # THOR cools what a closed fridge holds
                c["temperature"] = "Cold"
        self.geometry.refresh()

    def drop(self, action):
        """THOR 5.0's DropHeldObject: the held object (and what it holds) falls straight down onto the
        highest box under it, or the floor, and lands in it when that is a receptacle, else in what holds
        that box (a mug dropped onto a book lies on the book's counter). THOR's physics and its check that
        the object is clear of the agent are not modelled."""
        if self.held is None:
            raise ActionError("Nothing is in the agent's hand to drop!")
        held = self.object(self.held)
        lo, hi = aabb(held)
        below, top = surface_below(self.objects, held, self.geometry.floor_y)
        carry(self.objects, held, [(lo[0] + hi[0]) / 2, top + (hi[1] - lo[1]) / 2, (lo[2] + hi[2]) / 2])
        held["isPickedUp"] = False
        self.held = None
        if below is not None and not below.get("receptacle"):
            below = next((self.object(i) for i in below.get("parentReceptacles") or []), None)
        if below is not None:
            attach(self.objects, held, below)
        self.geometry.refresh()

    def set_object_filter(self, action):
        """THOR 5.0's SetObjectFilter: from this step on the metadata lists only these objects (ids not in
        the scene are ignored); visibility and interaction are unchanged."""
        require(action, "objectIds")
        ids = action["objectIds"]
        if not isinstance(ids, list) or not all(isinstance(i, str) for i in ids):
            raise ActionError("action: SetObjectFilter has an invalid argument: objectIds. Cannot convert to: "
                              "string[]", "InvalidArgument")
        self.object_filter = set(ids)

    def reset_object_filter(self, action):
        self.object_filter = None

    def toggle(self, action):
        obj = self.target(action, "toggleable", "object is not toggleable")
        want = action["action"] == "ToggleObjectOn"
        if bool(obj.get("isToggled")) == want:
            raise ActionError(f"can't toggle object {'on' if want else 'off'} if it's already {'on' if want else 'off'}!")
        obj["isToggled"] = want
        if want and obj["objectType"] == "Microwave":
            for c in contents(self.objects, obj):  # a running microwave heats (and cooks) its contents
                c["temperature"] = "Hot"
                c["isCooked"] = bool(c.get("cookable")) or c.get("isCooked", False)
        if want and obj["objectType"] == "Faucet":
            basin = nearest_of_type(self.objects, "SinkBasin", obj)
            for c in contents(self.objects, basin) if basin else []:  # running water cleans the basin
                if c.get("dirtyable"):
                    c["isDirty"] = False

    def slice(self, action):
        """SliceObject: THOR 5.0 needs no held knife (ALFRED does: its episode wrapper checks)."""
        obj = self.target(action, "sliceable", "{name} Does not have the CanBeSliced property!")
        if obj.get("isSliced"):
            raise ActionError(f"{obj['objectId']} is already sliced")
        obj["isSliced"] = True
        pieces = slice_pieces(obj)
        piece_ids = [p["objectId"] for p in pieces]
        for o in self.objects:  # the pieces take the whole object's place in its receptacles
            if obj["objectId"] in (o.get("receptacleObjectIds") or []):
                o["receptacleObjectIds"] = [i for i in o["receptacleObjectIds"] if i != obj["objectId"]] + piece_ids
        obj["parentReceptacles"] = None
        self.objects.extend(pieces)
        self.geometry = self.new_geometry()

    # -- restoring a recorded scene (what ALFRED's env/thor_env.py restore_scene sends) -----------
    def set_object_poses(self, action):
        """THOR's SetObjectPoses (alfred.set_object_poses); `receptacleHints` and `planObjectIds` are the
        house's own optional hints (the ALFRED wrapper sends them to the built-in house only)."""
        require(action, "objectPoses")
        try:
            self.objects = set_object_poses(self.objects, action["objectPoses"], action.get("receptacleHints"),
                                            action.get("planObjectIds"))
        except ValueError as e:
            raise ActionError(str(e)) from None
        self.held, self.visible_ids = None, None
        self.geometry = self.new_geometry()

    def set_object_toggles(self, action):
        require(action, "objectToggles")
        set_object_toggles(self.objects, action["objectToggles"])

    def set_state_of_all_objects(self, action):
        require(action, "StateChange")
        try:
            set_state_of_all_objects(self.objects, action["StateChange"], bool(action.get("forceAction")))
        except ValueError as e:
            raise ActionError(str(e)) from None
        self.geometry.refresh()

    def initialize(self, action):
        """THOR's Initialize: camera and rendering settings; returns the camera planes."""
        fov = number(action, "fieldOfView", self.camera.fov)
        check_camera(self.camera.width, self.camera.height, fov)
        visibility = number(action, "visibilityDistance", self.visibility_distance)
        if visibility <= 0:
            raise ActionError("Visibility Distance must be > 0.", "InvalidArgument")
        self.camera_height = number(action, "cameraY", self.camera_height)
        self.visibility_distance = visibility
        self.camera = Camera(self.camera.width, self.camera.height, fov)
        self.render_depth = bool(action.get("renderDepthImage", self.render_depth))
        self.render_instance = bool(action.get("renderInstanceSegmentation", action.get("renderObjectImage", self.render_instance)))
        look = action.get("look", self.look)
        if look not in materials.LOOKS:
            raise ActionError(f"look must be one of {', '.join(materials.LOOKS)}, got {look!r}", "InvalidArgument")
        changed, self.look = look != self.look, look
        restored = self.restore_look()   # THOR: Initialize and reset put the room's own materials and light back
        if changed:
            self.geometry = self.new_geometry()
        elif restored and self.look == "varied":
            self.geometry.wear(self.material_draw)
        return {"cameraNearPlane": NEAR, "cameraFarPlane": FAR}

    # -- appearance (the varied look: house/materials.py, house/varied.py) -----------------------
    def new_geometry(self):
        """The drawn geometry of the current objects in the current look."""
        if self.look == "plain":
            return SceneGeometry(self.objects, self.reachable, self.scene_name)
        return varied.VariedGeometry(self.objects, self.reachable, self.scene_name, self.material_draw, self.look_config)

    def restore_look(self):
        """The room's own material draw and light, and a fresh generator for THOR's randomizing actions
        (so a sequence of them replays the same after every reset). True when anything was randomized."""
        room, seed = room_number(self.scene_name), self.look_config.seed
        own = MaterialDraw.own(room, seed), materials.room_light(room, self.look_config)
        changed = getattr(self, "material_draw", None) != own[0] or getattr(self, "light", None) != own[1]
        self.material_draw, self.light = own
        self.look_rng = np.random.default_rng(materials.stable_key(seed, room, "randomize"))
        return changed

    def varied_only(self, name):
        if self.look != "varied":
            raise ActionError(f"{name}: the plain look has one colour per type and no light to change; "
                              "Initialize with look='varied' first")

    def randomize_materials(self, action):
        """THOR's RandomizeMaterials: every object redraws its material from its palette, restricted to the
        chosen sets (train: the training rooms' materials, val: the dev rooms', test: the unseen rooms')
        and room types. Returns THOR's actionReturn."""
        self.varied_only("RandomizeMaterials")
        room = room_number(self.scene_name)
        try:
            sets, room_types, result = materials.materials_request(action, room)
        except TypeError as e:    # THOR cannot convert the argument: InvalidArgument (the Controller raises)
            raise ActionError(str(e), "InvalidArgument") from None
        except ValueError as e:   # THOR's action throws: a failed action, which the Controller returns
            raise ActionError(str(e), "UnhandledException") from None
        redraw = int(self.look_rng.integers(1, 2 ** 31))
        self.material_draw = MaterialDraw(self.look_config.seed, room, redraw, sets, room_types)
        self.geometry.wear(self.material_draw)
        return result

    def randomize_lighting(self, action):
        """THOR's RandomizeLighting: the room's lights (its key light and its ambient light) scaled and,
        with randomizeColor, recoloured; always from the room's own light, as THOR scales the original."""
        self.varied_only("RandomizeLighting")
        try:
            request = materials.lighting_request(action)
        except TypeError as e:
            raise ActionError(str(e), "InvalidArgument") from None
        except ValueError as e:
            raise ActionError(str(e), "UnhandledException") from None
        own = materials.room_light(room_number(self.scene_name), self.look_config)
        self.light = materials.randomized_light(own, self.look_rng, **request)

    def reset_materials(self, action):
        self.varied_only("ResetMaterials")
        self.material_draw = MaterialDraw.own(room_number(self.scene_name), self.look_config.seed)
        self.geometry.wear(self.material_draw)

    def reset_lighting(self, action):
        self.varied_only("ResetLighting")
        self.light = materials.room_light(room_number(self.scene_name), self.look_config)

    # -- stepping ------------------------------------------------------------------------------
    def apply(self, action):
        """Run one action dict, recording (name, success, message, errorCode, actionReturn). THOR's
        errorCode is None except for the codes the Controller raises ValueError on (InvalidAction,
        MissingArguments, InvalidArgument) and UnhandledException."""
        name = action.get("action")
        self.collided = []
        self.step_render = {k: bool(action[k]) for k in STEP_RENDER_FLAGS if k in action}
        if not isinstance(name, str):
            self._last = (str(name), False, "the action dict has no 'action' name", "MissingArguments", None)
            return
        try:
            bad = non_finite({k: v for k, v in action.items() if k != "action"})
            if bad:
                raise ActionError(f"{name}: argument {bad} must be a finite number", "InvalidArgument")
            check_arguments(action)
            if name == "Initialize":
                self.step_render = {}
                result = self.initialize(action)
            elif name == "ChangeResolution":
                require(action, "x", "y")
                width, height = whole(action["x"], "x"), whole(action["y"], "y")
                check_camera(width, height, self.camera.fov)
                self.camera = Camera(width, height, self.camera.fov)
                result = None
            else:
                result = self.actions[name](action)
            if self.held is not None:
                carry(self.objects, self.object(self.held), self.hand())
            self._last = (name, True, "", None, result)
        except ActionError as e:
            self._last = (name, False, str(e), e.code or None, None)
        except (TypeError, ValueError, KeyError) as e:
            self._last = (name, False, f"{name}: invalid argument ({type(e).__name__}: {e})", "InvalidArgument", None)
        except Exception as e:  # a bug inside one action fails that action, never the caller or the server
            self._last = (name, False, f"{name} raised {type(e).__name__}: {e}", "UnhandledException", None)

    def step(self, action=None, **kwargs):
        action = dict(action=action) if isinstance(action, str) else dict(action or {})
        action.update(kwargs)
        self.apply(action)
        return self.event()

    @property
    def renders_depth(self):
        """Whether this step's answer carries depth: the step's own flag, else the Initialize setting."""
        return self.step_render.get("renderDepthImage", self.render_depth)

    @property
    def renders_instances(self):
        return self.step_render.get("renderInstanceSegmentation", self.step_render.get("renderObjectImage", self.render_instance))

    def frames(self):
        """depth (H, W) float32, entity index (H, W), RGB (H, W, 3) uint8 for the current pose."""
        depth, index, face = render(self.geometry, self.eye(), self.rotation, self.horizon, self.camera)
        if self.look == "varied":
            return depth, index, varied.shade(self.geometry, self.light, self.eye(), self.rotation, self.horizon,
                                              self.camera, depth, index, face)
        return depth, index, shade(self.geometry, index, face)

    def metadata(self, index, depth):
        """THOR 5.0's per-agent metadata for the current state (every key of THOR's metadata schema;
        what the house does not model has THOR's neutral value); `visible` from the rendered frame."""
        name, success, message, code, result = self._last
        eye = self.eye()
        near = self.visibility(index, depth)
        positions = np.array([[o["position"][a] for a in "xyz"] for o in self.objects])
        distance = np.linalg.norm(positions - self.position, axis=1).tolist()  # THOR: from the agent, not the camera
        objects = [{**OBJECT_DEFAULTS, **o, "distance": distance[k], "visible": bool(near[k] > 0),
                    "ObjectTemperature": o.get("temperature", "RoomTemp")} for k, o in enumerate(self.objects)]
        held = [{"objectId": o["objectId"], "objectType": o["objectType"]} for o in self.objects if o["objectId"] == self.held]
        colors = [{"name": nm, "color": c} for nm, c in self.geometry.seg_colors.items()] if self.renders_instances else None
        lo, hi = np.array(self.geometry.floor_lo, float), np.array(self.geometry.floor_hi, float)
        hi[1] = max(hi[1], self.geometry.ceiling_y)
        hand = self.hand()
        local_hand = [0.0, -0.2, 0.4]  # hand(): 0.4 m ahead of the camera, 0.2 m below it
        return {
            "agent": {"name": "agent", "position": xyz(self.position), "rotation": {"x": 0.0, "y": float(self.rotation), "z": 0.0},
                      "cameraHorizon": float(self.horizon), "isStanding": True, "inHighFrictionArea": False},
            "cameraPosition": xyz(eye), "cameraOrthSize": 0.0, "fov": float(self.camera.fov),
            "objects": objects, "inventoryObjects": held, "sceneName": self.scene_name,
            "heldObjectPose": {"position": xyz(hand), "rotation": {"x": 0.0, "y": float(self.rotation), "z": 0.0},
                               "localPosition": xyz(local_hand), "localRotation": xyz([0.0, 0.0, 0.0])},
            "lastAction": name, "lastActionSuccess": success, "errorMessage": message, "errorCode": code,
            "actionReturn": result, "actionIntReturn": 0, "actionFloatReturn": 0.0, "actionStringsReturn": [],
            "actionFloatsReturn": [], "actionVector3sReturn": [],
            "screenWidth": self.camera.width, "screenHeight": self.camera.height, "agentId": 0,
            "colors": colors, "colorBounds": None, "thirdPartyCameras": [], "depthFormat": "Meters",
            "sceneBounds": box_dict(lo, hi), "collided": bool(self.collided), "collidedObjects": list(self.collided),
            "isSceneAtRest": True, "currentTime": 0.0, "visibleRange": None,
            "flatSurfacesOnGrid": [], "distances": [], "normals": [], "isOpenableGrid": [],
            "segmentedObjectIds": [], "objectIdsInBox": [],
        }

    def visibility(self, index, depth, window=None, rows=None):
        """Per entity index, a count that is > 0 when THOR calls it visible in this frame: pixels of it
        within reach, plus one when the camera is (nearly) in its box, plus one when one of its
        visibility points is seen (seen_points). `window` and `rows`, for House.sees: the part of the
        frame `index` and `depth` hold, and which drawn boxes (rows of geometry.drawn) to test."""
        eye, g = self.eye(), self.geometry
        top, bottom, left, right = window or (0, self.camera.height, 0, self.camera.width)
        limit = visibility_depth(self.camera.width, self.camera.height, self.camera.fov, float(self.rotation),
                                 float(self.horizon), self.visibility_distance)[top:bottom, left:right]
        near = np.bincount(index[depth <= limit], minlength=len(self.objects) + 3)  # pixels within reach
        rows = slice(None) if rows is None else rows
        drawn, lo, hi = g.drawn[rows], g.drawn_lo[rows], g.drawn_hi[rows]
        gap = np.linalg.norm(np.clip(eye, lo, hi) - eye, axis=1)
        near[drawn[gap < 1.5 * NEAR]] += 1  # closer than the near plane (or around the camera): in reach
        near[drawn[seen_points(lo, hi, eye, self.rotation, self.horizon, self.camera, depth, index, g.entity_box,
                               g.porous, self.visibility_distance, window=window)]] += 1
        return near

    def sees(self, object_id, min_pixels=1):
        """Whether a frame from the current pose shows `object_id` visible (as `visible` in metadata)
        with at least `min_pixels` pixels. Only the part of the frame its box can cover is rendered:
        its pixels and visibility points all lie there (the floor, drawn as a plane, is rendered whole;
        an object off screen, one pixel), so the answer is the whole frame's at a fraction of the cost."""
        k = next(j for j, o in enumerate(self.objects) if o["objectId"] == object_id)
        g = self.geometry
        rows = np.nonzero(g.drawn == k)[0]
        window = None
        if len(rows):
            corners = np.concatenate([g.faces["corners"][g.faces["id"] == k],
                                      box_faces(g.drawn_lo[rows], g.drawn_hi[rows], np.zeros(len(rows), bool),
                                                np.full(len(rows), k))["corners"]])
            _, focal = camera_rays(self.camera.width, self.camera.height, self.camera.fov)
            rects = face_rects(corners, self.eye(), camera_axes(self.rotation, self.horizon), self.camera.width,
                               self.camera.height, focal)
            rects = rects[(rects[:, 1] > rects[:, 0]) & (rects[:, 3] > rects[:, 2])]
            if not len(rects):  # off screen: only standing (nearly) in its box makes it visible
                window = (0, 1, 0, 1)
            else:
                window = (int(rects[:, 0].min()), int(rects[:, 1].max()), int(rects[:, 2].min()), int(rects[:, 3].max()))
        elif k != g.floor_index:
            return False  # not drawn (picked up, sliced, shut in): no pixel
        depth, index, _ = render(g, self.eye(), self.rotation, self.horizon, self.camera, window)
        return int((index == k).sum()) >= min_pixels and self.visibility(index, depth, window, rows)[k] > 0

    def render_all(self):
        """(metadata, rgb, depth, segmentation RGBA (H, W, 4)): everything one THOR answer carries."""
        depth, index, rgb = self.frames()
        meta = self.metadata(index, depth)
        self.remember_visible(meta)
        meta = self.reported(meta)
        self._last_meta = meta
        return meta, rgb, depth, self.geometry.seg_rgba[index].view(np.uint8).reshape(*index.shape, 4)

    def reported(self, meta):
        """The metadata as THOR 5.0 reports it: only SetObjectFilter's objects, and each open object's box
        grown by its door, drawer or lid (house/openings.py). What is visible was read from all objects."""
        keep = self.object_filter
        objects = [o for o in meta["objects"] if keep is None or o["objectId"] in keep]
        for o in objects:
            if o.get("openable") and o.get("isOpen"):
                o["axisAlignedBoundingBox"] = box_dict(*opened_box(o, self.reachable))
        return dict(meta, objects=objects)

    def answer_arrays(self):
        """render_all that never raises: a render that fails turns the last action into a failed one
        (errorCode UnhandledException, the exception in errorMessage) answered with the last good
        metadata and blank frames, so neither the caller nor the FIFO server dies from one action."""
        try:
            return self.render_all()
        except Exception as e:
            name = self._last[0]
            self._last = (name, False, f"{name}: rendering raised {type(e).__name__}: {e}", "UnhandledException", None)
            width, height = (min(max(int(v), 1), MAX_PIXELS) if isinstance(v, (int, float)) and math.isfinite(v) else 1
                             for v in (self.camera.width, self.camera.height))
            meta = dict(getattr(self, "_last_meta", None) or {"agent": {}, "objects": [], "colors": []},
                        lastAction=name, lastActionSuccess=False, errorMessage=self._last[2],
                        errorCode=self._last[3], actionReturn=None, screenWidth=width, screenHeight=height)
            return (meta, np.zeros((height, width, 3), np.uint8), np.zeros((height, width), np.float32),
                    np.zeros((height, width, 4), np.uint8))

    def remember_visible(self, meta):
        """THOR lets an interaction touch what the frame the agent last got showed as visible: keep that
        set from the metadata of the frame being returned."""
        self.visible_ids = {o["objectId"] for o in meta["objects"] if o["visible"]}

    def render_visibility(self):
        """Render the current pose for visibility only (no RGB, no event): (THOR metadata, entity index per
        pixel); what an interaction may touch becomes what this frame shows, as after a THOR step."""
        depth, index, _ = render(self.geometry, self.eye(), self.rotation, self.horizon, self.camera)
        meta = self.metadata(index, depth)
        self.remember_visible(meta)
        return meta, index

    def event(self):
        meta, rgb, depth, seg = self.answer_arrays()
        return make_event(meta, rgb, depth if self.renders_depth else None, seg if self.renders_instances else None)


# Per-object keys of THOR 5.0's metadata the house does not model, with THOR's neutral values.
OBJECT_DEFAULTS = {
    "name": "", "rotation": {"x": 0.0, "y": 0.0, "z": 0.0}, "visible": False, "obstructed": False,
    "receptacle": False, "toggleable": False, "isToggled": False, "breakable": False, "isBroken": False,
    "canFillWithLiquid": False, "fillLiquid": None, "isFilledWithLiquid": False, "dirtyable": False,
    "isDirty": False, "canBeUsedUp": False, "isUsedUp": False, "cookable": False, "isCooked": False,
    "temperature": "RoomTemp", "isHeatSource": False, "isColdSource": False, "sliceable": False,
    "isSliced": False, "openable": False, "isOpen": False, "openness": 0.0, "pickupable": False,
    "isPickedUp": False, "moveable": False, "mass": 0.0, "salientMaterials": None, "receptacleObjectIds": None,
    "parentReceptacles": None, "isMoving": False, "objectOrientedBoundingBox": None,
}


def alfred_house(scene, objects=None, size=None, camera=ALFRED_CAMERA, look=DEFAULT_LOOK, **kwargs):
    """A House with ALFRED's camera (house/config.py: 300x300, 60 degrees, camera 0.75 m up): what the
    episode wrapper, the generator and every training and evaluation job render with, whatever the
    simulator's own (THOR 5.0) defaults are. `size` overrides the frame side (tests, smoke runs);
    `look`: "plain" or "varied" (House)."""
    return House(scene, size or camera.width, size or camera.height, camera.fov, objects=objects,
                 camera_height=camera.camera_height, look=look, **kwargs)


def xyz(v):
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def box_dict(lo, hi):
    """THOR's bounds {center, size, cornerPoints} of an axis-aligned box."""
    corners = [[float(a), float(b), float(c)] for a in (hi[0], lo[0]) for b in (hi[1], lo[1]) for c in (hi[2], lo[2])]
    return {"center": xyz((lo + hi) / 2), "size": xyz(hi - lo), "cornerPoints": corners}


@lru_cache(maxsize=None)
def house_event_class():
    """ai2thor's Event without its reference cycle: Event.__init__ sets `self.events = [self]` (the
    MultiAgentEvent API), so every Event, frames included, lived until a full garbage collection and
    3,000 in-process steps grew memory by ~200 MB. Here `events` is computed on access instead."""
    from ai2thor.server import Event

    class HouseEvent(Event):
        events = property(lambda self: [self], lambda self, value: None)

    return HouseEvent


def make_event(meta, rgb, depth, seg):
    """A real ai2thor Event (a subclass without its reference cycle) from rendered arrays (top row
    first, as Event.frame holds them)."""
    e = house_event_class()(meta)
    e.frame = rgb
    e.depth_frame = depth
    if seg is not None:
        e.instance_segmentation_frame = seg[..., :3]
        e.process_colors_ids(ids_buffer(seg))
    return e


def ids_buffer(seg_rgba):
    """THOR's IDS field: RGBA bytes with alpha 255, rows bottom-up."""
    return np.ascontiguousarray(seg_rgba[::-1]).tobytes()


# ---------------------------------------------------------------------------------------------
# Command line: `gallery` (the README picture), `look` (docs/look.png).

def gallery(out, scenes=("FloorPlan1", "FloorPlan201", "FloorPlan301", "FloorPlan401"), size=300):
    """A 2x2 grid, one room of each type; each tile is RGB | depth | segmentation."""
    from PIL import Image, ImageDraw
    tiles = []
    for scene in scenes:
        house = House(scene, size, size)
        house.step(action="LookDown")
        house.step(action="LookDown")
        best = max(range(4), key=lambda r: _view_score(house, r))
        for _ in range(best):
            house.step(action="RotateRight")
        e = house.step(action="Pass")
        d = np.clip(e.depth_frame / 5.0, 0, 1)
        depth_rgb = (np.stack([1 - d, 1 - d * 0.7, 0.4 + 0.6 * d], -1) * 255).astype(np.uint8)
        strip = np.concatenate([e.frame, depth_rgb, e.instance_segmentation_frame], 1)
        img = Image.fromarray(strip)
        ImageDraw.Draw(img).text((6, 6), f"{scene}: RGB | depth | instances", fill=(255, 255, 0))
        tiles.append(np.asarray(img))
    top = np.concatenate(tiles[:2], 1)
    bottom = np.concatenate(tiles[2:], 1)
    atomic_write(out, lambda tmp: Image.fromarray(np.concatenate([top, bottom], 0)).save(tmp, format="PNG"))
    return out


def look_picture(out, scenes=("FloorPlan1", "FloorPlan201", "FloorPlan301", "FloorPlan401"), size=300):
    """docs/look.png: the gallery's four views, each plain | varied, then one view's varied frame beside
    two RandomizeMaterials draws of it."""
    from PIL import Image, ImageDraw

    def labelled(frame, text):
        img = Image.fromarray(frame)
        ImageDraw.Draw(img).text((6, 6), text, fill=(255, 255, 0))
        return np.asarray(img)

    rows = []
    for scene in scenes:
        pair, turns = [], None
        for look in ("plain", "varied"):
            house = House(scene, size, size, look=look)
            house.step(action="LookDown")
            house.step(action="LookDown")
            if turns is None:   # the plain house picks the view, the varied one shows the same
                turns = max(range(4), key=lambda r: _view_score(house, r))
            for _ in range(turns):
                house.step(action="RotateRight")
            pair.append(labelled(house.step(action="Pass").frame, f"{scene}: {look}"))
        rows.append(np.concatenate(pair, 1))
    tiles = [labelled(house.step(action="Pass").frame, f"{scenes[-1]}: varied, its own draw")]
    for k in (1, 2):
        tiles.append(labelled(house.step(action="RandomizeMaterials").frame, f"RandomizeMaterials, draw {k}"))
    top = np.concatenate([np.concatenate(rows[:2], 1), np.concatenate(rows[2:], 1)], 0)
    bottom = np.concatenate(tiles + [np.zeros_like(tiles[0])], 1)
    atomic_write(out, lambda tmp: Image.fromarray(np.concatenate([top, bottom], 0)).save(tmp, format="PNG"))
    return out


def _view_score(house, turns):
    """How many distinct objects a view shows: the gallery faces the busiest direction."""
    saved = house.rotation
    house.rotation = (saved + 90.0 * turns) % 360.0
    _, index, _ = house.frames()
    house.rotation = saved
    return len(np.unique(index))


def main(argv=None):
    parser = argparse.ArgumentParser(description="The built-in AI2-THOR-compatible house.")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("gallery", help="write the 2x2 room gallery shown in the README")
    p.add_argument("--out", default="docs/gallery.png")
    p.add_argument("--size", type=positive_int, default=300)
    add_debug_flag(p)
    p = sub.add_parser("look", help="write docs/look.png: four views plain and varied, two RandomizeMaterials draws")
    p.add_argument("--out", default="docs/look.png")
    p.add_argument("--size", type=positive_int, default=300)
    add_debug_flag(p)
    args = parser.parse_args(argv)
    check_output_path(args.out)
    print((gallery if args.command == "gallery" else look_picture)(args.out, size=args.size))
    return 0


if __name__ == "__main__":
    sys.exit(cli_errors(main)())
