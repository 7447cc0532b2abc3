"""The evaluation's figures, computed from arrays and records against the house's ground truth:
confidence intervals and failure causes of the agent's episodes, instance recall and per-class IoU of a
segmentation, the colour-lookup baseline, grounding, pixel and label comparison, the mapping table's
recall / precision / IoU, and the language module's per-sentence scores. The models are run by eval.py and come in as functions
(`segment`, `choose`, `disambiguate`, ...): nothing here imports them."""
import collections
import time
from pathlib import Path

import numpy as np

from house import alfred, episode as ep, grounding_data
from house.materials import DEFAULT_LOOK
from house.cli import UsageError, read_json, same_file
from house.maps import NAVIGABLE, TARGET
from house.samples import (JitterConfig, PerceptionFrame, appearance_jitter, class_labels, perception_frames,
                           segmentation_classes)


def wilson(successes, n, z=1.96):
    """The 95% Wilson score interval of a rate (lo, hi)."""
    if not n:
        return 0.0, 0.0
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * (p * (1 - p) / n + z * z / (4 * n * n)) ** 0.5 / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def failure_cause(record):
    """Why a failed episode failed: the first behaviour the agent gave up, or its first failed action,
    or 'goal conditions not met'."""
    return (record.get("failed_behaviours") or [""])[0] or record.get("first_failure") or \
        f"goal conditions not met ({record['task_type']})"


def failure_counts(records):
    """Cause -> count over the failed episodes (failure_cause)."""
    counts = {}
    for r in records:
        if r["success"]:
            continue
        cause = failure_cause(r)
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


def agent_results(records, rows, data, seconds, subgoal_records, subgoal_kinds) -> dict:
    """The agent job's JSON: the first row's figures at the top level, every row's under "ablations", the
    sub-goal success rate of each kind in `subgoal_kinds` (planner.SUBGOALS, Table 2's order) that has
    records, and the records themselves (from which --merge recomputes every figure)."""
    summaries = summarize_rows(records, rows)
    first = next((r for r in rows if r in summaries), None)
    result = {"data": data, "rows": list(rows), "seconds": round(seconds, 1)}
    if first is not None:
        result.update({k: summaries[first][k] for k in ("success_rate", "goal_condition_rate", "plw_success_rate",
                                                         "plw_goal_condition_rate", "episodes", "per_type",
                                                         "failures", "success_ci", "goal_condition_ci")})
    result["ablations"] = summaries
    result["subgoals"] = subgoal_rates(subgoal_records, subgoal_kinds)
    result["records"] = list(records)
    result["subgoal_records"] = list(subgoal_records)
    return result


def subgoal_rates(records, kinds):
    """Sub-goal kind -> share of its records that succeeded, in the order of `kinds` (kinds with no record
    left out)."""
    rates = {}
    for kind in kinds:
        mine = [r for r in records if r["subgoal"] == kind]
        if mine:
            rates[kind] = sum(r["success"] for r in mine) / len(mine)
    return rates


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


def segmentation_scores(segment, classes, split, n, seed, jitter: JitterConfig, look, record) -> dict:
    """The segmentation figures on n frames of rooms(split), plain and with appearance jitter:
    `segment(rgb, depth) -> (classes (H, W), instances (H, W), {instance: type})` is the model under
    test; `record` (the checkpoint, ...) is written beside the figures."""
    small = set(segmentation_classes()[1])
    k = len(classes)
    conf = {"plain": np.zeros(k * k, np.int64), "jitter": np.zeros(k * k, np.int64)}
    recall = {"plain": [0, 0], "jitter": [0, 0]}
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    for i, frame in enumerate(perception_frames(split, n, seed, look=look)):
        labels = class_labels(frame, classes)
        for mode in ("plain", "jitter"):
            rgb = frame.rgb if mode == "plain" else appearance_jitter(frame.rgb, frame.entity, rng, jitter)
            pred, instances, types = segment(rgb, frame.depth)
            conf[mode] += np.bincount(labels.ravel() * k + pred.ravel(), minlength=k * k)
            m, t = instance_recall(frame, instances, types)
            recall[mode][0] += m
            recall[mode][1] += t
        if (i + 1) % 20 == 0 or i + 1 == n:
            print(f"  {i + 1}/{n} frames ({time.perf_counter() - t0:.0f} s)", flush=True)
    iou, miou, miou_small = class_ious(conf["plain"], classes, small)
    _, j_miou, j_small = class_ious(conf["jitter"], classes, small)
    return {"miou": miou, "miou_small": miou_small,
            "instance_recall": recall["plain"][0] / max(recall["plain"][1], 1),
            "per_class_iou": dict(sorted(iou.items())), "frames": n,
            "jitter": {"miou": j_miou, "miou_small": j_small,
                       "instance_recall": recall["jitter"][0] / max(recall["jitter"][1], 1)},
            "instances": recall["plain"][1], "split": split, "seed": seed, **record}


