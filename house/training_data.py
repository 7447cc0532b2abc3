"""Training data as train.py's subcommands assemble it from the house's ground-truth samples and from
ALFRED's and MoViLan's files:

    repair_labels, label_ids   JointBERT's intent and slot ids of slot-labelled sentences, misspelt
                               labels of the MoViLan corpus read as the label they are one typo from
    dihedral                   the 8 symmetries of the square, on the mapping GCN's panoramas
    SegBuffer, empty_buffer,   the segmentation U-Net's replay buffer of rendered frames (the frozen
    render_into, sample_points encoder's maps, RGB, class labels), the pixels each step is scored on,
    seg_dev_scores             and the figures on frames of rooms('dev') its checkpoint stores
    GroundingSet, grounding_tensors, collect_crops, write_image_bank
                               LingUNet's referring expressions (house/grounding_data.py) with the
                               backbone maps of their frames, and crops of the larger instances for
                               the image bank of pixel comparison
    training_trajectories, chosen_annotations, aligned_words, plan_statistics, condense, choose_threshold
                               the knowledge graph's material: ALFRED's trajectories of rooms('training')
                               (a truncated or broken input stops the run, naming the file and line),
                               the annotations it is mined from, their sentences lined up with the gold
                               sub-goals (the names each sentence gives), where the plans find
                               pickupable objects and what they open, the clusters of relation words

The networks and the similarity are handed in (a model with `encode`, functions); of the agent only
planner.py's rule tree is imported, to line sentences up with sub-goals. No function here trains anything.
"""
import collections
import difflib
import math
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F

import planner
from house import grounding_data
from house.materials import DEFAULT_LOOK
from house.alfred import gold_subgoals, read_trajectories, trajectory_room
from house.config import room_number, rooms
from house.samples import appearance_jitter, class_labels, perception_frames


# ---------------------------------------------------------------------------------------------
# JointBERT's targets [JointBERT §3.2]: one intent per sentence, one slot per word.

def repair_labels(unknown: set[str], labels: list[str]) -> dict[str, str]:
    """Misspelt label -> the one known label it is closest to (difflib ratio >= 0.85, e.g.
    'refinemet_rel' -> 'refinement_rel'); a label near none, or near two, stays unknown."""
    out = {}
    for s in unknown:
        close = difflib.get_close_matches(s, labels, n=2, cutoff=0.85)
        if len(close) == 1 or (len(close) == 2 and difflib.SequenceMatcher(None, s, close[0]).ratio()
                                > difflib.SequenceMatcher(None, s, close[1]).ratio() + 0.05):
            out[s] = close[0]
    return out


def label_ids(examples: list, cfg, name: str) -> tuple[list, torch.Tensor, list[list[int]]]:
    """Intent ids (N,) and slot ids per word of slot-labelled sentences (models.SlotExample) for the
    labels of cfg (a models.JointBertConfig); unknown slot labels become -100 (no loss).

    Sentences whose intent is not one of cfg.intent_labels are dropped. Both are reported
    in one line (the MoViLan train split has a few misspelt slot labels, e.g. 'refinemet_rel').
    """
    intents = {label: i for i, label in enumerate(cfg.intent_labels)}
    slots = {label: i for i, label in enumerate(cfg.slot_labels)}
    kept = [ex for ex in examples if ex.intent in intents]
    notes = []
    if len(kept) < len(examples):
        notes.append(f"dropped {len(examples) - len(kept)} sentences whose intent is not one of "
                     f"{cfg.intent_labels}")
    repairs = repair_labels({s for ex in kept for s in ex.slots if s not in slots}, cfg.slot_labels)
    if repairs:
        slots.update({typo: slots[label] for typo, label in repairs.items()})
        n = sum(s in repairs for ex in kept for s in ex.slots)
        notes.append(f"read {n} misspelt slot labels as the label they are one typo away from ("
                     + ", ".join(f"{a}->{b}" for a, b in sorted(repairs.items())[:4])
                     + (", ..." if len(repairs) > 4 else "") + ")")
    unknown = sorted({s for ex in kept for s in ex.slots if s not in slots})
    if unknown:
        n = sum(s not in slots for ex in kept for s in ex.slots)
        notes.append(f"left {n} words with a label outside the {len(cfg.slot_labels)} slots out of the "
                     f"slot loss ({', '.join(unknown[:4])}{', ...' if len(unknown) > 4 else ''})")
    if notes:
        print(f"{name}: " + "; ".join(notes))
    intent_ids = torch.tensor([intents[ex.intent] for ex in kept], dtype=torch.long)
    slot_ids = [[slots.get(s, -100) for s in ex.slots] for ex in kept]
    return kept, intent_ids, slot_ids


