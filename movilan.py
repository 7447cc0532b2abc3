"""MoViLan: the agent (Saha et al. 2021), the paper's modules glued into `MoViLan.act`.

It sees only what docs/DESIGN.md allows: RGB, depth, lastActionSuccess, a failure reason without
objectIds, its own actions and the instruction text. It never imports `house/`.

Where each module lives: mapping (Sec. 3: projection, persistent map, dead reckoning, the object
memory) in mapping.py; language understanding and LingUNet as nn.Modules in models.py; the rule tree,
A* and the composition table in planner.py; the behaviours as skills in skills.py; cross-modal
grounding and disambiguation below, then the agent.
"""
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from PIL import Image

import models
import planner
import skills
from mapping import (UNKNOWN, AlloMap, MappingConfig, ObjectMemory, Pose, changed_pixels, dead_reckon,
                     instance_stats, map_window, mark_placed, new_map, paste_window, projection_nav,
                     refine_map, register_collision, remember_objects, update_map)
from skills import INTERACTIONS, NAVIGATION, Plan, Survey


# =============================================================================================
# Cross-modal grounding (LingUNet) and disambiguation

LABEL_THRESHOLD = 0.74
"""Cosine similarity of the best visible class below which a word's object counts as "not in view"
(the best balance of right answers and right "not in view"s on tests/alternative_names_dev.tsv)."""


def word_is_blank(word):
    """Whether a word has nothing to compare: empty, or punctuation and spaces only."""
    return not any(ch.isalnum() for ch in word)


def disambiguate(word, visible_types, threshold=LABEL_THRESHOLD, encoder=None):
    """The visible class a word that names no known class means, by label comparison [MoViLan,
    "Disambiguation"]: the class whose name is most similar to the word (cosine of all-MiniLM-L6-v2
    embeddings), or None when none reaches `threshold` (not in view) or the word is punctuation."""
    types = sorted(set(visible_types))
    if not types or word_is_blank(word):
        return None
    sim = models.label_similarity([word], types, encoder)[0]          # (len(types),)
    best = int(sim.argmax())
    return types[best] if float(sim[best]) >= threshold else None


# Pixel comparison [MoViLan, "Disambiguation"]: backbone embeddings of reference images of the word
# against crops of the visible instances. The paper searches the web for the references; offline they
# come from an image bank folder, DIR/<word>/*.png (the default one is made by `python train.py lingunet`
# from crops of rooms('training') renders; point --image-bank at real photos to use those).
DEFAULT_IMAGE_BANK = Path.home() / ".cache" / "movilan-pytorch" / "image_bank"
PIXEL_THRESHOLD = 0.5
"""Mean cosine similarity to the references below which no visible instance is the word's object (a round
value, not tuned)."""


def bank_images(bank, word):
    """The reference images of a word, (N, H, W, 3) uint8 arrays, or None when the bank has no folder
    for it. Raises ValueError (one line naming the folder) when the folder holds no PNG."""
    folder = Path(bank) / models.normalize_word(word)
    if not folder.is_dir():
        return None
    paths = sorted(folder.glob("*.png"))
    if not paths:
        raise ValueError(f"image bank folder {folder} holds no .png image")
    return [np.asarray(Image.open(q).convert("RGB")) for q in paths]


def pixel_similarity(backbone, references, crops, size=96):
    """(len(crops),) mean over the references of the cosine similarity of backbone embeddings."""
    ref = models.image_embeddings(backbone, references, size)             # (R, 1280)
    crop = models.image_embeddings(backbone, crops, size)                 # (C, 1280)
    return (crop @ ref.T).mean(1)                                         # (C,)


def instance_crops(rgb, instances, ids):
    """The bounding-box crop of each instance id in the frame."""
    out = []
    for i in ids:
        ys, xs = np.nonzero(instances == i)
        out.append(rgb[ys.min():ys.max() + 1, xs.min():xs.max() + 1])
    return out


