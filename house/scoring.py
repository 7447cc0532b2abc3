"""The evaluation's figures, computed from arrays and records against the house's ground truth:
confidence intervals and failure causes of the agent's episodes, instance recall and per-class IoU of a
segmentation, the mapping table's recall / precision / IoU, the colour-lookup baseline, and the
language module's per-sentence scores. The models are run by eval.py; nothing here imports them."""
import collections
import time

import numpy as np

from house import episode as ep
from house.maps import NAVIGABLE, TARGET
from house.samples import PerceptionFrame, perception_frames


def wilson(successes, n, z=1.96):
    """The 95% Wilson score interval of a rate (lo, hi)."""
    if not n:
        return 0.0, 0.0
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * (p * (1 - p) / n + z * z / (4 * n * n)) ** 0.5 / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def failure_counts(records):
    """Cause -> count over the failed episodes: the first behaviour the agent gave up, or its first
    failed action, or 'goal conditions not met'."""
    counts = {}
    for r in records:
        if r["success"]:
            continue
        cause = (r.get("failed_behaviours") or [""])[0] or r.get("first_failure") or \
            f"goal conditions not met ({r['task_type']})"
        counts[cause] = counts.get(cause, 0) + 1
    return dict(sorted(counts.items(), key=lambda kv: -kv[1]))


def summarize_rows(records, rows):
    """The JSON figures from per-episode records of every row: the first row's at the top level."""
    out = {}
    for row in rows:
        mine = [r for r in records if r.get("row") == row]
        if not mine:
            continue
        s = ep.summarize(mine)
        s["success_ci"] = wilson(s["successes"], s["episodes"])
        s["goal_condition_ci"] = wilson(s["gc_satisfied"], s["gc_total"])
        s["failures"] = failure_counts(mine)
        out[row] = s
    return out


# Segmentation -------------------------------------------------------------------------

def instance_recall(frame: PerceptionFrame, instances, instance_types,
                    stuff=("Floor", "Wall", "Ceiling")):
    """(matched, total): visible objects (within 1.5 m, not Floor/Wall/Ceiling) covered by a
    predicted instance of the same type at IoU >= 0.5."""
    visible = [int(e) for e in frame.visible if frame.entity_types[e] not in stuff]
    if not visible:
        return 0, 0
    n_pred = int(instances.max()) + 1
    joint = np.bincount(frame.entity.ravel().astype(np.int64) * n_pred + instances.ravel(),
                        minlength=len(frame.entity_types) * n_pred).reshape(-1, n_pred)
    gt_size, pred_size = joint.sum(1), joint.sum(0)
    matched = 0
    for e in visible:
        if gt_size[e] == 0:
            continue
        iou = joint[e] / (gt_size[e] + pred_size - joint[e])
        iou[0] = 0.0                                             # id 0: no instance
        ok = [p for p in np.nonzero(iou >= 0.5)[0] if instance_types.get(int(p)) == frame.entity_types[e]]
        matched += int(bool(ok))
    return matched, int(sum(gt_size[e] > 0 for e in visible))


def class_ious(confusion, classes, small):
    """From a flat (k * k) confusion count (true class major): IoU per class present in the truth, their
    mean, and the mean over the `small` classes among them (0.0 when none is present)."""
    k = len(classes)
    c = confusion.reshape(k, k)
    inter, gt, pred = np.diag(c), c.sum(1), c.sum(0)
    present = np.nonzero(gt > 0)[0]
    iou = {classes[j]: float(inter[j] / (gt[j] + pred[j] - inter[j])) for j in present}
    small_iou = [v for name, v in iou.items() if name in small]
    return iou, float(np.mean(list(iou.values()))), float(np.mean(small_iou)) if small_iou else 0.0


def eval_colour_lookup(split: str = "unseen", n: int = 240, seed: int = 0, look: str = "plain",
                       n_train: int = 480) -> dict:
    """How far colour alone names the type: a table from quantised RGB (5 bits a channel) to the type seen
    most often with that colour in n_train frames of the training rooms, scored on n frames of
    rooms(split). A colour the training frames never showed is read as the most frequent type there."""
    t0 = time.perf_counter()

    def bins_and_types(frame, index):
        q = frame.rgb.astype(np.int64) >> 3
        codes = (q[..., 0] << 10) | (q[..., 1] << 5) | q[..., 2]
        ids = np.array([index.setdefault(t, len(index)) for t in frame.entity_types], dtype=np.int64)
        return codes.ravel(), ids[frame.entity].ravel()

    index = {}   # type name -> id (fewer than 256 types)
    counts = np.zeros((1 << 15) * 256, np.int64)   # (colour, type) pixel counts, flat
    print(f"colour lookup: a table from {n_train} frames of rooms('training'), scored on {n} frames of "
          f"rooms('{split}'), look {look}", flush=True)
    for frame in perception_frames("training", n_train, seed, look=look):
        codes, types = bins_and_types(frame, index)
        pairs, pixels = np.unique(codes * 256 + types, return_counts=True)
        counts[pairs] += pixels
    counts = counts.reshape(1 << 15, 256)
    table = counts.argmax(1)
    table[counts.sum(1) == 0] = counts.sum(0).argmax()
    conf = np.zeros((256, 256), np.int64)
    for frame in perception_frames(split, n, seed + 1, look=look):
        codes, types = bins_and_types(frame, index)
        conf += np.bincount(types * 256 + table[codes], minlength=256 * 256).reshape(256, 256)
    names = {i: t for t, i in index.items()}
    inter, gt, pred = np.diag(conf), conf.sum(1), conf.sum(0)
    present = np.nonzero(gt > 0)[0]
    iou = {names[j]: float(inter[j] / (gt[j] + pred[j] - inter[j])) for j in present}
    return {"colour_lookup": {"pixel_accuracy": float(inter.sum() / conf.sum()), "miou": float(np.mean(list(iou.values()))),
                              "types": len(iou), "per_type_iou": dict(sorted(iou.items())), "split": split,
                              "frames": n, "training_frames": n_train, "look": look, "seed": seed,
                              "seconds": round(time.perf_counter() - t0, 1)}}


