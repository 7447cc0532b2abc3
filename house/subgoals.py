"""ALFRED's sub-goal evaluation (models/eval/eval_subgoals.py with env/reward.py's conditions) in the
built-in house: the expert's actions are replayed up to sub-goal i, then the agent acts on sub-goal i's
sentence, and the sub-goal's condition is checked after every agent action.

Conditions (ALFRED's reward.py): GotoLocation when the agent's pose is fewer than 3 actions (shortest
path on the house's grid) from the pose where the expert's sub-goal ends; PickupObject when the held
object is the sub-goal's object (a slice suffix ignored); PutObject when that object is in the
receptacle's receptacleObjectIds; ToggleObject / SliceObject when the object isToggled / isSliced;
Heat / Cool / Clean when the object of the PutObject two sub-goals later is in the heated / cooled /
cleaned set (Cool also needs it picked up again after the fridge is reopened).
"""

from planner import HEADING_STEP, SUBGOALS, path_costs


def discrete(episode, index):
    """(action, args) of high_pddl[index], args lower case as ALFRED writes them."""
    d = episode.plan["high_pddl"][index]["discrete_action"]
    return d["action"], [a.lower() for a in d.get("args", [])]


def expert_prefix(episode, index):
    """The expert's low-level actions before sub-goal `index` (ALFRED's expert_init_actions)."""
    return [a for a in episode.plan["low_actions"] if a["high_idx"] < index]


def evaluable(episode):
    """Indices of the sub-goals Table 2 scores (its eight types)."""
    return [i for i in range(len(episode.plan["high_pddl"])) if discrete(episode, i)[0] in SUBGOALS]


def _kind(object_id):
    """A lower-case type from an objectId, the slice suffix and piece number removed."""
    last = object_id.split("|")[-1]
    kind = last.split("_")[0] if "|" in object_id and not last[:1] in "+-0123456789" else object_id.split("|")[0]
    return kind.lower().removesuffix("sliced")


def _same(object_id, name):
    return _kind(object_id) == name.removesuffix("sliced")


def _pose(house):
    return ((int(round(house.position[0] / 0.25)), int(round(house.position[2] / 0.25))),
            int(round(house.rotation)) % 360)


def end_pose(start, actions):
    """The (cell, heading) after the expert's navigation actions from `start` (they all succeed)."""
    (i, k), heading = start
    for a in actions:
        name = a["api_action"]["action"]
        if name == "MoveAhead":
            di, dk = HEADING_STEP[heading]
            i, k = i + di, k + dk
        elif name in ("RotateLeft", "RotateRight"):
            heading = (heading + (90 if name == "RotateRight" else -90)) % 360
    return (i, k), heading


class SubgoalCheck:
    """The condition of sub-goal `index` of `episode`, checked on an EpisodeEnv after each agent action."""

    def __init__(self, episode, index):
        self.episode, self.index = episode, index
        self.kind, self.args = discrete(episode, index)
        later = [discrete(episode, j) for j in range(index + 1, len(episode.plan["high_pddl"]))]
        puts = [args for name, args in later if name == "PutObject"]
        self.changed_object = puts[0][0] if puts else (self.args[0] if self.args else "")
        self.goal_pose = None
        self.reopened = False

    def begin(self, env):
        """Call after the expert prefix: fixes the GotoLocation goal pose."""
        if self.kind == "GotoLocation":
            mine = [a for a in self.episode.plan["low_actions"] if a["high_idx"] == self.index]
            self.goal_pose = end_pose(_pose(env.house), mine)
        self.held = env.house.held

    def satisfied(self, env):
        objects = env.event.metadata["objects"]
        if self.kind == "GotoLocation":
            cost = path_costs(env.house.reachable_cells, _pose(env.house))
            return cost.get(self.goal_pose, 99) < 3
        if self.kind == "PickupObject":
            return env.house.held is not None and _same(env.house.held, self.args[0])
        if self.kind == "PutObject":   # the object held when the sub-goal began, now in such a receptacle
            return any(_same(o["objectId"], self.args[1]) and
                       any(i == self.held if self.held else _same(i, self.args[0])
                           for i in (o.get("receptacleObjectIds") or []))
                       for o in objects if o.get("receptacle"))
        if self.kind == "ToggleObject":
            return any(_same(o["objectId"], self.args[0]) and o.get("isToggled") for o in objects)
        if self.kind == "SliceObject":
            return any(_same(o["objectId"], self.args[0]) and o.get("isSliced") for o in objects) or \
                any("Sliced" in o["objectId"] and _same(o["objectId"], self.args[0]) for o in objects)
        changed = {"HeatObject": env.state.heated, "CoolObject": env.state.cooled,
                   "CleanObject": env.state.cleaned}.get(self.kind)
        if changed is None:
            return False
        done = any(_same(i, self.changed_object) for i in changed)
        if self.kind == "CoolObject":
            return done and env.house.held is not None and _same(env.house.held, self.changed_object)
        return done