def disambiguate_by_pixels(backbone, word, rgb, instances, candidate_ids, bank=DEFAULT_IMAGE_BANK,
                           threshold=PIXEL_THRESHOLD):
    """The visible instance most like the bank's images of `word`, or None (no references for the word,
    no candidate, or none similar enough)."""
    ids = [i for i in candidate_ids if (instances == i).any()]
    if word_is_blank(word) or not ids:
        return None
    references = bank_images(bank, word)
    if references is None:
        return None
    sim = pixel_similarity(backbone, references, instance_crops(rgb, instances, ids))
    best = int(sim.argmax())
    return ids[best] if float(sim[best]) >= threshold else None


# LingUNet grounding [MoViLan Sec. 5]: when more than one instance of the wanted type is in view, the
# instance of the segmentation with the largest share of LingUNet's probability mass is the one meant.
# A LingUNet trained with the segmentation's classes (LingUNetConfig.classes, ours) also reads the
# U-Net's class per pixel, the one the agent's segmentation computes for the frame anyway.
DEFAULT_SEGMENTER = Path(__file__).resolve().parent / "checkpoints" / "seg.pt"


class GroundingModel(NamedTuple):
    backbone: "models.EfficientNetLite0"   # frozen ImageNet weights (the pass segmentation shares)
    lingunet: "models.LingUNet"
    segmenter: "models.SegmentationUNet | None" = None   # the class map's source, when LingUNet reads one


def load_grounding(path, backbone=None, segmenter=DEFAULT_SEGMENTER):
    """LingUNet from `python train.py lingunet`'s checkpoint, on the pip package's backbone; when it
    reads the segmentation's classes, also the U-Net of `segmenter` (a path or a loaded model), whose
    classes must be the ones LingUNet was trained with. `segmenter=None`: the class map is always
    painted from instances the caller hands over (the agent's, or the + GTSeg ground truth)."""
    if backbone is None:
        backbone = models.load_efficientnet_lite0(models.EfficientNetLite0()).eval()
    lingunet = models.load_lingunet(path)
    if not lingunet.cfg.classes or segmenter is None:
        return GroundingModel(backbone, lingunet)
    if not isinstance(segmenter, torch.nn.Module):
        segmenter = models.load_segmentation_unet(segmenter)
    if tuple(segmenter.cfg.classes) != tuple(lingunet.cfg.classes):
        raise ValueError(f"{path}: LingUNet was trained on another segmentation's classes "
                         f"({len(lingunet.cfg.classes)} against the U-Net's {len(segmenter.cfg.classes)})")
    return GroundingModel(backbone, lingunet, segmenter)


def instance_classes(instances, instance_types, class_names):
    """(H, W) class ids (index into class_names, -1: none) painted from an instance segmentation, e.g.
    the agent's `segment` output: the `classes` argument of `ground` without a second U-Net pass."""
    index = {name: k for k, name in enumerate(class_names)}
    instances = np.asarray(instances)
    lookup = np.full(int(instances.max()) + 1, -1, dtype=np.int64)
    for i, t in instance_types.items():
        if 0 <= i < len(lookup):
            lookup[i] = index.get(t, -1)
    lookup[0] = -1
    return lookup[instances]


@torch.no_grad()
def grounding_map(model, rgb, words, features=None, classes=None, depth=None):
    """(H, W) probability over the frame's pixels of being the object the labelled words mean.
    rgb (H, W, 3) uint8; words: [(word, slot label)]; features: the backbone maps at strides 2..32
    if the segmentation pass already made them; classes: the segmentation U-Net's class id per
    pixel (H, W) if already computed (`SegmentationUNet.classify`), else LingUNets that read it run
    model.segmenter on the frame (with `depth`, (H, W) metres, for a U-Net that reads it)."""
    cfg = model.lingunet.cfg
    x = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None]     # (1, 3, H, W)
    if features is None:
        features = models.backbone_features(model.backbone, x, cfg.encoder_size)
    shares = None
    if cfg.classes:
        if classes is None:
            classes = model.segmenter.classify(x, depth=None if depth is None else torch.as_tensor(depth)[None])[0]
        shares = models.class_fractions(torch.as_tensor(np.asarray(classes), dtype=torch.long)[None],
                                        len(cfg.classes), features[1].shape[-2:])      # (1, n, h, w)
    ids, mask = models.encode_grounding_text([([w for w, _ in words], [s for _, s in words])], cfg)
    logits = model.lingunet(features[1:5], ids, mask, shares)                 # (1, h, w)
    return models.LingUNet.probabilities(logits, rgb.shape[:2])[0]          # (H, W)