# Mapping ------------------------------------------------------------------------------

def map_scores(pred, truth, groups, observed):
    """The mapping table's figures for predictions (n, s, s) against truths (n, s, s): recall per
    sample (mean and std over the samples that have such cells: navigable, and target by the
    target's size group), precision of navigable and target cells and cell accuracy over all cells,
    mean IoU over the 4 classes, and recall / accuracy on the cells with evidence (`observed`)."""

    def recalls(mask):
        out = {}
        for key, cls, pick in [("navigable", NAVIGABLE, np.ones(len(truth), bool))] + [
                (g, TARGET, np.array([x == g for x in groups])) for g in ("big", "medium", "small")]:
            true = (truth == cls) & mask
            n_true = true.sum((1, 2))
            ok = pick & (n_true > 0)
            r = ((pred == cls) & true).sum((1, 2))[ok] / n_true[ok]
            out[key] = (float(r.mean()) if len(r) else float("nan"), float(r.std()) if len(r) else float("nan"))
        return out

    everywhere = np.ones_like(truth, dtype=bool)
    rec = recalls(everywhere)
    precision = {name: float(((pred == c) & (truth == c)).sum() / max((pred == c).sum(), 1))
                 for name, c in (("navigable", NAVIGABLE), ("target", TARGET))}
    iou = [((pred == c) & (truth == c)).sum() / max(((pred == c) | (truth == c)).sum(), 1) for c in range(4)]
    obs = recalls(observed)
    return {"recall": {k: v[0] for k, v in rec.items()}, "recall_std": {k: v[1] for k, v in rec.items()},
            "precision": precision, "cell_accuracy": float((pred == truth).mean()), "miou": float(np.mean(iou)),
            "observed": {"recall": {k: v[0] for k, v in obs.items()},
                         "cell_accuracy": float((pred == truth)[observed].mean()),
                         "share_of_cells": float(observed.mean())}}


# Language -----------------------------------------------------------------------------

def score_behaviour(behaviour, gold: tuple[str, list[str]], navigation_only) -> dict:
    """Type, first-candidate and top-2 argument correctness of one sentence's behaviour. A behaviour
    whose sub-goal is in `navigation_only` (planner.NAVIGATION_ONLY) counts as GotoLocation."""
    kind, args = gold
    pred = "GotoLocation" if behaviour.subgoal in navigation_only else behaviour.subgoal
    objs = behaviour.objects
    first = [o[0].lower() if o else "" for o in objs]
    top2 = [[t.lower() for t in o[:2]] for o in objs]
    arg_ok = len(objs) >= len(args) and all(first[j] == a for j, a in enumerate(args))
    top2_ok = len(objs) >= len(args) and all(a in top2[j] for j, a in enumerate(args))
    return {"type": pred == kind, "arg": arg_ok, "top2": top2_ok, "pred": pred,
            "pred_args": first[:len(args)], "gold": kind, "gold_args": args}


def language_metrics(rows, annotations, episodes_right, counts, parse_seconds, seconds, manipulations) -> dict:
    """The --language-only figures from score_behaviour's rows; `manipulations`: the sub-goals whose
    arguments are scored (planner.MANIPULATIONS)."""

    def rate(xs):
        return round(100.0 * sum(xs) / len(xs), 2) if xs else None

    manip = [r for r in rows if r["gold"] in manipulations]
    goto = [r for r in rows if r["gold"] == "GotoLocation"]
    per = {}
    for kind in sorted({r["gold"] for r in rows}):
        rs = [r for r in rows if r["gold"] == kind]
        per[kind] = {"count": len(rs), "type_accuracy": rate([r["type"] for r in rs]),
                     "argument_accuracy": rate([r["arg"] for r in rs]),
                     "argument_top2_accuracy": rate([r["top2"] for r in rs])}
    confusions = collections.Counter()
    for r in rows:
        if not r["type"]:
            confusions[f"type {r['gold']} -> {r['pred']}"] += 1
        elif not r["arg"]:
            confusions[f"{r['gold']} {','.join(r['gold_args'])} -> {','.join(r['pred_args'])}"] += 1
    reasons = collections.Counter(r["reason"] for r in rows if "reason" in r)
    return {"sentences": len(rows), "annotations": annotations,
            "subgoal_type_accuracy": rate([r["type"] for r in rows]),
            "manipulation_argument_accuracy": rate([r["arg"] for r in manip]),
            "manipulation_argument_top2_accuracy": rate([r["top2"] for r in manip]),
            "goto_argument_accuracy": rate([r["arg"] for r in goto]),
            "episode_accuracy": round(100.0 * episodes_right / max(annotations, 1), 2),
            "per_subgoal": per, "confusions": dict(confusions.most_common(20)),
            "wrong_reasons": dict(reasons.most_common()), **dict(counts),
            "parse_seconds": round(parse_seconds, 1), "seconds": round(seconds, 1)}


def sentence_words(text: str) -> tuple:
    """A sentence as lower-case words, punctuation dropped: how two copies of one instruction compare."""
    return tuple("".join(c if c.isalnum() else " " for c in text.lower()).split())
