"""Planning over the agent's grid (the paper's "planning" module, Sec. 3.5): A* over (cell, heading)
states, and the expert's search for a pose from which an object can be interacted with.

A state is ((i, k), heading): the reachable 0.25 m cell (x = 0.25 i, z = 0.25 k) and the yaw in
degrees (0 looks along +z, 90 along +x, as THOR's `rotation.y`). Actions are THOR's MoveAhead,
RotateLeft and RotateRight, one unit of cost each (ALFRED's expert counts low-level actions).

    actions = astar(house.reachable_cells, ((0, 0), 90), {((4, 2), 0)})  # ['MoveAhead', ..., 'RotateLeft']
"""
import heapq
import math
from collections import deque
from functools import lru_cache

import numpy as np

HEADING_STEP = {0: (0, 1), 90: (1, 0), 180: (0, -1), 270: (-1, 0)}  # one MoveAhead in cells (di, dk)
HORIZONS = (-30, -15, 0, 15, 30, 45, 60)  # THOR camera horizons (positive looks down), 15 degree steps


def successors(cells, state):
    """(action, next state) pairs of a state; MoveAhead only into a reachable cell."""
    (i, k), heading = state
    yield "RotateLeft", ((i, k), (heading - 90) % 360)
    yield "RotateRight", ((i, k), (heading + 90) % 360)
    di, dk = HEADING_STEP[heading]
    if (i + di, k + dk) in cells:
        yield "MoveAhead", ((i + di, k + dk), heading)


def astar(cells, start, goals):
    """Shortest list of actions ('MoveAhead', 'RotateLeft', 'RotateRight') from `start` to any state
    in `goals`, or None when none can be reached. `cells`: the reachable (i, k) cells.

    Unit costs; the heuristic is the Manhattan distance in cells to the nearest goal cell, admissible
    because one MoveAhead changes it by at most 1 and a rotation not at all (Hart, Nilsson and
    Raphael 1968). Ties are broken by insertion order, so the result is deterministic."""
    goals = set(goals)
    if not goals:
        return None
    goal_cells = np.array(sorted({cell for cell, _ in goals}))

    def h(state):
        return int(np.abs(goal_cells - state[0]).sum(1).min())

    frontier = [(h(start), 0, 0, start)]
    came_from = {start: None}
    cost = {start: 0}
    pushed = 1
    while frontier:
        _, g, _, state = heapq.heappop(frontier)
        if state in goals:
            return _unwind(came_from, state)
        if g > cost[state]:
            continue  # a stale entry: a cheaper way here was found after it was pushed
        for action, nxt in successors(cells, state):
            if nxt not in cost or g + 1 < cost[nxt]:
                cost[nxt] = g + 1
                came_from[nxt] = (state, action)
                heapq.heappush(frontier, (g + 1 + h(nxt), g + 1, pushed, nxt))
                pushed += 1
    return None


def _unwind(came_from, state):
    actions = []
    while came_from[state] is not None:
        state, action = came_from[state]
        actions.append(action)
    return actions[::-1]