def ground(model, rgb, words, instances, instance_types, candidate_types, features=None, classes=None, depth=None):
    """The instance id the labelled words [(word, slot)] refer to among the instances of
    candidate_types in view (instances: (H, W) ids; instance_types: id -> type), or None when none
    is in view. One candidate is returned without running LingUNet. features / classes: the
    backbone maps and the U-Net's class ids of this frame when the caller has them, depth its (H, W)
    metres (see grounding_map)."""
    present = set(np.unique(instances).tolist())
    ids = sorted(i for i, t in instance_types.items() if t in set(candidate_types) and i in present)
    if len(ids) <= 1:
        return ids[0] if ids else None
    p = grounding_map(model, rgb, words, features, classes, depth)
    mass = models.instance_mass(p, torch.from_numpy(np.asarray(instances)), max(present) + 1)
    return max(ids, key=lambda i: float(mass[i]))



# =============================================================================================
# The agent: MoViLan.act(observation, memory) -> (action, memory)
#
# The agent keeps everything it knows in its memory (passed in and returned, never on `self`): the
# dead-reckoned pose, the persistent map (mapping.py), the object memory, the behaviours of the
# instruction (planner.py's rule tree) and where it is in them (skills.Plan). Each behaviour becomes a
# short list of operations (planner.compose), each run by one skill (skills.py) in a few low-level
# actions: A* over the agent's own map to a pose from which the object is in view within reach, the
# horizon turned towards it, then (action, pixel mask) from its own instance segmentation (Sec. 3.5).