def eval_colour_lookup(split: str = "unseen", n: int = 240, seed: int = 0, look: str = DEFAULT_LOOK,
                       n_train: int = 480) -> dict:
    """How far colour alone names the type: a table from quantised RGB (5 bits a channel) to the type seen
    most often with that colour in n_train frames of the training rooms, scored on n frames of
    rooms(split), the frames the U-Net is scored on with the same split, n and seed (segmentation_scores).
    A colour the training frames never showed is read as the most frequent type there."""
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
    for frame in perception_frames(split, n, seed, look=look):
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


# Grounding and disambiguation ---------------------------------------------------------

def grounding_scores(encode, choose, n, seed, split, size, record) -> dict:
    """Share of n expressions of house/grounding_data.py with 2+ same-type candidates in view whose
    chosen instance is the one meant, the chance level (mean of 1 / candidates) and the share per
    relation used. `encode(rgb)` runs once per frame, `choose(example, encoded) -> instance` per
    expression; `record` (the checkpoint) is written beside the figures."""
    right, chance, frames, last, encoded = 0, 0.0, 0, None, None
    per_relation = {}
    t0 = time.perf_counter()
    done = 0
    for ex in grounding_data.examples(split, 10 ** 9, seed, size=size, look=record.get("look", "plain")):
        if len(ex.candidates) < 2:
            continue
        if ex.rgb is not last:
            last, frames = ex.rgb, frames + 1
            encoded = encode(ex.rgb, ex.depth)
        ok = choose(ex, encoded) == ex.target
        right += ok
        chance += 1 / len(ex.candidates)
        for rel in {r for r, _ in ex.relations}:
            r = per_relation.setdefault(rel, [0, 0])
            r[0] += ok
            r[1] += 1
        done += 1
        if done % 50 == 0:
            print(f"  grounding: {done}/{n} expressions ({time.perf_counter() - t0:.0f} s)", flush=True)
        if done >= n:
            break
    return {"accuracy": right / max(1, done), "chance": chance / max(1, done), "frames": frames,
            "expressions": done, "split": split, "seed": seed, **record,
            "per_relation": {k: v[0] / v[1] for k, v in sorted(per_relation.items())},
            "seconds": round(time.perf_counter() - t0, 1)}


def pixel_comparison_scores(choose, n, seed, split, size, max_types, bank) -> dict:
    """Pixel comparison on frames of rooms(split): per frame, one instance of each of up to max_types
    visible types (100+ pixels, not Floor / Wall / ...) are the candidates, the target's first;
    `choose(example, candidates)` answers with an instance, or None when the word of the target's type has
    no folder in the image bank."""
    right = done = missing = 0
    chance, last = 0.0, None
    for ex in grounding_data.examples(split, 10 ** 9, seed, size=size):
        if ex.rgb is last:
            continue
        last = ex.rgb
        one = {}
        for i in [ex.target] + sorted(ex.instance_types):
            t = ex.instance_types[i]
            if t not in grounding_data.STUFF and t not in one and (ex.instances == i).sum() >= 100:
                one[t] = i
        cands = list(one.values())[:max_types]
        if len(cands) < 2:
            continue
        chosen = choose(ex, cands)
        if chosen is None:
            missing += 1
            continue
        right += chosen == ex.target
        chance += 1 / len(cands)
        done += 1
        if done >= n:
            break
    return {"accuracy": right / max(1, done), "chance": chance / max(1, done),
            "frames": done, "words_not_in_bank": missing, "bank": str(bank), "split": split}


def read_disambiguation_rows(path: Path) -> list[tuple[int, str, str, list[str]]]:
    """(line number, word, true type, candidates) per well-formed row of a TSV of word<TAB>true
    type<TAB>candidate types (comma-separated); each bad row is reported on one line naming the file and
    the line, and left out. Blank lines and lines starting with '#' are skipped. A file with no usable
    row at all is an error (UsageError) naming the file and its first bad line: a score of 0 rows would
    read as a result."""
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except OSError as err:
        raise UsageError(f"--disambiguation {path}: {err.strerror}") from None
    except UnicodeDecodeError:
        raise UsageError(f"--disambiguation {path}: a binary file, not a TSV of word, true type, candidates") from None
    rows, bad = [], []   # bad: (line number, what is wrong with it)
    for i, line in enumerate(lines, 1):
        if not line.strip() or line.startswith("#"):
            continue
        fields = line.split("\t")
        if len(fields) != 3:
            bad.append((i, f"expected 3 tab-separated fields (word, true type, candidate types), found {len(fields)}"))
            continue
        word, true_type, candidates = (f.strip() for f in fields)
        candidates = [c.strip() for c in candidates.split(",") if c.strip()]
        if not any(ch.isalnum() for ch in word):
            bad.append((i, f"the word {word!r} has no letter or digit"))
        elif true_type not in candidates:
            bad.append((i, f"the true type {true_type!r} is not among the candidates {candidates}"))
        else:
            rows.append((i, word, true_type, candidates))
    if not rows and bad:
        raise UsageError(f"--disambiguation {path}:{bad[0][0]}: no usable row; the first bad one: {bad[0][1]}")
    if not rows:
        raise UsageError(f"--disambiguation {path}: no rows (word<TAB>true type<TAB>candidate types)")
    for i, reason in bad:
        print(f"{path}:{i}: skipped, {reason}")
    return rows