def path_costs(cells, start):
    """The number of actions from `start` to every reachable state (breadth-first search over the
    states as integers, 4 * cell number + heading number, with their successors listed once per room)."""
    order, successor = _state_graph(frozenset(cells))
    number = {cell: n for n, cell in enumerate(order)}
    if start[0] not in number:  # off the grid: search the (cell, heading) states themselves
        cost, queue = {start: 0}, deque([start])
        while queue:
            state = queue.popleft()
            for _, nxt in successors(cells, state):
                if nxt not in cost:
                    cost[nxt] = cost[state] + 1
                    queue.append(nxt)
        return cost
    first = 4 * number[start[0]] + start[1] // 90
    cost = [-1] * len(successor)
    cost[first], queue = 0, deque([first])
    while queue:
        s = queue.popleft()
        for t in successor[s]:
            if t >= 0 and cost[t] < 0:
                cost[t] = cost[s] + 1
                queue.append(t)
    return {(order[s // 4], 90 * (s % 4)): c for s, c in enumerate(cost) if c >= 0}


@lru_cache(maxsize=8)
def _state_graph(cells):
    """The cells in order and, per state 4 * cell number + heading / 90, its RotateLeft, RotateRight
    and MoveAhead successor (-1: no reachable cell ahead)."""
    order = sorted(cells)
    number = {cell: n for n, cell in enumerate(order)}
    successor = []
    for n, (i, k) in enumerate(order):
        for j in range(4):
            di, dk = HEADING_STEP[90 * j]
            ahead = number.get((i + di, k + dk), -1)
            successor.append((4 * n + (j - 1) % 4, 4 * n + (j + 1) % 4, 4 * ahead + j if ahead >= 0 else -1))
    return order, successor


def horizon_actions(current, target):
    """LookUp / LookDown actions (15 degrees each) from one camera horizon to another."""
    steps = int(round((target - current) / 15))
    return ["LookDown"] * steps if steps > 0 else ["LookUp"] * -steps


# ---------------------------------------------------------------------------------------------
# Where the expert stands to interact: THOR lets the agent touch an object it sees within 1.5 m
# (measured horizontally from the camera); the expert tries nearby poses that face the object, in
# order of cost, and keeps those from which the house says the object is visible.
def candidate_poses(cells, obj, start, horizon, reach=1.5, eye_height=1.65, ideal_distance=1.0):
    """Poses (cell, heading, horizon) that may see `obj` (a THOR metadata dict) from within reach,
    cheapest first: actions to get there (path_costs from `start`) plus camera tilts, plus penalties
    for standing much nearer or farther than `ideal_distance` metres and for looking off-centre.
    `horizon`: the current tilt. Poses facing more than 40 degrees away from the object are left out."""
    corners = np.asarray(obj["axisAlignedBoundingBox"]["cornerPoints"], dtype=np.float64)
    lo, hi = corners.min(0), corners.max(0)
    centre = (lo + hi) / 2
    costs = path_costs(cells, start)
    states = list(costs)
    ik = np.array([cell for cell, _ in states], dtype=np.float64).reshape(-1, 2) * 0.25  # (S, 2) x, z
    heading = np.array([h for _, h in states], dtype=np.float64)
    gap = ik - np.clip(ik, lo[[0, 2]], hi[[0, 2]])
    distance = np.hypot(gap[:, 0], gap[:, 1])                           # to the nearest point of the box
    d = centre[[0, 2]] - ik
    flat = np.hypot(d[:, 0], d[:, 1])
    off = np.abs((np.degrees(np.arctan2(d[:, 0], d[:, 1])) - heading + 180) % 360 - 180)
    pitch = np.degrees(np.arctan2(eye_height - centre[1], np.maximum(flat, 0.05)))
    keep = np.nonzero((distance <= reach) & ((off <= 40) | (flat <= 0.3)))[0]
    found = []
    for s in keep.tolist():
        best = min(HORIZONS, key=lambda t: abs(t - pitch[s]))
        for tilt in sorted(HORIZONS, key=lambda t: (abs(t - best), t))[:2]:
            score = (costs[states[s]] + abs(tilt - horizon) / 15 + 2.0 * abs(distance[s] - ideal_distance)
                     + off[s] / 90.0 + abs(tilt - pitch[s]) / 30.0)
            found.append((round(float(score), 6), states[s][0], states[s][1], tilt))
    found.sort()
    return [(cell, h, tilt) for _, cell, h, tilt in found]


def interaction_poses(house, object_id, start, horizon, limit=12, min_pixels=1, aim=None, also=(), accept=None):
    """(pose, meta, index) for poses (cell, heading, horizon) from which `house` (a sim.House) shows `object_id` as visible
    within reach at its own frame size, cheapest first (a generator). At most `limit` candidates
    (candidate_poses around the object `aim`, default `object_id`) are screened with house.sees, which
    renders only the part of the frame the object can cover and gives the whole frame's answer; a
    pose that passes is rendered whole. `also`: objects that must be visible there too; `accept`: a
    further test of the house standing at the pose (what the plan needs later from there). When a pose
    is yielded the house stands there, `meta` and `index` are its frame (see look) and the house's
    `visible_ids` hold what an interaction from there may touch. `min_pixels`: how many pixels of the object
    the frame must show (the agent must be able to point at it with a mask)."""
    obj = house.object(aim or object_id)
    for cell, heading, tilt in candidate_poses(house.reachable_cells, obj, start, horizon)[:limit]:
        stand(house, cell, heading, tilt)
        if not (house.sees(object_id, min_pixels) and all(house.sees(i, 0) for i in also)
                and (accept is None or accept(house))):
            continue
        meta, index = look(house)
        yield (cell, heading, tilt), meta, index


def stand(house, cell, heading, horizon):
    """Put the agent of `house` at a pose directly (no action is taken); a held object follows."""
    import sim
    house.position = np.array([cell[0] * sim.GRID, house.position[1], cell[1] * sim.GRID])
    house.rotation, house.horizon = float(heading), float(horizon)
    if house.held is not None:
        sim.carry(house.objects, house.object(house.held), house.hand())


def look(house):
    """Render the current pose; returns (THOR metadata, entity index per pixel). The house's
    visible_ids are set as after a THOR step."""
    import sim
    depth, index, _ = sim.render(house.geometry, house.eye(), house.rotation, house.horizon, house.camera)
    return house.metadata(index, depth), index  # no RGB: visibility needs depth and instances only