@dataclass
class AgentConfig:
    reach: float = 1.5
    """Metres (horizontal, from the agent's axis) within which an object can be interacted with (ALFRED's
    visibility distance)."""
    reach_margin: float = 0.05
    """Metres inside `reach` a pixel must lie to count as within reach (ours: THOR measures to the
    object's nearest point, the agent to a pixel's)."""
    stand_min: float = 0.5
    """Closest a planning goal puts the agent to an object (metres, ours)."""
    stand_max: float = 1.25
    """Farthest a planning goal puts the agent from an object (metres, ours: a margin inside `reach`)."""
    min_pixels: int = 24
    """Pixels within reach an instance needs before the agent interacts with it, and pixels a sighting needs
    to enter the object memory (ours: the learned segmentation's specks of a few pixels are mostly wrong)."""
    receptacle_pixels: int = 150
    """Pixels within reach a receptacle needs before the agent puts into, opens or closes it (ours: from
    within reach a bin, a bowl or a drawer front covers several hundred pixels, and smaller specks of these
    types in the learned segmentation are mostly a thing beside them); also the pixels a sighting of a
    mapping.BIG_TYPES type needs to enter the object memory."""
    merge_distance: float = 0.4
    """Two sightings of one type closer than this (metres) are one object in the object memory, and a thing
    put down is the entry this near the pixels the put changed (ours)."""
    explore_spacing: float = 1.5
    """A place is unexplored when no panorama was taken within this many metres of it (ours)."""
    panorama_spacing: float = 0.5
    """A panorama is taken again only this many metres from every earlier one (ours)."""
    behaviour_steps: int = 160
    """Steps one behaviour may take before the agent gives it up and goes on (ours)."""
    search_steps: int = 30
    """Steps a search may spend walking to one closed container to open it before it goes on (ours)."""
    narrow_steps: int = 100
    """Steps of a behaviour after which a pickup takes a lower-ranked type in view even though the search
    for the likelier ones has not ended (ours)."""
    max_retries: int = 3
    """Failed interactions of one operation retried from another pose before the behaviour is given up (ours)."""
    max_handovers: int = 400
    """Operations that finish without acting, run one after another within one step, before the agent
    stops (a bound that no instruction reaches; ours)."""
    start_horizon: float = 30.0
    """ALFRED's episodes start looking 30 degrees down."""
    horizons: tuple = (-30.0, 60.0)
    """The camera horizon range (THOR: up to 30 up, 60 down)."""
    max_face_down: float = 45.0
    """Degrees down the camera turns at most to face an object from a planning goal (ours)."""
    look_step: float = 15.0
    """LookUp / LookDown step in degrees (ALFRED's 15)."""
    max_off: float = 25.0
    """Degrees off the heading a planning goal may leave an object (within the camera's 30-degree half field
    of view, with a margin for the object's size; ours)."""
    floor_ratio: float = 2.0
    """A cell is free when its floor hits outnumber its object hits this many times (projection rule, ours)."""
    place_radius: float = 0.6
    """Metres from an operation's place within which an instance counts as there, when the place says no
    radius (ours)."""
    placed_radius: float = 0.3
    """Metres within which an instance is the one the agent put down itself (ours)."""
    ruled_out_radius: float = 0.3
    """Metres within which a sighting is the one THOR refused an action on (ours)."""
    destination_radius: float = 0.35
    """Metres (across the floor) from a remembered receptacle within which an object counts as lying in it
    (skills.destination; ours: a bin's, a box's or a bowl's half width)."""
    piece_radius: float = 0.3
    """Metres from where the agent cut within which it takes the pieces (a sliced apple's pieces lie within
    about 0.15 m of the whole's centre; ours)."""
    piece_pixels: int = 4000
    """At most this many pixels for an instance the agent takes for a piece whatever its class (a piece is
    small; a shelf, a counter or a microwave is not; ours)."""
    piece_ruled_out: float = 0.15
    """Metres within which an instance is one THOR said is not a piece (ours)."""
    put_pixels: int = 5
    """Changed pixels a put needs before the agent takes them for the thing it put down (a piece of potato at
    the back of a microwave shows a dozen; ours)."""
    stowed_radius: float = 0.15
    """Metres from the centre of what a put changed within which the agent takes an instance of any class for
    the piece it put into a fridge or a microwave (what else is in there lies farther; ours)."""
    stowed_search: float = 1.2
    """Metres from where a heat / cool / clean put the thing within which its pickup looks for it (ours)."""
    stowed_height: float = 1.0
    """Height (metres) recorded for the thing taken out by the pixels its put changed (ours)."""
    unseen_height: float = 0.9
    """Height (metres) assumed for a stowed thing or a piece not seen yet, to face its place (ours)."""
    basin_radius: float = 0.8
    """Metres from the basin within which its faucet is the one that runs water into it (ours)."""
    open_radius: float = 0.6
    """Metres within which a sighting of a drawer or a cabinet is the one the agent opened (ours)."""
    appliance_open_radius: float = 1.0
    """The same for a fridge or a microwave, whose centre moves with its door (ours)."""
    stack_gap: float = 0.15
    """Metres of height within which an opened drawer or cabinet is the one seen (stacked ones differ; ours)."""
    face_margin: float = 0.1
    """Metres before a door's median depth beyond which its mask keeps pixels (skills.face_mask; ours)."""
    face_pixels: int = 10
    """Pixels a door's face needs, else its whole mask is used (ours)."""
    rules_off: frozenset = frozenset()
    """Rule groups (skills.RULE_GROUPS) switched off, to measure what each is worth (docs/agent_rules.md;
    `eval.py --rules-off`). "segmentation_trust" off sets min_pixels and receptacle_pixels to 1."""
    rules_on: frozenset = frozenset()
    """Rule groups that are off unless named here: "disambiguation" (the paper's call at run time)."""

    def __post_init__(self):
        unknown = sorted((set(self.rules_off) | set(self.rules_on)) - set(skills.RULE_GROUPS))
        if unknown:
            raise ValueError(f"AgentConfig: unknown rule group {unknown[0]!r} (known: {', '.join(skills.RULE_GROUPS)})")
        self.rules_off, self.rules_on = frozenset(self.rules_off), frozenset(self.rules_on)
        if "segmentation_trust" in self.rules_off:   # every speck of the segmentation is an object
            self.min_pixels = self.receptacle_pixels = 1