def disambiguation_scores(path: Path, disambiguate, threshold) -> dict:
    """Each row of the TSV at `path` answered by `disambiguate(word, candidates, threshold=...)`: the
    share whose most similar candidate is the true type (threshold -1: always an answer); with the
    default `threshold`, the share answered right and, with the true type taken out, the share answered
    "not in view" (None)."""
    rows = read_disambiguation_rows(path)
    t0 = time.perf_counter()
    best = [disambiguate(word, candidates, threshold=-1.0) for _, word, _, candidates in rows]
    seconds = time.perf_counter() - t0
    kept = [disambiguate(word, candidates) for _, word, _, candidates in rows]
    absent = [disambiguate(word, [c for c in candidates if c != true]) for _, word, true, candidates in rows]
    wrong = [{"line": i, "word": w, "true": t, "answer": a} for (i, w, t, _), a in zip(rows, best) if a != t]
    n = max(1, len(rows))
    return {"accuracy": (len(rows) - len(wrong)) / n, "rows": len(rows), "file": str(path),
            "threshold": threshold,
            "accuracy_with_threshold": sum(a == r[2] for a, r in zip(kept, rows)) / n,
            "not_in_view_when_absent": sum(a is None for a in absent) / n,
            "wrong": wrong, "ms_per_row": round(1000 * seconds / n, 1)}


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


def mapping_table(samples, projected, refined, observed, record) -> dict:
    """The mapping table of the projection alone and the GCN (map_scores of each against the samples'
    true maps), how many targets of each size group, and the share of navigable cells with no evidence;
    `record` (rooms, seed, checkpoint) is written beside the figures."""
    truth = np.stack([s["truth"] for s in samples])
    groups = [s["group"] for s in samples]
    return {"projection": map_scores(projected, truth, groups, observed),
            "gcn": map_scores(refined, truth, groups, observed), "samples": len(samples), **record,
            "targets": {g: groups.count(g) for g in ("big", "medium", "small")},
            "unobserved_navigable": float(((truth == NAVIGABLE) & ~observed).sum() / max((truth == NAVIGABLE).sum(), 1))}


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


def annotation_scores(trajs: list[dict], sentence_behaviours, navigation_only, manipulations):
    """Every annotation of every trajectory scored sentence by sentence against ALFRED's plan.high_pddl
    (sentence i against the sub-goal whose high_idx is i, NoOp left out): `sentence_behaviours(annotation)`
    gives the behaviour that stands for each step sentence. Returns (rows, annotations, annotations
    entirely right, counts of annotations whose sentences and sub-goals differ in number)."""
    rows, annotations, episodes_right = [], 0, 0
    counts = collections.Counter()
    for traj in trajs:
        gold = alfred.gold_subgoals(traj)
        for ann in traj["turk_annotations"]["anns"]:
            annotations += 1
            descs = ann["high_descs"]
            per_sentence = sentence_behaviours(ann)
            if len(descs) > len(gold):
                counts["annotations_with_more_sentences_than_subgoals"] += 1
            elif len(descs) < len(gold):
                counts["annotations_with_fewer_sentences_than_subgoals"] += 1
            right = True
            for i, g in enumerate(gold):
                if i >= len(descs):
                    r = {"type": False, "arg": False, "top2": False, "pred": "NoOp", "pred_args": [], "gold": g[0],
                         "gold_args": g[1], "reason": "no sentence for this sub-goal"}
                else:
                    b = per_sentence[i]
                    r = score_behaviour(b, g, navigation_only)
                    if b.subgoal == "NoOp":
                        r["reason"] = b.note or "nothing doable"
                    r["sentence"] = descs[i]
                rows.append(r)
                right = right and r["type"] and (r["arg"] or r["gold"] not in manipulations)
            episodes_right += right
    return rows, annotations, episodes_right, counts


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