# ---------------------------------------------------------------------------------------------
# The mapping GCN's panoramas (house.samples.map_arrays) are augmented by the square's symmetries.

def dihedral(x: torch.Tensor, k: int) -> torch.Tensor:
    """One of the 8 symmetries of the square on (B, s, s, ...) maps: a 4-view panorama looks the
    same turned by 90 degrees or mirrored, so each is a valid training sample."""
    x = torch.rot90(x, k % 4, dims=(1, 2))
    return torch.flip(x, dims=(2,)) if k >= 4 else x


# ---------------------------------------------------------------------------------------------
# The segmentation U-Net's replay buffer: frames are costly to render and encode, so each is
# rendered once, kept with its encoder maps, and trained on about batch_size / new_frames times.

class SegBuffer(NamedTuple):
    """The replay buffer, preallocated: slot i holds one frame."""
    feats: list               # the frozen encoder's maps [(N, C_i, h_i, w_i)], fp16
    rgb: torch.Tensor         # (N, 3, H, W) uint8, as the model saw it (jittered or not)
    depth: torch.Tensor       # (N, H, W) metres, fp16, for a U-Net with a depth branch (else empty)
    labels: torch.Tensor      # (N, ceil(H/2), ceil(W/2)) int64 class ids
    filled: list              # [number of slots filled]