class LastAction(NamedTuple):
    """The agent's last action: its name and, for an interaction, the type and centre it aimed at."""
    name: str
    target: str = ""
    x: float = 0.0
    z: float = 0.0
    y: float = 0.0


@dataclass
class Memory:
    """Everything the agent carries from one step to the next (returned by `act`, never kept on the agent)."""
    pose: Pose
    amap: AlloMap
    nav: np.ndarray
    """(M, M) int8 map labels kept across the episode, the planner's map (UNKNOWN, NAVIGABLE, TARGET, OBSTACLE)."""
    behaviours: list
    plan: Plan = field(default_factory=Plan)
    objects: ObjectMemory = field(default_factory=ObjectMemory)
    survey: Survey = field(default_factory=Survey)
    held: str = ""
    last: LastAction = None
    """The last action (None before the first)."""
    frame: object = None
    """The RGB frame the last action was chosen on (a put's changed pixels are measured against it)."""
    steps: int = 0
    log: list = field(default_factory=list)
    """(step, behaviour index, message) of what the agent decided; `eval.py` prints it."""
    failed_behaviours: list = field(default_factory=list)
    """(behaviour index, reason) of behaviours given up."""
    segmentation: tuple = None
    """(instances, instance types) of the last frame as this agent segmented it: kept for whoever traces a
    run (eval.py's trace hook), never read by the agent itself."""


def copy_memory(memory):
    """A memory whose records can change without changing `memory` (the object entries are copied
    where they change: mapping.remember_objects)."""
    return replace(memory, plan=replace(memory.plan, path=list(memory.plan.path), tried=set(memory.plan.tried),
                                        searched=set(memory.plan.searched)),
                   objects=replace(memory.objects, opened=list(memory.objects.opened)),
                   survey=replace(memory.survey, panoramas=list(memory.survey.panoramas),
                                  level_panoramas=list(memory.survey.level_panoramas)),
                   log=list(memory.log), failed_behaviours=list(memory.failed_behaviours))


def agree_on_objects(behaviours):
    """A pickup's ranked types re-ordered by the next behaviour that handles the held object (a put, heat,
    cool, clean), when that one's first type is among them: a later sentence often names the object more
    precisely ("the bottle" ... "leave the spraybottle")."""
    out = list(behaviours)
    for i, b in enumerate(out):
        if b.subgoal != "PickupObject" or not b.objects or len(b.objects[0]) == 1:
            continue
        mine = tuple(b.objects[0])
        for later in out[i + 1:]:
            if later.subgoal == "PickupObject":
                break
            if later.subgoal in ("PutObject",) + skills.STATE_CHANGES and later.objects:
                theirs = [t for t in later.objects[0] if t in mine or not mine]   # no name: the later one's
                if theirs and (not mine or theirs[0] != mine[0]):
                    ranked = tuple(theirs) + tuple(t for t in mine if t not in theirs)
                    close = (min(len(theirs), later.close[0]) if later.close else 1,) + tuple(b.close[1:])
                    out[i] = replace(b, objects=(ranked,) + tuple(b.objects[1:]), close=close)
                break
    return out