def slot_data_overlap(trajs: list[dict], slot_dir: Path, read_split) -> dict:
    """How many step sentences of `trajs` appear word for word among the sentences the language module
    trains and stops on (the slot data's train and dev splits in `slot_dir`, where `python train.py lang
    --slot-data` usually reads them, read by `read_split(dir, split)`: models.read_slot_split): sentences
    it may have learnt by heart. Empty when the slot data is not there."""
    if not (Path(slot_dir) / "train" / "seq.in").exists():
        return {}
    trained = {sentence_words(" ".join(ex.words)) for split in ("train", "dev")
               if (Path(slot_dir) / split / "seq.in").exists() for ex in read_split(Path(slot_dir), split)}
    sentences = [sentence_words(d) for t in trajs for a in t.get("turk_annotations", {}).get("anns", [])
                 for d in a.get("high_descs", [])]
    shared = [w for w in sentences if w in trained]
    return {"slot_data": str(slot_dir), "sentences": len(sentences), "in_slot_data": len(shared),
            "distinct_in_slot_data_8_words": len({w for w in shared if len(w) >= 8})}


AGENT_RESULT = "an agent result (the --out JSON of the agent job)"


def read_agent_result(path, flag, keys=("records",)):
    """An agent job's result JSON (holding `keys`, and records that name their row and task id), or
    UsageError naming the flag, the file and what is wrong with it (an --expert result's records name
    neither)."""
    result = read_json(path, flag, AGENT_RESULT, keys)
    records = result["records"]
    if not isinstance(records, list) or not all(isinstance(r, dict) and "row" in r and "task_id" in r for r in records):
        raise UsageError(f"{flag} {path}: not {AGENT_RESULT}: its records lack 'row' or 'task_id'")
    return result


def merge_results(paths, subgoal_kinds):
    """One result from shard results: every figure recomputed from the records. Refused with one line
    (UsageError) when a file is not an agent result, is given twice, is an interrupted run's, ran other
    rows than the first, or holds a (row, task id, annotation) record another file holds too: merged, that
    pair would count twice."""
    parts = [read_agent_result(p, "--merge", ("rows", "records", "data", "seconds")) for p in paths]
    for k, (path, part) in enumerate(zip(paths, parts)):
        if any(same_file(path, other) for other in paths[:k]):
            raise UsageError(f"--merge {path}: given twice; give each shard once")
        if part.get("partial"):
            raise UsageError(f"--merge {path}: an interrupted run's partial result; finish it with --resume first")
        if part["rows"] != parts[0]["rows"]:
            raise UsageError(f"--merge {path}: rows {part['rows']}, but {paths[0]} ran {parts[0]['rows']}")
    holder = {}
    for path, part in zip(paths, parts):
        for r in part["records"]:
            key = (r["row"], r["task_id"], r.get("annotation", 0))
            if key in holder:
                raise UsageError(f"--merge: {holder[key]} and {path} both hold the record {key[0]} {key[1]}#{key[2]}; "
                                 "give each shard once")
            holder[key] = path
    records = [r for p in parts for r in p["records"]]
    subs = [r for p in parts for r in p.get("subgoal_records", [])]
    merged = agent_results(records, parts[0]["rows"], parts[0]["data"], sum(p["seconds"] for p in parts), subs,
                           subgoal_kinds)
    merged["incomplete_input"] = [line for p in parts for line in p.get("incomplete_input", [])]
    return merged


def compare_results(a: dict, b: dict) -> list[str]:
    """One line per (row, task id, annotation) record whose outcome or step count differs between two
    agent results, or which only one of them holds."""
    def index(m):
        return {(r["row"], r["task_id"], r.get("annotation", 0)): r for r in m.get("records", [])}
    left, right = index(a), index(b)
    lines = []
    for key in sorted(left.keys() | right.keys()):
        x, y = left.get(key), right.get(key)
        if x is None or y is None:
            lines.append(f"{key[0]} {key[1]}#{key[2]}: only in {'the second' if x is None else 'the first'}")
        elif (x["success"], x["agent_steps"]) != (y["success"], y["agent_steps"]):
            lines.append(f"{key[0]} {key[1]}#{key[2]}: {'success' if x['success'] else 'failure'} in "
                         f"{x['agent_steps']} steps -> {'success' if y['success'] else 'failure'} in "
                         f"{y['agent_steps']} steps")
    return lines


def successes(result: dict) -> str:
    """Successes per row of an agent result, from its records ("MoViLan 31/56")."""
    counts = collections.defaultdict(lambda: [0, 0])
    for r in result.get("records", []):
        counts[r["row"]][0] += bool(r["success"])
        counts[r["row"]][1] += 1
    return ", ".join(f"{row} {won}/{total}" for row, (won, total) in counts.items())