def empty_buffer(model, size: int, side: int) -> SegBuffer:
    """A buffer of `size` frames of side x side pixels, with room for each map of model.encode (none when
    the backbone is trained: its maps change every step)."""
    with torch.no_grad():
        shapes = [] if model.cfg.finetune_encoder else [f.shape[1:] for f in model.encode(torch.zeros(1, 3, side, side))]
    return SegBuffer([torch.zeros(size, *s, dtype=torch.half) for s in shapes],
                     torch.zeros(size, 3, side, side, dtype=torch.uint8),
                     torch.zeros(size if model.depth_branch is not None else 0, side, side, dtype=torch.half),
                     torch.zeros(size, -(-side // 2), -(-side // 2), dtype=torch.int64), [0])


def render_into(buffer: SegBuffer, model, frames, classes, rng, new_frames: int, jitter_p: float) -> None:
    """Render new_frames frames (jittered with probability jitter_p), encode them in one batch with
    model.encode and put them in free slots of the buffer, or over random old ones once it is full."""
    rgbs, labels, depths = [], [], []
    for _ in range(new_frames):
        f = next(frames)
        depths.append(torch.from_numpy(f.depth))
        rgbs.append(appearance_jitter(f.rgb, f.entity, rng) if rng.random() < jitter_p else f.rgb)
        labels.append(torch.from_numpy(class_labels(f, classes)[::2, ::2]))
    x = torch.from_numpy(np.stack(rgbs)).permute(0, 3, 1, 2)                 # (n, 3, H, W) uint8
    with torch.no_grad():
        feats = model.encode(x.float()) if buffer.feats else []
    n, size = buffer.filled[0], len(buffer.rgb)
    slots = torch.arange(n, min(n + len(rgbs), size))
    slots = torch.cat([slots, torch.from_numpy(rng.integers(size, size=len(rgbs) - len(slots)))])
    buffer.filled[0] = min(n + len(rgbs), size)
    for level, f in zip(buffer.feats, feats):
        level[slots] = f.half()
    buffer.rgb[slots] = x
    if len(buffer.depth):
        buffer.depth[slots] = torch.stack(depths).half()
    buffer.labels[slots] = torch.stack(labels)


def sample_points(labels: torch.Tensor, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """n pixels per frame of labels (B, H, W): n/2 uniform, n/2 with each class present equally
    likely (small objects get their share). Returns points (B, n, 2) (row, col), targets (B, n)."""
    b, h, w = labels.shape
    flat = labels.flatten(1)                                                   # (B, H*W)
    counts = torch.zeros(b, int(flat.max()) + 1).scatter_add_(1, flat, torch.ones_like(flat, dtype=torch.float))
    balanced = torch.multinomial(1.0 / counts.gather(1, flat), n - n // 2, replacement=True)
    uniform = torch.randint(0, h * w, (b, n // 2))
    idx = torch.cat([uniform, balanced], 1)                                    # (B, n)
    return torch.stack([idx // w, idx % w], -1), flat.gather(1, idx)


def seg_dev_scores(model, classes, n: int, seed: int, look: str = DEFAULT_LOOK) -> dict:
    """Pixel accuracy and mIoU (classes present) of model.classify on n frames of rooms('dev') in the house's
    `look`, plain and jittered: the figures train.py seg stores in its checkpoint."""
    k = len(classes)
    conf = {"plain": np.zeros(k * k, np.int64), "jitter": np.zeros(k * k, np.int64)}
    rng = np.random.default_rng(seed)
    model.eval()
    for f in perception_frames("dev", n, seed, look=look):
        labels = class_labels(f, classes).ravel()
        for mode in conf:
            rgb = f.rgb if mode == "plain" else appearance_jitter(f.rgb, f.entity, rng)
            pred = model.classify(torch.from_numpy(rgb).permute(2, 0, 1)[None],
                                  depth=torch.from_numpy(f.depth)[None])[0].numpy().ravel()
            conf[mode] += np.bincount(labels * k + pred, minlength=k * k)
    out = {}
    for mode, c in conf.items():
        c = c.reshape(k, k)
        inter, gt, pred = np.diag(c), c.sum(1), c.sum(0)
        present = gt > 0
        out[mode] = {"pixel_accuracy": float(inter.sum() / c.sum()),
                     "miou": float((inter[present] / (gt + pred - inter)[present]).mean())}
    return out


# ---------------------------------------------------------------------------------------------
# LingUNet's expressions: the backbone runs once per frame (a frame gives about 2 expressions), and
# the candidate masks are pooled to the stride-4 grid the choice loss reads.

class GroundingSet(NamedTuple):
    features: list            # 4 tensors (N_frames, C_i, h_i, w_i) float16: the backbone maps
    frame: torch.Tensor       # (N,) frame index of each expression
    texts: list               # (words, slots) per expression
    masks: list               # (n_candidates, h_1, w_1) float16 per expression: area-pooled candidate masks
    target: torch.Tensor      # (N,) index of the target among its candidates
    examples: list            # the GroundingExamples (frames dropped for the training set)
    classes: torch.Tensor | None = None   # (N_frames, n_classes, h_1, w_1) float16: the U-Net's class shares, or None


def grounding_tensors(split: str, n: int, seed: int, encode, keep_frames: bool = False, bank: dict | None = None,
                      bank_per_type: int = 0, size: int | None = None, look: str = DEFAULT_LOOK) -> GroundingSet:
    """Generate n expressions of rooms(split), encode each frame once, pool the candidate masks to the
    stride-4 grid. `encode(x, depth)`, x (1, 3, H, W) uint8, depth (1, H, W) metres, gives the backbone maps at strides 2..32 and the
    class shares per stride-4 cell (float16) or None. `bank`, when given, collects up to bank_per_type
    crops per type. Frames in the house's `look` (the training rooms' drawn anew per layout: drawn_house)."""
    feats, frame_of, texts, masks, target, kept, last = [[], [], [], []], [], [], [], [], [], None
    classes = []
    t0 = time.perf_counter()
    for i, ex in enumerate(grounding_data.examples(split, n, seed, size=size, look=look,
                                                   randomize=look == "varied" and split == "training")):
        if ex.rgb is not last:
            last = ex.rgb
            x = torch.from_numpy(ex.rgb).permute(2, 0, 1)[None]
            with torch.no_grad():
                f, shares = encode(x, torch.from_numpy(ex.depth)[None])
            if shares is not None:
                classes.append(shares)
            for level, m in zip(feats, f[1:5]):
                level.append(m.half())
            if bank is not None:
                collect_crops(bank, ex, bank_per_type)
        frame_of.append(len(feats[0]) - 1)
        texts.append((ex.words, ex.slots))
        h, w = feats[0][-1].shape[-2:]
        cand = torch.from_numpy(np.stack([ex.instances == c for c in ex.candidates])).float()
        masks.append(F.adaptive_avg_pool2d(cand[:, None], (h, w))[:, 0].half())
        target.append(ex.candidates.index(ex.target))
        kept.append(ex if keep_frames else ex._replace(rgb=None, depth=None, instances=None))
        if (i + 1) % 500 == 0:
            print(f"  {split}: {i + 1}/{n} expressions, {len(feats[0])} frames "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)
    return GroundingSet([torch.cat(level) for level in feats], torch.tensor(frame_of), texts, masks,
                        torch.tensor(target), kept, torch.cat(classes) if classes else None)


def collect_crops(bank: dict, ex, per_type: int, min_pixels: int = 400, side: int = 96) -> None:
    """Crops (side x side RGB arrays) of the frame's larger instances, up to per_type per type."""
    from PIL import Image
    for inst, kind in ex.instance_types.items():
        if kind in ("Floor", "Wall", "Ceiling") or len(bank.get(kind, [])) >= per_type:
            continue
        ys, xs = np.nonzero(ex.instances == inst)
        if len(ys) < min_pixels:
            continue
        crop = ex.rgb[ys.min():ys.max() + 1, xs.min():xs.max() + 1]
        bank.setdefault(kind, []).append(np.asarray(Image.fromarray(crop).resize((side, side))))


def write_image_bank(bank: dict, folder: Path, word) -> int:
    """Write the crops as folder/<word(type)>/<k>.png; `word` names a type's folder as the agent looks
    it up (train.py: its name as one lowercase word). Returns the number of crops written."""
    from PIL import Image
    n = 0
    for kind, crops in bank.items():
        d = Path(folder) / word(kind)
        d.mkdir(parents=True, exist_ok=True)
        for k, crop in enumerate(crops):
            Image.fromarray(crop).save(d / f"{k}.png")
            n += 1
    return n


# ---------------------------------------------------------------------------------------------
# The knowledge graph's raw material [MoViLan, "Semantic object priors"]: ALFRED's human annotations
# (parsed by the language module in train.py), the statistics of its expert plans, and the relation
# words condensed into clusters by a similarity (handed in: planner.similarity in train.py).

def training_trajectories(episodes, limit: int = 0) -> list:
    """The ALFRED trajectories of `episodes` (a .jsonl.gz) in rooms('training'); with a limit, at most
    that many, evenly spread over the file (it is sorted by task)."""
    keep = set(rooms("training"))
    trajs = [t for t in read_trajectories(episodes) if trajectory_room(t) in keep]
    if limit and len(trajs) > limit:
        trajs = trajs[::math.ceil(len(trajs) / limit)]
    return trajs


def chosen_annotations(trajs: list, per_trajectory: int, rng) -> list:
    """(trajectory, annotation) pairs: up to per_trajectory annotations of each trajectory, drawn with rng."""
    chosen = []
    for traj in trajs:
        anns = list(traj["turk_annotations"]["anns"])
        rng.shuffle(anns)
        chosen += [(traj, a) for a in anns[:per_trajectory]]
    return chosen


def plan_statistics(trajs: list) -> tuple[dict, collections.Counter]:
    """Where the plans pick each pickupable type up from (type -> receptacle type -> count) and which
    types the expert opens (type -> count): the plan's own statistics, no language involved."""
    lies = collections.defaultdict(collections.Counter)
    opened = collections.Counter()
    for traj in trajs:
        for h in traj["plan"]["high_pddl"]:
            pa = h["planner_action"]
            if pa.get("action") == "PickupObject" and pa.get("coordinateReceptacleObjectId"):
                lies[pa["coordinateObjectId"][0]][pa["coordinateReceptacleObjectId"][0]] += 1
        for low in traj["plan"]["low_actions"]:
            api = low["api_action"]
            if api.get("action") == "OpenObject":
                opened[api["objectId"].split("|")[0]] += 1
    return lies, opened


def condense(words: dict, threshold: float, similarity) -> dict:
    """Greedy clusters of relation words, most frequent first: a word joins the first cluster whose head
    is at least `threshold` similar ("picked" -> "pick"), else heads its own. words: word -> count.
    Returns word -> head."""
    heads, head_of = [], {}
    for w, _ in sorted(words.items(), key=lambda kv: (-kv[1], kv[0])):
        h = next((h for h in heads if similarity(w, h) >= threshold), None)
        if h is None:
            heads.append(w)
            h = w
        head_of[w] = h
    return head_of


def choose_threshold(train_uses: list, held_uses: list, thresholds, similarity) -> tuple[float, dict]:
    """The condensing threshold under which a relation's cluster best predicts, on held-out sentences,
    the ALFRED sub-goal type of the sentence it came from (the cluster's majority type on the other
    sentences; a held-out word joins the cluster of its most similar head above the threshold, else it
    predicts nothing). uses: [(word, sub-goal type)]."""
    counts = collections.Counter(w for w, _ in train_uses)
    scores = {}
    for th in thresholds:
        head_of = condense(counts, th, similarity)
        vote = collections.defaultdict(collections.Counter)
        for w, kind in train_uses:
            vote[head_of[w]][kind] += 1
        heads = list(vote)
        right = 0
        for w, kind in held_uses:
            h = head_of.get(w) or max(heads, key=lambda x: similarity(w, x), default=None)
            if h is not None and (w in head_of or similarity(w, h) >= th):
                right += vote[h].most_common(1)[0][0] == kind
        scores[str(th)] = round(right / max(len(held_uses), 1), 4)
    best = max(thresholds, key=lambda th: (scores[str(th)], -th))
    return best, scores


RELATION_SLOTS = ("action_n_navi", "action_desc", "target_rel", "refinement_rel")


class AlignedWords(NamedTuple):
    names: dict               # role ("object", "place") -> phrase -> Counter of house types
    by_room: dict             # room kind -> the same, from that kind of room only
    room_words: dict          # room kind -> Counter of the (singular) words said there
    roles: dict               # house type -> Counter of its roles (object, place, receptacle)
    uses: list                # (relation word, sub-goal type) of every relation-slot word
    edge_words: list          # (relation word, first argument type, last argument type)


def aligned_words(chosen: list, parsed: dict, type_of: dict) -> AlignedWords:
    """Pass 1 of the graph: each annotation's sentences lined up with its trajectory's gold sub-goals; a
    sentence whose parsed behaviour predicts its sub-goal names the sub-goal's arguments with its words."""

    def counts():
        return collections.defaultdict(collections.Counter)

    found = AlignedWords({"object": counts(), "place": counts()},
                         collections.defaultdict(lambda: {"object": counts(), "place": counts()}),
                         counts(), counts(), [], [])
    for traj, ann in chosen:
        gold = gold_subgoals(traj)
        descs = ann["high_descs"]
        if len(descs) != len(gold):
            continue  # misaligned annotations teach the wrong names
        per_sentence = planner.annotation_behaviours(None, [parsed[s] for s in descs], None)
        room = planner.ROOM_KINDS.get(room_number(traj["scene"]["floor_plan"]) // 100) if "scene" in traj else None
        if room:
            found.room_words[room].update(planner.singular(w) for s in [ann["task_desc"], *descs]
                                          for w in parsed[s].words)
        for s, bs, (kind, args) in zip(descs, per_sentence, gold):
            p = parsed[s]
            for w, lab in zip(p.words, p.slots):
                if lab in RELATION_SLOTS and w not in ("the", "a", "of"):
                    found.uses.append((w, kind))
            b = planner.main_behaviour(bs)
            pred = "GotoLocation" if b.subgoal in planner.NAVIGATION_ONLY else b.subgoal
            if pred != kind or not args or any(a not in type_of for a in args):
                continue
            arg_types = [type_of[a] for a in args]
            slots = [("place", "place")] if kind == "GotoLocation" else [("object", "object"), ("place", "place")]
            for (role, key), t in zip(slots, arg_types):
                words = b.words.get(key)
                if words:
                    phrase = planner.phrase_key(words)
                    for table in [found.names] + ([found.by_room[room]] if room else []):
                        table[role][phrase][t] += 1
                        if " " in phrase:
                            table[role][phrase.split()[-1]][t] += 1
            found.roles[arg_types[0]]["place" if kind == "GotoLocation" else "object"] += 1
            if kind == "PutObject":
                found.roles[arg_types[1]]["receptacle"] += 1
            for lab, ws in b.words.items():
                if lab in ("action_n_navi", "refinement_rel", "target_rel") and kind != "GotoLocation":
                    found.edge_words.extend((w, arg_types[0], arg_types[-1]) for w in ws)
    return found