def interaction_target(b):
    """The types a manipulation behaviour walks up to first (what a GotoLocation before it should reach)."""
    return next((op.types for op in planner.compose(b) if op.kind not in ("look", "goto")), ())


class MoViLan:
    """The agent. `start(task_desc, high_descs)` parses the instruction and returns the first memory;
    `act(observation, memory) -> (action, memory)`, the action a navigation name, 'Stop', or
    (interaction name, (H, W) bool mask). The observation holds what docs/DESIGN.md allows ('rgb',
    'depth', 'lastActionSuccess', 'errorMessage'); the +GTSeg ablation adds 'instances' /
    'instance_types', the +PerfectMap one 'true_map' (the true egocentric window, heading up)."""

    def __init__(self, cfg=None, map_cfg=None, language=None, gcn=None, segmenter=None, graph=None, grounding=None,
                 image_bank=None):
        self.cfg = cfg or AgentConfig()
        self.map_cfg = map_cfg or MappingConfig()
        self.language, self.gcn, self.segmenter, self.graph = language, gcn, segmenter, graph
        self.grounding = grounding   # a GroundingModel (load_grounding): picks one of several same-type instances
        self.image_bank = image_bank   # a folder of reference pictures per word, for disambiguated()

    # -- the instruction -------------------------------------------------------------------------
    def start(self, task_desc="", high_descs=(), behaviours=None):
        """The first memory. `behaviours` (a list of planner.Behaviour) skips the language module (tests,
        sub-goal replays with a given parse); otherwise the rule tree reads the sentences."""
        if behaviours is None:
            behaviours = self.read(task_desc, high_descs)
        m = self.map_cfg.map_size
        pose = Pose(0, 0, 0.0, self.cfg.start_horizon)
        return Memory(pose=pose, amap=new_map(self.map_cfg), nav=np.zeros((m, m), np.int8),
                      behaviours=agree_on_objects(behaviours) if skills.rule(self, "ranked_types") else behaviours)

    def read(self, task_desc, high_descs):
        """Sentences -> behaviours (planner.behaviours_for_annotation: BERT parse, then the rule tree)."""
        if self.language is None:
            raise ValueError("the agent has no language module: pass language=(model, tokenizer) "
                             "(python train.py lang writes checkpoints/lang.pt)")
        model, tokenizer = self.language
        per_sentence = planner.behaviours_for_annotation(model, tokenizer, task_desc, list(high_descs), self.graph)
        return [b for sentence in per_sentence for b in sentence]

    def witness(self, observation, memory, action, held=""):
        """Take an action someone else chose (the expert prefix of a sub-goal evaluation) as the agent's
        own: dead reckoning, the map and the object memory follow it; `held`: the type now in hand."""
        last = LastAction(action) if action in NAVIGATION else None
        mem, _, _ = self.perceive(observation, replace(memory, last=last))
        mem.held, mem.last = held, last
        return mem

    def follow(self, memory, behaviours):
        """The memory with new behaviours to run (what it knows of the room kept)."""
        plan = replace(memory.plan, ops=[], index=-1, at=0, path=[], tried=set(), searched=set(),
                       behaviour_start=memory.steps)
        return replace(memory, behaviours=list(behaviours), plan=plan,
                       survey=replace(memory.survey, turns=0, surveyed=True))

    # -- one step -------------------------------------------------------------------------------
    def act(self, observation, memory):
        """The next action (Sec. 3.5's loop): perceive, then run the current behaviour's operations until
        one acts; a behaviour that runs out of operations or steps hands over to the next."""
        cfg = self.cfg
        mem, view, stats = self.perceive(observation, memory)
        mem.steps += 1
        mem.segmentation = (view["instances"], view["instance_types"])
        action = None
        for _ in range(cfg.max_handovers):
            plan = mem.plan
            if plan.index < 0 or plan.at >= len(plan.ops) or mem.steps - plan.behaviour_start > cfg.behaviour_steps:
                if plan.index >= 0 and plan.at < len(plan.ops):
                    mem = skills.give_up(mem, "behaviour step limit")
                mem = self.next_behaviour(mem)
                if mem.plan.index >= len(mem.behaviours):
                    break
                continue
            action, mem = skills.run(self, mem, view, stats)
            if action is not None:
                break
        if action is None:
            action = "Stop"
        if isinstance(action, str):
            mem.last = LastAction(action)
            return action, mem
        mem.last = LastAction(action.name, action.target, action.x, action.z, action.y)
        return (action.name, action.mask), mem

    def perceive(self, observation, memory):
        """Dead reckoning, the persistent map and the object memory after one observation; the skills'
        success tests on the last interaction. (memory, the view with its segmentation, its sightings)."""
        cfg = self.cfg
        mem = copy_memory(memory)
        success = bool(observation["lastActionSuccess"])
        name = mem.last.name if mem.last else ""
        if name == "MoveAhead" and not success:
            mem.amap = register_collision(mem.amap, mem.pose)
            mem.plan.path = []
        mem.pose = dead_reckon(mem.pose, mem.last, success, cfg)
        if name in INTERACTIONS:
            mem = skills.after(self, mem, success, observation.get("errorMessage", ""))
        if name == "PutObject" and success and mem.frame is not None:
            mem = skills.remember_put(self, mem, changed_pixels(mem.frame, observation["rgb"], observation["depth"]),
                                      observation["depth"])
        mem.frame = observation["rgb"]
        view = self.segmented(observation)
        mem.amap = update_map(mem.amap, view, mem.pose, self.map_cfg)
        mem.nav = self.refresh_nav(mem, view)
        stats = instance_stats(view, mem.pose, cfg.reach - cfg.reach_margin, self.map_cfg)
        objects = mem.objects
        objects.entries = remember_objects(objects.entries, stats, cfg.min_pixels, cfg.receptacle_pixels,
                                           cfg.merge_distance)
        if objects.placing:
            objects.entries = mark_placed(objects.entries, stats, *objects.placing, radius=cfg.merge_distance)
            objects.placing = ()
        return mem, view, stats

    def segmented(self, observation):
        """The observation with its instance segmentation: the agent's U-Net's, or the + GTSeg ground truth."""
        view = dict(observation)
        if "instances" not in view:
            if self.segmenter is None:
                raise ValueError("the agent has no segmentation: pass segmenter= or observations with "
                                 "'instances' / 'instance_types' (the +GTSeg ablation)")
            view["instances"], view["instance_types"] = self.segmenter(observation["rgb"], observation["depth"])
        return view

    def refresh_nav(self, mem, view):
        """The planner's map: the projection's labels, with the GCN's refined egocentric window (Sec. 3.3)
        pasted in, or, for + PerfectMap, the true window where the GCN would be called."""
        nav = projection_nav(mem.amap, self.cfg)
        if "true_map" in view:
            return paste_window(np.where(mem.nav != UNKNOWN, mem.nav, nav), np.asarray(view["true_map"]), mem.pose)
        if self.gcn is not None:
            p, collision, visited = map_window(mem.amap, mem.pose, "none", self.map_cfg)
            labels, _ = refine_map(self.gcn, p, collision, visited)
            return paste_window(nav, labels, mem.pose)
        return nav

    # -- the plan rules: which behaviour runs next, and with which operations --------------------
    def next_behaviour(self, mem):
        """Start the next behaviour: its operations from the composition table, with two rules of the rule
        tree's navigation stack: a Navigate sentence is walked only when no later behaviour names a target
        (targeted navigation to it replaces the step-by-step route), and a GotoLocation walks to what the
        next behaviour handles."""
        plan = mem.plan
        plan.index += 1
        plan.at, plan.path, plan.tried, plan.searched, plan.retries, plan.walked, plan.wide = 0, [], set(), set(), 0, 0, False
        plan.behaviour_start = plan.op_start = mem.steps
        if plan.index >= len(mem.behaviours):
            plan.ops = []
            return mem
        b, later = mem.behaviours[plan.index], mem.behaviours[plan.index + 1:]
        plan.ops = planner.compose(b)
        targeted = skills.rule(self, "targeted_navigation")
        if targeted and b.subgoal == "Navigate" and any(interaction_target(x) or x.subgoal == "GotoLocation" for x in later):
            plan.ops = []
        if not plan.ops and b.subgoal != "Navigate":
            mem.failed_behaviours.append((plan.index, b.note or "nothing doable in the sentence"))
        skills.note(mem, f"behaviour {b.subgoal} {b.objects} ({b.branch}): {b.sentence!r}")
        if b.subgoal == "GotoLocation":
            plan.hint = tuple(b.objects[0]) if b.objects else ()
            nxt = next((x for x in later if x.subgoal != "GotoLocation"), None)
            target = interaction_target(nxt) if nxt is not None else ()
            if targeted and target and not set(target) & {mem.held}:
                plan.ops = [planner.Op("goto", "", tuple(target) + tuple(plan.ops[0].types))]
        return mem

    # -- cross-modal grounding (Sec. 5), called by the skills --------------------------------------
    def grounded(self, mem, view, kind, fits):
        """Of 2+ instances of `kind` within reach ((score, id, x, z, y) each), the one the sentence's words
        refer to (LingUNet, Sec. 5: "the mug to the left of the coffee machine"), or None when the agent has
        no grounding model or the sentence says nothing that tells them apart (no relation or landmark
        words)."""
        b = mem.behaviours[mem.plan.index]
        words = getattr(b, "words", {}) or {}
        if self.grounding is None or not any(words.get(s) for s in ("target_rel", "refinement_obj", "target_attri")):
            return None
        labelled = [(w, s) for s in models.GROUNDING_SLOTS for w in words.get(s, [])]
        ids = {f[1] for f in fits}
        instances = np.asarray(view["instances"])
        names = self.grounding.lingunet.cfg.classes   # the U-Net's classes, checked equal at load
        classes = instance_classes(instances, view["instance_types"], names) if names else None
        chosen = ground(self.grounding, np.asarray(view["rgb"]), labelled, np.where(np.isin(instances, list(ids)),
                        instances, 0), {k: kind for k in ids}, [kind], classes=classes)
        skills.note(mem, f"grounding: {len(fits)} {kind}s in reach, the words pick {chosen}")
        return next((f for f in fits if f[1] == chosen), None)

    def disambiguated(self, mem, op, view=None):
        """The paper's disambiguation (Sec. 5, "Disambiguation"), called when a search found none of the
        operation's types: the type the agent has seen whose name is most like the argument's words (label
        comparison, `disambiguate`), else the instance in view most like the image bank's pictures of the
        words (`disambiguate_by_pixels`, when the agent has a bank and a grounding backbone). None when
        neither finds one, or the sentence gave no words for the argument."""
        b = mem.behaviours[mem.plan.index]
        arg = next((i for i, ranked in enumerate(b.objects) if tuple(ranked) == tuple(op.types)), None)
        words = (getattr(b, "words", {}) or {}).get({0: "object", 1: "place"}.get(arg), [])
        phrase = " ".join(words)
        seen = sorted({o.kind for o in mem.objects.entries} - set(op.types))
        if not phrase or not seen:
            return None
        found = disambiguate(phrase, seen)
        if found is None and self.image_bank is not None and self.grounding is not None and view is not None:
            kinds = view["instance_types"]   # {instance id: type}
            ids = [k for k, t in kinds.items() if t in seen]
            chosen = disambiguate_by_pixels(self.grounding.backbone, phrase, np.asarray(view["rgb"]),
                                            np.asarray(view["instances"]), ids, self.image_bank)
            found = kinds.get(chosen)
        return found
