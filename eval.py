"""Evaluation jobs.

    python eval.py [--split test|dev] [--n 56] [--rows ROWS] [--workers N] [--subgoals] [--out results.json]
        the default job, with no data beyond the pip packages: the MoViLan agent on a generated benchmark,
        Table 1 (SR, GC, PLW-SR, PLW-GC with 95% intervals) for the rows MoViLan and MoViLan + PerfectMap
        (--rows adds MoViLan + GTSeg, MoViLan (projection only), MoViLan + GTSeg + PerfectMap); --subgoals
        adds Table 2. --split test (the default): 56 episodes in ALFRED's 12 unseen rooms at TEST_SEED,
        run to report; --split dev: 56 episodes in the 8 dev rooms at DEV_SEED, where failures are traced
        and rules chosen (house/config.py).
    python eval.py --episodes DATA/alfred/valid_seen.jsonl.gz [--sample N] [--rooms dev] ...
        the agent on ALFRED trajectories, every (trajectory, annotation) pair; --shard i/n runs one
        slice, --merge A.json B.json --out all.json recomputes every figure from the slices' records.
    python eval.py --scene FloorPlan301 --instruction "Pick up the alarm clock and turn on the lamp" [--gif a.gif]
        one instruction in one room from a random start: the parse, the behaviours, every action.

    python eval.py --expert DATA/alfred/valid_seen.jsonl.gz [--sample 500] [--out results.json]
        replays ALFRED's expert demonstrations (plan.low_actions) in the built-in house through the
        episode wrapper the agent uses; prints success rate, goal-condition rate, per task type, and
        the count of each failure cause. The summary counts every record read, skipped (with reasons) and
        evaluated; an unreadable part of the input exits 1. Ctrl-C / SIGTERM write the finished episodes
        to --out with "partial": true; `--resume results.json` replays only the others.
    python eval.py --perception [--n 240] [--out f.json] [--seg-figure docs/perception.png]
        the segmentation U-Net on frames of the unseen rooms (random poses, the generator's object
        placements), plain and with appearance jitter: mIoU, small-object mIoU, instance recall.
    python eval.py --slots DATA/movilan_slots [--split test] [--ckpt checkpoints/lang.pt] [--out results.json]
        the language module: intent accuracy, slot precision/recall/F1 (conlleval-style spans),
        per-label F1 and sentence exact match.

DATA is the data directory: --data-root DIR, else $MOVILAN_DATA, else DATA_ROOT (house/config.py).
"""
import argparse
import collections
import json
import multiprocessing as mp
import os
import random
import signal
import sys
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

import models
import movilan
import planner
from house import alfred, config, grounding_data, maps, scene as sc, sim, subgoals, tasks
from house import episode as ep
from house.cli import (UsageError, add_debug_flag, check_output_path, cli_errors, natural_int, open_checkpoint,
                       positive_int, read_json, write_json)
from house.config import DATA_ROOT, data_root
from house.pictures import (draw_episode, figure_point, grounding_row, mapping_figures, save_gif, save_rows,
                            segmentation_row)
from house.replay import eval_expert, expert_exit_code, print_expert_report
from house.samples import (JitterConfig, appearance_jitter, class_labels, map_samples, perception_frames,
                           segmentation_classes)
from house.scoring import (class_ious, eval_colour_lookup, instance_recall, language_metrics, map_scores,
                           score_behaviour, sentence_words, summarize_rows)

ROOT = Path(__file__).resolve().parent
CHECKPOINTS = ROOT / "checkpoints"
LANG_COMMAND = "python train.py lang --slot-data DATA/movilan_slots"


# ---------------------------------------------------------------------------------------
# The MoViLan agent on episodes: the episode loop (ALFRED's eval_task.py), the ablation rows,
# sub-goal evaluation (Table 2), shards and merges, and the one-instruction run.
# ---------------------------------------------------------------------------------------
ROWS = {
    "MoViLan":                      {"policy": "movilan", "segmentation": "learned", "map": "gcn"},
    "MoViLan + PerfectMap":         {"policy": "movilan", "segmentation": "learned", "map": "true"},
    "MoViLan + GTSeg":              {"policy": "movilan", "segmentation": "ground truth", "map": "gcn"},
    "MoViLan (projection only)":    {"policy": "movilan", "segmentation": "learned", "map": "projection"},
    "MoViLan + GTSeg + PerfectMap": {"policy": "movilan", "segmentation": "ground truth", "map": "true"},
}
"""Each ablation row by what it changes: the policy, where the instance segmentation comes from (the
learned U-Net, or the ground truth's anonymous instances) and the map the agent plans on (the GCN's, the
projection alone, or the true egocentric window)."""
DEFAULT_ROWS = ("MoViLan", "MoViLan + PerfectMap")
"""The rows `python eval.py` prints (the paper's Table 1: the agent and its + PerfectMap ablation); the
others come with --rows: + GTSeg, the projection-only map, and both ground-truth stand-ins at once (what
the behaviours and the planner alone reach)."""
PAPER_DESCRIPTION = "ALFRED tests_unseen, human instructions, Unity AI2-THOR"
"""What the paper's Table 1 and 2 figures were measured on (printed beside ours, which differ)."""
PAPER_TABLE1 = {"MoViLan": {"success_rate": 0.37, "goal_condition_rate": 0.45},
                "MoViLan + PerfectMap": {"success_rate": 0.60, "goal_condition_rate": 0.72}}
PAPER_TABLE2 = {}   # the paper's sub-goal figures are not in the text this repository was built from


class OracleBehaviour(NamedTuple):
    """A behaviour written from the expert's high-level plan (--parse expert): what a perfect parse of
    each sentence gives. Same fields as planner.Behaviour."""
    subgoal: str
    branch: str
    objects: tuple
    actions: tuple = ()
    toggle: str = ""
    words: dict = {}
    sentence: str = ""
    note: str = ""
    close: tuple = ()


def expert_behaviours(episode, types, sentences=()):
    """The behaviours of an episode's high_pddl, its lower-case arguments mapped to the room's types."""
    by_lower = {t.lower(): t for t in types}
    by_lower.update({t.lower() + "sliced": t + "Sliced" for t in types})
    out = []
    for i, h in enumerate(episode.plan["high_pddl"]):
        d = h["discrete_action"]
        name, args = d["action"], [by_lower.get(a, a) for a in d.get("args", [])]
        if name == "NoOp":
            continue
        if name in ("HeatObject", "CoolObject", "CleanObject"):
            args = args[:1] + [{"HeatObject": "Microwave", "CoolObject": "Fridge", "CleanObject": "SinkBasin"}[name]]
        if name == "SliceObject":
            args = args[:1] + ["Knife"]
        objects = tuple((a, "ButterKnife") if a == "Knife" else (a,) for a in args)
        sentence = sentences[i] if i < len(sentences) else ""
        out.append(OracleBehaviour(name, "expert", objects, sentence=sentence))
    return out


TRAIN_COMMANDS = {"lang.pt": LANG_COMMAND, "graph.json": "python train.py graph", "gcn.pt": "python train.py gcn",
                  "seg.pt": "python train.py seg", "lingunet.pt": "python train.py lingunet"}
"""Checkpoint file -> the command that makes it (named when a row needs one that is missing)."""


def row_flags(row):
    """An ablation row's flags (ROWS): a copy, which a test may change."""
    return dict(ROWS[row])


def row_checkpoints(row, parse="language", lang_ckpt=None, graph=None, checkpoints=None):
    """{name: path} of every checkpoint the row runs on. A row never falls back to a weaker stand-in:
    only + GTSeg rows run without seg.pt, only + PerfectMap and projection-only rows without gcn.pt."""
    folder = Path(checkpoints or CHECKPOINTS)
    flags = row_flags(row)
    need = {}
    if parse == "language":
        need["lang.pt"] = Path(lang_ckpt or folder / "lang.pt")
        if graph is not False:
            need["graph.json"] = Path(graph or folder / "graph.json")
    if flags["map"] == "gcn":
        need["gcn.pt"] = folder / "gcn.pt"
    if flags["segmentation"] == "learned":
        need["seg.pt"] = folder / "seg.pt"
    need["lingunet.pt"] = folder / "lingunet.pt"
    return need


def missing_checkpoints(rows, spec):
    """One line per row that needs a checkpoint which is not there, naming the command that makes it."""
    lines = []
    for row in rows:
        for name, path in row_checkpoints(row, spec["parse"], spec.get("lang_ckpt"), spec.get("graph"),
                                          spec.get("checkpoints")).items():
            if not path.is_file():
                lines.append(f"row '{row}' needs {path}: make it with `{TRAIN_COMMANDS[name]}`")
                break
    return lines


def load_agent(row, parse="language", lang_ckpt=None, graph=None, checkpoints=None):
    """The agent of one ablation row, every module from its checkpoint (row_checkpoints).
    Returns (agent, observe-flags). `graph`: a path, None for the default, False for no graph."""
    spec = {"parse": parse, "lang_ckpt": lang_ckpt, "graph": graph, "checkpoints": checkpoints}
    missing = missing_checkpoints([row], spec)
    if missing:
        raise FileNotFoundError(missing[0])
    need, flags = row_checkpoints(row, parse, lang_ckpt, graph, checkpoints), row_flags(row)
    language = models.load_joint_bert(need["lang.pt"]) if "lang.pt" in need else None
    knowledge = planner.load_graph(need["graph.json"]) if "graph.json" in need else None
    gcn = models.load_gcn(need["gcn.pt"]) if "gcn.pt" in need else None
    segmenter = movilan.load_segmenter(need["seg.pt"]) if "seg.pt" in need else None
    grounding = movilan.load_grounding(need["lingunet.pt"], segmenter=need.get("seg.pt"))
    agent = movilan.MoViLan(language=language, gcn=gcn, segmenter=segmenter, graph=knowledge, grounding=grounding)
    return agent, flags


OBSERVATION_KEYS = frozenset({"rgb", "depth", "lastActionSuccess", "errorMessage"})
"""What every row's agent sees (DESIGN.md: the frame, depth, success and a scrubbed failure reason)."""


def observation_keys(flags):
    """The exact key set a row's agent is handed: + GTSeg adds the anonymous instances, + PerfectMap the
    true egocentric map."""
    keys = set(OBSERVATION_KEYS)
    if flags["segmentation"] == "ground truth":
        keys |= {"instances", "instance_types"}
    if flags["map"] == "true":
        keys.add("true_map")
    return frozenset(keys)


class BoundaryError(RuntimeError):
    """An observation whose keys are not its row's: a bug in the evaluation, never one episode's failure."""


def check_observation(view, flags):
    """Raise BoundaryError naming the first key the row's agent may not be handed (or is missing)."""
    keys, allowed = set(view), observation_keys(flags)
    extra, missing = sorted(keys - allowed), sorted(allowed - keys)
    if extra:
        raise BoundaryError(f"the observation holds '{extra[0]}', which this row's agent may not see")
    if missing:
        raise BoundaryError(f"the observation lacks '{missing[0]}'")


def observe(env, flags, failed_before):
    """What the agent is handed after a step (house.episode.agent_view), a failed mask made visible: a
    read-only Observation with exactly the row's keys (observation_keys)."""
    view = ep.agent_view(env.event, flags["segmentation"] == "ground truth")
    if len(env.failed) > failed_before:
        view["lastActionSuccess"] = False
        view["errorMessage"] = ep.failure_reason(env.failed[-1][1])
    if flags["map"] == "true":
        view["true_map"] = maps.true_map(env.house, None, map_anchor(env.house))
    return ep.Observation(view)


def map_anchor(house):
    """house.maps.true_map needs a target type; the agent plans only on navigable / obstacle, so the
    static type of the smallest footprint is asked for (its cells count as obstacle)."""
    def area(o):
        lo, hi = sc.aabb(o)
        return float((hi - lo)[0] * (hi - lo)[2])
    return min((o for o in house.objects if not o.get("pickupable")), key=area)["objectType"]


def take(env, action):
    """Send the agent's action through the episode wrapper (interactions by ALFRED's mask protocol)."""
    if isinstance(action, str):
        env.step({"action": action})
    else:
        env.interact(action[0], action[1])


def run_episode(agent, flags, episode, annotation, parse="language", trace=None, max_steps=None):
    """One (trajectory, annotation) pair, ALFRED's eval_task.py loop: act until Stop, 1000 steps or 10
    failed actions; the agent sees only agent_view (and, for its ablation rows, the true map or the
    ground-truth instances)."""
    env = ep.EpisodeEnv(episode)
    sentences = list(annotation.get("high_descs", []))
    behaviours = None
    if parse == "expert":
        behaviours = expert_behaviours(episode, sorted({o["objectType"] for o in env.house.objects}), sentences)
    memory = agent.start(annotation.get("task_desc", ""), sentences, behaviours)
    view = observe(env, flags, 0)
    while not env.done and (max_steps is None or env.steps < max_steps):
        failed_before = len(env.failed)
        check_observation(view, flags)
        action, memory = agent.act(view, memory)
        if trace is not None:
            trace(env, action, memory)
        if action == "Stop":
            env.step({"action": "Stop"})
            break
        take(env, action)
        view = observe(env, flags, failed_before)
    record = env.record()
    record["failed_behaviours"] = [reason for _, reason in memory.failed_behaviours]
    record["first_failure"] = ep.failure_cause(*env.failed[0]) if env.failed else ""
    return record, memory, env


def run_subgoal(agent, flags, episode, annotation, index, parse="language"):
    """ALFRED's sub-goal evaluation of sub-goal `index`: the expert's actions before it are replayed (the
    agent takes their frames and actions as its own history), then the agent acts on that sub-goal's
    sentence alone until the condition holds (house.subgoals), Stop, 1000 steps or 10 failed actions."""
    env = ep.EpisodeEnv(episode)
    check = subgoals.SubgoalCheck(episode, index)
    sentences = list(annotation.get("high_descs", []))
    memory = agent.start("", [], [])
    view, held = observe(env, flags, 0), ""
    check_observation(view, flags)
    memory = agent.witness(view, memory, "")
    for a in subgoals.expert_prefix(episode, index):
        api = a["api_action"]
        seen = seen_type(agent, view, env.event, env.scene_ids(api).get("objectId", "")) \
            if api["action"] == "PickupObject" else ""
        env.step(dict(api))
        if env.event.metadata["lastActionSuccess"]:
            held = seen if api["action"] == "PickupObject" else "" if api["action"] == "PutObject" else held
        view = observe(env, flags, len(env.failed))
        check_observation(view, flags)
        memory = agent.witness(view, memory, api["action"], held)
    if parse == "expert":
        mine = [expert_behaviours(episode, sorted({o["objectType"] for o in env.house.objects}), sentences)[
            sum(1 for j in range(index) if subgoals.discrete(episode, j)[0] != "NoOp")]]
    else:
        mine = agent.read("", [sentences[index] if index < len(sentences) else ""])
    memory = agent.follow(memory, mine)
    env.steps, env.failures = 0, 0
    check.begin(env)
    view = observe(env, flags, len(env.failed))
    done = check.satisfied(env) and check.kind != "GotoLocation"
    while not done and not env.done:
        failed_before = len(env.failed)
        check_observation(view, flags)
        action, memory = agent.act(view, memory)
        if action == "Stop":
            break
        take(env, action)
        view = observe(env, flags, failed_before)
        done = check.satisfied(env)
    return {"task_id": episode.task_id, "subgoal": check.kind, "index": index, "success": bool(done),
            "agent_steps": env.steps}


def seen_type(agent, view, event, object_id):
    """The type the row's own segmentation gives the object the expert is about to pick up: the label at
    the pixel of its drawn mask nearest the mask's centre (the agent is told what it holds as it would
    see it, never the house's type). '' when the object is not in the frame or the pixel is unlabelled."""
    colour = next((c for c, name in event.color_to_object_id.items() if name == object_id), None)
    if colour is None:
        return ""
    rows, cols = np.nonzero((event.instance_segmentation_frame == np.asarray(colour)).all(-1))
    if not len(rows):
        return ""
    k = int(np.argmin((rows - rows.mean()) ** 2 + (cols - cols.mean()) ** 2))
    if "instances" in view:
        instances, types = view["instances"], view["instance_types"]
    else:
        instances, types = agent.segmenter(view["rgb"], view["depth"])
    return types.get(int(np.asarray(instances)[rows[k], cols[k]]), "")


def run_subgoals(pairs, row, spec, log=sys.stdout):
    """Table 2: every evaluable sub-goal of every pair, with the row's agent."""
    agent, flags = load_agent(row, spec["parse"], spec.get("lang_ckpt"), spec.get("graph"), spec.get("checkpoints"))
    records = []
    try:
        for episode, a in pairs:
            annotation = episode.annotations[a] if episode.annotations else {}
            for index in subgoals.evaluable(episode):
                try:
                    record = run_subgoal(agent, flags, episode, annotation, index, spec["parse"])
                except BoundaryError:
                    raise
                except Exception as err:   # logged and counted as a failure
                    record = {"task_id": episode.task_id, "subgoal": subgoals.discrete(episode, index)[0],
                              "index": index, "success": False, "agent_steps": 0,
                              "error": f"{type(err).__name__}: {err}"}
                    print(f"  sub-goal {episode.task_id}#{index}: {record['error']}", file=log, flush=True)
                record["annotation"] = a
                records.append(record)
            print(f"  [Table 2] {episode.task_id}#{a}: " + " ".join(
                f"{r['subgoal']}={'ok' if r['success'] else 'no'}" for r in records if r["task_id"] == episode.task_id
                and r["annotation"] == a), file=log, flush=True)
    except KeyboardInterrupt:   # Table 1 and the sub-goals done so far are kept and written
        print(f"  [Table 2] interrupted: {len(records)} sub-goals kept", file=log, flush=True)
    return records


def episode_pairs(episodes):
    """Every (trajectory, annotation) pair, as ALFRED's leaderboard counts them."""
    return [(e, i) for e in episodes for i in range(max(1, len(e.annotations)))]


def agent_records(pairs, row, spec, figures=None, log=sys.stdout):
    """Run one ablation row over (episode, annotation index) pairs; one progress line per episode. An
    exception inside an episode is logged with its task id and counted as a failure. `spec`: parse,
    lang_ckpt, graph (load_agent's arguments)."""
    parse = spec["parse"]
    agent, flags = load_agent(row, parse, spec.get("lang_ckpt"), spec.get("graph"), spec.get("checkpoints"))
    records, t0 = [], time.perf_counter()
    try:
        for n, (episode, a) in enumerate(pairs):
            annotation = episode.annotations[a] if episode.annotations else {}
            t1 = time.perf_counter()
            try:
                path = [] if figures else None
                record, memory, env = run_episode(agent, flags, episode, annotation, parse, trace=(
                    None if path is None else lambda env, action, mem: path.append(figure_point(env))),
                    max_steps=spec.get("max_steps"))
                if figures:
                    draw_episode(Path(figures), f"{row}_{episode.task_id}_{a}", env, memory, path, record)
            except BoundaryError:
                raise
            except Exception as err:   # one broken episode must not stop the evaluation
                total = 1
                try:
                    total = ep.goal_total(episode)
                except Exception:
                    pass
                record = ep.episode_record(episode, 0, total, 0)
                record.update(failed_behaviours=[], first_failure=f"exception: {type(err).__name__}: {err}")
                print(f"  {episode.task_id}: {type(err).__name__}: {err}", file=log, flush=True)
            record.update(annotation=a, row=row, seconds=round(time.perf_counter() - t1, 2))
            records.append(record)
            elapsed = time.perf_counter() - t0
            eta = elapsed / (n + 1) * (len(pairs) - n - 1)
            print(f"  [{row}] {n + 1}/{len(pairs)} {episode.task_id}#{a} {episode.task_type:34s} "
                  f"{'success' if record['success'] else 'failure'} {record['agent_steps']:4d} steps "
                  f"{record['seconds']:5.1f} s  ETA {eta / 60:4.1f} min", file=log, flush=True)
    except KeyboardInterrupt:
        print(f"  [{row}] interrupted: {len(records)} episodes kept", file=log, flush=True)
    return records


def agent_results(records, rows, data, seconds, subgoal_records=()):
    summaries = summarize_rows(records, rows)
    first = next((r for r in rows if r in summaries), None)
    result = {"data": data, "rows": list(rows), "seconds": round(seconds, 1)}
    if first is not None:
        result.update({k: summaries[first][k] for k in ("success_rate", "goal_condition_rate", "plw_success_rate",
                                                         "plw_goal_condition_rate", "episodes", "per_type",
                                                         "failures", "success_ci", "goal_condition_ci")})
    result["ablations"] = summaries
    result["subgoals"] = subgoal_rates(subgoal_records)
    result["records"] = list(records)
    result["subgoal_records"] = list(subgoal_records)
    return result


def subgoal_rates(records):
    rates = {}
    for kind in planner.SUBGOALS:
        mine = [r for r in records if r["subgoal"] == kind]
        if mine:
            rates[kind] = sum(r["success"] for r in mine) / len(mine)
    return rates


def print_agent_report(m):
    print(f"\n{m['data']}: {m.get('episodes', 0)} episodes, {m['seconds']} s")
    print("Table 1 (task success SR, goal conditions GC, path-length weighted; 95% Wilson intervals)")
    print(f"  ours:  {m.get('data_description', m['data'])}")
    print(f"  paper: {m.get('paper_description', PAPER_DESCRIPTION)} (a different benchmark: compare with care)")
    print(f"{'row':28s} {'SR':>6s} {'95% CI':>13s} {'GC':>6s} {'95% CI':>13s} {'PLW-SR':>7s} {'PLW-GC':>7s}  paper SR / GC")
    for row, s in m["ablations"].items():
        paper = PAPER_TABLE1.get(row)
        ref = f"{100 * paper['success_rate']:.0f} / {100 * paper['goal_condition_rate']:.0f}" if paper else "-"
        lo, hi = s["success_ci"]
        glo, ghi = s["goal_condition_ci"]
        print(f"{row:28s} {100 * s['success_rate']:6.1f} [{100 * lo:4.1f}, {100 * hi:5.1f}] "
              f"{100 * s['goal_condition_rate']:6.1f} [{100 * glo:4.1f}, {100 * ghi:5.1f}] "
              f"{100 * s['plw_success_rate']:7.1f} {100 * s['plw_goal_condition_rate']:7.1f}  {ref}")
    first = next(iter(m["ablations"].values()), None)
    if first:
        print(f"\nper task type ({m['rows'][0]})")
        print(f"{'task type':36s} {'episodes':>8s} {'SR':>7s} {'GC':>7s}")
        for kind, r in first["per_type"].items():
            print(f"{kind:36s} {r['episodes']:8d} {100 * r['success_rate']:7.1f} {100 * r['goal_condition_rate']:7.1f}")
        if first["failures"]:
            print("failure causes (first behaviour given up, else first failed action)")
            for cause, n in list(first["failures"].items())[:12]:
                print(f"  {n:4d}  {cause}")
    if m["subgoals"]:
        print("\nTable 2 (sub-goal success)")
        for kind, rate in m["subgoals"].items():
            n = sum(r["subgoal"] == kind for r in m["subgoal_records"])
            paper = PAPER_TABLE2.get(kind)
            print(f"{kind:14s} {100 * rate:6.1f}  ({n} sub-goals)  paper {'-' if paper is None else f'{100 * paper:.0f}'}")


def shard_of(pairs, shard):
    """Pairs i with i % n == k of shard 'k/n'."""
    k, n = (int(x) for x in shard.split("/"))
    if not 0 <= k < n:
        raise ValueError(f"--shard {shard}: expected i/n with 0 <= i < n")
    return [p for i, p in enumerate(pairs) if i % n == k]


def one_torch_thread():
    """A worker process computes on one thread (N workers on N cores, not N x N threads), leaves Ctrl-C
    to the parent (which writes the partial results) and ends quietly when the pool stops it."""
    torch.set_num_threads(1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def run_rows(pairs, rows, spec, workers=1, figures=None):
    """Every row over the pairs, in `workers` processes (pairs split round-robin)."""
    if workers <= 1:
        return [r for row in rows for r in agent_records(pairs, row, spec, figures)]
    jobs = [(pairs[k::workers], row, spec, figures) for row in rows for k in range(workers)]
    with mp.get_context("fork").Pool(workers, initializer=one_torch_thread) as pool:
        parts = pool.starmap(agent_records, jobs)
    return [r for part in parts for r in part]


def eval_agent(episodes, data, rows, spec, workers=1, shard=None, sample=0, seed=0, subgoals=False, figures=None,
               first_annotation=False):
    """Table 1 (and with `subgoals` Table 2) of the agent on the episodes' (trajectory, annotation) pairs
    (with `first_annotation`, the first annotation of each trajectory only)."""
    if sample:
        episodes = alfred.fixed_sample(episodes, sample, seed)
    pairs = [(e, 0) for e in episodes] if first_annotation else episode_pairs(episodes)
    if shard:
        pairs = shard_of(pairs, shard)
    print(f"{data}: {len(pairs)} (trajectory, annotation) pairs, rows: {', '.join(rows)}, "
          f"{workers} worker(s), behaviours from the {spec['parse']}", flush=True)
    t0 = time.perf_counter()
    records = run_rows(pairs, rows, spec, workers, figures)
    subgoal_records = run_subgoals(pairs, rows[0], spec) if subgoals else []
    result = agent_results(records, rows, data, time.perf_counter() - t0, subgoal_records)
    result["parse"] = spec["parse"]
    return result


def merge_results(paths):
    """One result from shard results: every figure recomputed from the records."""
    parts = [json.loads(Path(p).read_text()) for p in paths]
    rows = parts[0]["rows"]
    records = [r for p in parts for r in p["records"]]
    subs = [r for p in parts for r in p.get("subgoal_records", [])]
    return agent_results(records, rows, parts[0]["data"], sum(p["seconds"] for p in parts), subs)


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


def default_episodes(n_per_type=8, split="test", seed=None):
    """A generated benchmark of the agent (house/config.py AGENT_SPLITS): n_per_type episodes per task
    type in the split's rooms, at the split's seed unless another is given."""
    rooms, split_seed = config.AGENT_SPLITS[split]
    seed = split_seed if seed is None else seed
    records = tasks.generate(7 * n_per_type, rooms, seed)
    return [alfred.episode_from_record(r, f"generated:{rooms}:{seed}:{i}") for i, r in enumerate(records)]


def taskless_episode(number, seed=0):
    """An episode in room `number` with the generator's random object placement, a random start and no
    task: a room to act in (one instruction, tests)."""
    rng = random.Random(seed)
    poses, _ = tasks.placed_objects(rng, number, tasks.GeneratorConfig())
    cells = sorted(sim.House(f"FloorPlan{number}", 32, 32).reachable_cells)
    cell = cells[rng.randrange(len(cells))]
    record = {"task_id": "one_instruction", "task_type": "pick_and_place_simple",
              "pddl_params": {"object_target": "", "parent_target": "", "toggle_target": "", "mrecep_target": "",
                              "object_sliced": False},
              "scene": {"scene_num": number, "floor_plan": f"FloorPlan{number}", "object_poses": poses,
                        "object_toggles": [], "dirty_and_empty": False,
                        "init_action": {"action": "TeleportFull", "horizon": 30, "rotateOnTeleport": True,
                                        "rotation": rng.choice([0, 90, 180, 270]), "x": cell[0] * sc.GRID,
                                        "y": sc.AGENT_Y, "z": cell[1] * sc.GRID}},
              "plan": {"high_pddl": [], "low_actions": []}, "turk_annotations": {"anns": []}}
    return alfred.episode_from_record(record, "one instruction")


def one_instruction(scene_name, instruction, seed=0, gif=None, lang_ckpt=None, graph=None, max_steps=300,
                    checkpoints=None):
    """Run the agent on one instruction in one room from a random start: prints the parse, the
    behaviours and every action with its result; with `gif`, writes the episode's frames."""
    episode = taskless_episode(config.room_number(sc.normalize_scene(scene_name)), seed)
    agent, flags = load_agent("MoViLan", "language", lang_ckpt, graph, checkpoints)
    model, tokenizer = agent.language
    for sentence, parse in zip([instruction], planner.parse_sentences(model, tokenizer, [instruction])):
        print(f"parse: intent {parse.intent}; " + " ".join(f"{w}/{s}" for w, s in zip(parse.words, parse.slots)))
    env = ep.EpisodeEnv(episode)
    memory = agent.start("", [instruction])
    for b in memory.behaviours:
        print(f"behaviour: {b.subgoal} {b.branch} {b.objects} {b.note}")
    frames = [env.event.frame.copy()]
    view = observe(env, flags, 0)
    shown = 0
    while not env.done and env.steps < max_steps:
        failed_before = len(env.failed)
        action, memory = agent.act(view, memory)
        for step, index, message in memory.log[shown:]:
            print(f"  [{step}] {message}")
        shown = len(memory.log)
        if action == "Stop":
            print(f"{env.steps:4d} Stop")
            break
        take(env, action)
        view = observe(env, flags, failed_before)
        frames.append(env.event.frame.copy())
        name = action if isinstance(action, str) else f"{action[0]} (mask of {int(action[1].sum())} pixels)"
        result = "ok" if view["lastActionSuccess"] else f"failed: {view['errorMessage']}"
        print(f"{env.steps:4d} {name:40s} {result}")
    if gif:
        save_gif(frames, gif)
    return 0


# ---------------------------------------------------------------------------------------
# The modules one at a time: the language module on slot data (--slots), label comparison
# (--disambiguation), the mapping table (--mapping), segmentation and grounding (--perception,
# --grounding) and instructions -> behaviours against ALFRED's plans (--language-only).
# ---------------------------------------------------------------------------------------

def eval_slots(slot_dir: Path, ckpt: Path, split: str = "test") -> dict:
    """Intent accuracy, slot F1, per-label F1 and exact match of a checkpoint on one split."""
    model, tokenizer = open_checkpoint(ckpt, models.load_joint_bert, LANG_COMMAND)
    examples = models.read_slot_split(slot_dir, split)
    t0 = time.perf_counter()
    metrics = models.evaluate_examples(model, tokenizer, examples)
    return {"data": str(slot_dir), "split": split, "ckpt": str(ckpt),
            "seconds": round(time.perf_counter() - t0, 2), **metrics}


def print_slot_report(m: dict) -> None:
    print(f"{m['data']} [{m['split']}], {m['n_sentences']} sentences, checkpoint {m['ckpt']}")
    print(f"intent accuracy  {100 * m['intent_accuracy']:6.2f}%")
    print(f"slot F1          {100 * m['slot_f1']:6.2f}%  (precision {100 * m['slot_precision']:.2f}%, "
          f"recall {100 * m['slot_recall']:.2f}%)")
    print(f"exact match      {100 * m['exact_match']:6.2f}%  (intent and every slot right)")
    print(f"{'label':18s} {'P':>7s} {'R':>7s} {'F1':>7s} {'spans':>6s}")
    for lab, s in m["per_label"].items():
        print(f"{lab:18s} {100 * s['precision']:7.2f} {100 * s['recall']:7.2f} "
              f"{100 * s['f1']:7.2f} {s['support']:6d}")


# eval.py --disambiguation FILE: label comparison on alternative names of house objects.
# FILE is a TSV, one row per name: word<TAB>true type<TAB>candidate types, comma-separated
# (the classes in view); blank lines and lines starting with '#' are skipped.

DISAMBIGUATION_LIST = ROOT / "tests" / "alternative_names.tsv"


def read_disambiguation_rows(path: Path) -> list[tuple[int, str, str, list[str]]]:
    """(line number, word, true type, candidates) per well-formed row; each bad row is reported on
    one line naming the file and the line, and left out."""
    rows = []
    for i, line in enumerate(Path(path).read_text(encoding="utf-8").splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        fields = line.split("\t")
        if len(fields) != 3:
            print(f"{path}:{i}: skipped, expected 3 tab-separated fields (word, true type, candidate "
                  f"types), found {len(fields)}")
            continue
        word, true_type, candidates = (f.strip() for f in fields)
        candidates = [c.strip() for c in candidates.split(",") if c.strip()]
        if not any(ch.isalnum() for ch in word):
            print(f"{path}:{i}: skipped, the word {word!r} has no letter or digit")
        elif true_type not in candidates:
            print(f"{path}:{i}: skipped, the true type {true_type!r} is not among the candidates {candidates}")
        else:
            rows.append((i, word, true_type, candidates))
    return rows


def eval_disambiguation(path: Path) -> dict:
    """Answer each row by label comparison (movilan.disambiguate): `accuracy` is the share of rows whose
    most similar candidate is the true type (the paper's rule); with the agent's "not in view" threshold,
    also the share answered right and, on each row with its true type taken out, the share answered
    "not in view"."""
    rows = read_disambiguation_rows(path)
    t0 = time.perf_counter()
    best = [movilan.disambiguate(word, candidates, threshold=-1.0) for _, word, _, candidates in rows]
    seconds = time.perf_counter() - t0
    kept = [movilan.disambiguate(word, candidates) for _, word, _, candidates in rows]
    absent = [movilan.disambiguate(word, [c for c in candidates if c != true]) for _, word, true, candidates in rows]
    wrong = [{"line": i, "word": w, "true": t, "answer": a} for (i, w, t, _), a in zip(rows, best) if a != t]
    n = max(1, len(rows))
    return {"disambiguation": {
        "accuracy": (len(rows) - len(wrong)) / n, "rows": len(rows), "file": str(path),
        "threshold": movilan.LABEL_THRESHOLD,
        "accuracy_with_threshold": sum(a == r[2] for a, r in zip(kept, rows)) / n,
        "not_in_view_when_absent": sum(a is None for a in absent) / n,
        "wrong": wrong, "ms_per_row": round(1000 * seconds / n, 1)}}


def print_disambiguation_report(m: dict) -> None:
    d = m["disambiguation"]
    print(f"{d['file']}: {d['rows']} rows, label comparison")
    print(f"disambiguation accuracy {100 * d['accuracy']:6.2f}%  ({d['rows'] - len(d['wrong'])}/{d['rows']}, "
          f"the most similar candidate; {d['ms_per_row']} ms per row)")
    print(f"with the 'not in view' threshold {d['threshold']}: {100 * d['accuracy_with_threshold']:.2f}% right; "
          f"true type taken out: {100 * d['not_in_view_when_absent']:.2f}% answered 'not in view'")
    for w in d["wrong"]:
        print(f"  line {w['line']:3d}  {w['word']!r}: {w['answer']} (true {w['true']})")


# eval.py --mapping: the paper's mapping table (projection alone vs projection + GCN)

PAPER_MAPPING = {"projection": {"navigable": 0.651, "big": 0.623, "medium": 0.602, "small": 0.553},
                 "gcn": {"navigable": 0.955, "big": 0.932, "medium": 0.914, "small": 0.896}}


MAP_ROOM_SPLITS = {"unseen": "unseen", "seen": "training", "dev": "dev"}


def eval_mapping(split="unseen", n=60, seed=0, ckpt=None, figures=None, threads=1) -> dict:
    """Projection alone vs projection + GCN on n panoramas of the chosen rooms (unseen: ALFRED's 12;
    seen: the training rooms at new poses with re-placed objects; dev: the 8 held-out train rooms)."""
    torch.set_num_threads(threads)
    ckpt = Path(ckpt or ROOT / "checkpoints" / "gcn.pt")
    gcn = models.load_gcn(ckpt)
    cfg = movilan.MappingConfig(size=gcn.cfg.size)
    print(f"mapping: {n} panoramas in the {split} rooms (seed {seed}), GCN {ckpt}", flush=True)
    t0 = time.perf_counter()
    samples = list(map_samples(MAP_ROOM_SPLITS[split], n, seed, cfg.size, movilan.TARGET_SIZE_GROUPS,
                               lambda views, target: movilan.project_panorama(views, target, cfg),
                               placements=split == "seen", progress=max(n // 4, 1), keep_views=1 if figures else 0))
    p = np.stack([s["p"] for s in samples])
    truth = np.stack([s["truth"] for s in samples])
    groups = [s["group"] for s in samples]
    observed = p[..., :3].sum(-1) > 0
    proj = movilan.projection_labels(p)
    with torch.no_grad():
        logp = torch.cat([gcn(torch.from_numpy(movilan.gcn_features(p[i:i + 32]))) for i in range(0, len(p), 32)])
    refined = logp.argmax(-1).reshape(truth.shape).numpy()
    out = {"projection": map_scores(proj, truth, groups, observed), "gcn": map_scores(refined, truth, groups, observed),
           "samples": len(samples), "rooms": split, "seed": seed, "checkpoint": str(ckpt),
           "targets": {g: groups.count(g) for g in ("big", "medium", "small")},
           "unobserved_navigable": float(((truth == movilan.NAVIGABLE) & ~observed).sum()
                                         / max((truth == movilan.NAVIGABLE).sum(), 1)),
           "seconds": round(time.perf_counter() - t0, 1)}
    if figures:
        out["figures"] = mapping_figures(Path(figures), samples[:1], proj[:1], refined[:1], split, seed)
    return out


def print_mapping_report(m: dict) -> None:
    pj, gc = m["projection"], m["gcn"]
    pct = lambda x: f"{100 * x:5.1f}"
    print(f"{m['samples']} panoramas in the {m['rooms']} rooms ({m['targets']}), {m['seconds']} s; "
          f"{pct(m['unobserved_navigable'])}% of the navigable cells get no evidence")
    print(f"{'recall (mean ± std over samples)':34s} {'projection':>16s} {'+ GCN':>16s}   paper: proj  GCN")
    for k in ("navigable", "big", "medium", "small"):
        label = k if k == "navigable" else f"target, {k}"
        print(f"  {label:32s} {pct(pj['recall'][k])} ± {pct(pj['recall_std'][k])}  "
              f"{pct(gc['recall'][k])} ± {pct(gc['recall_std'][k])}   "
              f"{pct(PAPER_MAPPING['projection'][k])} {pct(PAPER_MAPPING['gcn'][k])}")
    for k in ("navigable", "target"):
        print(f"  {'precision, ' + k:32s} {pct(pj['precision'][k]):>16s} {pct(gc['precision'][k]):>16s}")
    print(f"  {'cell accuracy':32s} {pct(pj['cell_accuracy']):>16s} {pct(gc['cell_accuracy']):>16s}")
    print(f"  {'mean IoU (4 classes)':32s} {pct(pj['miou']):>16s} {pct(gc['miou']):>16s}")
    print(f"on the {pct(pj['observed']['share_of_cells'])}% of cells with evidence:")
    for k in ("navigable", "big", "medium", "small"):
        print(f"  {'recall, ' + k:32s} {pct(pj['observed']['recall'][k]):>16s} {pct(gc['observed']['recall'][k]):>16s}")
    print(f"  {'cell accuracy':32s} {pct(pj['observed']['cell_accuracy']):>16s} "
          f"{pct(gc['observed']['cell_accuracy']):>16s}")


# Perception: the segmentation figures (mIoU, small-object mIoU, instance recall) on frames of
# house/samples.py (random reachable poses, the generator's random object placements, appearance
# jitter); train.py seg draws its frames from the same sampler, in rooms('training').

def eval_perception(ckpt: Path, n: int = 240, seed: int = 0, split: str = "unseen",
                    jitter: JitterConfig | None = None, exact_head: bool = False,
                    look: str = "plain") -> dict:
    """The segmentation figures on n frames of rooms(split), plain and jittered (`jitter`: default
    JitterConfig()); `exact_head`: the U-Net's head on every pixel instead of coarse to fine
    (SegmentationUNet.classify)."""
    jitter = jitter or JitterConfig()
    try:
        model = models.load_segmentation_unet(ckpt)
    except FileNotFoundError as e:
        print(f"eval.py --perception: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    classes = model.cfg.classes
    small = set(segmentation_classes()[1])
    k = len(classes)
    conf = {"plain": np.zeros(k * k, np.int64), "jitter": np.zeros(k * k, np.int64)}
    recall = {"plain": [0, 0], "jitter": [0, 0]}
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    print(f"perception: {n} frames from rooms('{split}') (seed {seed}), {ckpt}", flush=True)
    with torch.no_grad():
        for i, frame in enumerate(perception_frames(split, n, seed, look=look)):
            labels = class_labels(frame, classes)
            for mode in ("plain", "jitter"):
                rgb = frame.rgb if mode == "plain" else appearance_jitter(frame.rgb, frame.entity, rng, jitter)
                x = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None]
                pred = model.classify(x, exact=exact_head)[0].numpy()
                conf[mode] += np.bincount(labels.ravel() * k + pred.ravel(), minlength=k * k)
                instances, types = movilan.split_instances(pred, frame.depth, classes, rgb=rgb)
                m, t = instance_recall(frame, instances, types)
                recall[mode][0] += m
                recall[mode][1] += t
            if (i + 1) % 20 == 0 or i + 1 == n:
                print(f"  {i + 1}/{n} frames ({time.perf_counter() - t0:.0f} s)", flush=True)
    iou, miou, miou_small = class_ious(conf["plain"], classes, small)
    _, j_miou, j_small = class_ious(conf["jitter"], classes, small)
    return {"segmentation": {
        "miou": miou, "miou_small": miou_small,
        "instance_recall": recall["plain"][0] / max(recall["plain"][1], 1),
        "per_class_iou": dict(sorted(iou.items())), "frames": n,
        "jitter": {"miou": j_miou, "miou_small": j_small,
                   "instance_recall": recall["jitter"][0] / max(recall["jitter"][1], 1)},
        "instances": recall["plain"][1], "split": split, "seed": seed, "checkpoint": str(ckpt),
        "exact_head": exact_head,
        "seconds": round(time.perf_counter() - t0, 1)}}


def perception_figure(ckpt: Path, out: Path, seed: int = 0, n: int = 4) -> None:
    """RGB | predicted classes | ground truth | predicted instances for n frames of the unseen
    rooms (one row each), written to `out` (PNG). Class colours: a fixed palette per class id."""
    model = models.load_segmentation_unet(ckpt)
    classes = model.cfg.classes
    rows = []
    for frame in perception_frames("unseen", n, seed + 1):
        with torch.no_grad():
            pred = model.classify(torch.from_numpy(frame.rgb).permute(2, 0, 1)[None])[0].numpy()
        instances, _ = movilan.split_instances(pred, frame.depth, classes, rgb=frame.rgb)
        rows.append(segmentation_row(frame.rgb, pred, class_labels(frame, classes), instances, len(classes)))
    save_rows(rows, out)


def print_perception_report(m: dict) -> None:
    s = m["segmentation"]
    print(f"segmentation on {s['frames']} frames of rooms('{s['split']}'): "
          f"{len(s['per_class_iou'])} classes present, {s['instances']} visible instances")
    print(f"{'':10s} {'mIoU':>7s} {'small':>7s} {'inst. recall':>13s}")
    for name, r in (("plain", s), ("jittered", s["jitter"])):
        print(f"{name:10s} {100 * r['miou']:6.2f}% {100 * r['miou_small']:6.2f}% {100 * r['instance_recall']:12.2f}%")
    worst = sorted(s["per_class_iou"].items(), key=lambda kv: kv[1])[:8]
    print("lowest IoU: " + ", ".join(f"{name} {100 * v:.1f}" for name, v in worst))


def print_colour_lookup_report(m: dict) -> None:
    c = m["colour_lookup"]
    print(f"colour lookup ({c['look']} look): {c['training_frames']} training-room frames -> "
          f"{c['frames']} frames of rooms('{c['split']}'): pixel accuracy {100 * c['pixel_accuracy']:.1f}%, "
          f"mIoU {100 * c['miou']:.1f} over {c['types']} types")


# Grounding: LingUNet's choice among 2+ instances of the target's type in view, on
# expressions generated in unseen-room frames (house/grounding_data.py), with the ground-truth
# instance masks (the figure measures the grounding, not the segmentation under it). A LingUNet
# that reads the segmentation's classes gets the U-Net's (checkpoints/seg.pt), as the agent would.

def eval_grounding(ckpt: Path, n: int = 300, seed: int = 0, split: str = "unseen", size: int | None = None) -> dict:
    """Share of n expressions with 2+ same-type candidates in view whose chosen instance
    (movilan.ground: the largest LingUNet probability mass) is the one the expression refers to,
    and the chance level (mean of 1 / candidates)."""
    try:
        model = movilan.load_grounding(ckpt)
    except FileNotFoundError as e:
        print(f"eval.py: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    right, chance, frames, last, feats, classes = 0, 0.0, 0, None, None, None
    per_relation = {}
    t0 = time.perf_counter()
    done = 0
    with torch.no_grad():
        for ex in grounding_data.examples(split, 10 ** 9, seed, size=size):
            if len(ex.candidates) < 2:
                continue
            if ex.rgb is not last:
                last, frames = ex.rgb, frames + 1
                x = torch.from_numpy(ex.rgb).permute(2, 0, 1)[None]
                feats = models.backbone_features(model.backbone, x, model.lingunet.cfg.encoder_size)
                if model.segmenter is not None:          # the U-Net's classes, not the true ones
                    classes = model.segmenter.classify(x)[0]
            kind = ex.instance_types[ex.target]
            chosen = movilan.ground(model, ex.rgb, list(zip(ex.words, ex.slots)), ex.instances,
                                    ex.instance_types, [kind], features=feats, classes=classes)
            ok = chosen == ex.target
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
    return {"grounding": {"accuracy": right / max(1, done), "chance": chance / max(1, done), "frames": frames,
                          "expressions": done, "split": split, "seed": seed, "checkpoint": str(ckpt),
                          "per_relation": {k: v[0] / v[1] for k, v in sorted(per_relation.items())},
                          "seconds": round(time.perf_counter() - t0, 1)}}


def eval_pixel_comparison(bank: Path, n: int = 100, seed: int = 0, split: str = "unseen", size: int | None = None,
                          max_types: int = 5) -> dict:
    """Pixel comparison on frames of rooms(split): per frame, the target's type names the word (its
    bank folder), one instance of each of up to max_types visible types are the candidates; right when
    movilan.disambiguate_by_pixels picks the instance of the word's type (no threshold)."""
    backbone = models.load_efficientnet_lite0(models.EfficientNetLite0()).eval()
    right = done = missing = 0
    chance, last = 0.0, None
    for ex in grounding_data.examples(split, 10 ** 9, seed, size=size):
        if ex.rgb is last:
            continue
        last = ex.rgb
        kind = ex.instance_types[ex.target]
        word = models.normalize_word(models.class_name_words(kind))
        one = {}
        for i in [ex.target] + sorted(ex.instance_types):
            t = ex.instance_types[i]
            if t not in grounding_data.STUFF and t not in one and (ex.instances == i).sum() >= 100:
                one[t] = i
        cands = list(one.values())[:max_types]
        if len(cands) < 2:
            continue
        try:
            chosen = movilan.disambiguate_by_pixels(backbone, word, ex.rgb, ex.instances, cands, bank, threshold=-1.0)
        except ValueError as e:
            print(f"eval.py --image-bank: {e}", file=sys.stderr)
            raise SystemExit(2) from None
        if chosen is None:
            missing += 1
            continue
        right += chosen == ex.target
        chance += 1 / len(cands)
        done += 1
        if done >= n:
            break
    return {"pixel_comparison": {"accuracy": right / max(1, done), "chance": chance / max(1, done),
                                 "frames": done, "words_not_in_bank": missing,
                                 "bank": str(bank), "split": split}}


def grounding_figure(ckpt: Path, out: Path, seed: int = 0, n: int = 4) -> None:
    """n unseen-room expressions with 2+ same-type candidates, one row each: the frame under its
    expression (slot tags: T target_obj, R refinement_obj, RR refinement_rel, TA / RA attributes),
    LingUNet's heat map over it, and the chosen instance (green: the one meant; red: another; the
    other candidates outlined in grey). Written to `out` (PNG)."""
    model = movilan.load_grounding(ckpt)
    rows, seen = [], set()
    for ex in grounding_data.examples("unseen", 10 ** 9, seed + 1):
        if len(ex.candidates) < 2 or ex.room in seen:
            continue
        seen.add(ex.room)
        words = list(zip(ex.words, ex.slots))
        p = movilan.grounding_map(model, ex.rgb, words).numpy()
        chosen = movilan.ground(model, ex.rgb, words, ex.instances, ex.instance_types, [ex.instance_types[ex.target]])
        rows.append(grounding_row(ex.rgb, words, p, ex.instances, ex.candidates, chosen, ex.target))
        if len(rows) == n:
            break
    save_rows(rows, out)


def print_grounding_report(m: dict) -> None:
    g = m["grounding"]
    print(f"grounding on {g['expressions']} expressions with 2+ same-type candidates in {g['frames']} frames "
          f"of rooms('{g['split']}'): {100 * g['accuracy']:.2f}% right (chance {100 * g['chance']:.2f}%)")
    print("by relation used: " + ", ".join(f"{k} {100 * v:.1f}%" for k, v in g["per_relation"].items()))


def print_pixel_comparison_report(m: dict) -> None:
    pc = m["pixel_comparison"]
    print(f"pixel comparison against {pc['bank']} on {pc['frames']} frames of rooms('{pc['split']}'): "
          f"{100 * pc['accuracy']:.2f}% right (chance {100 * pc['chance']:.2f}%; "
          f"{pc['words_not_in_bank']} words had no bank folder)")


# eval.py --language-only: instructions -> behaviours scored against ALFRED's plan.high_pddl,
# with no simulator (sentence i against the sub-goal whose high_idx is i, NoOp left out)

def eval_language(trajs: list[dict], model, tokenizer, graph, raw: bool = False, cfg=None) -> dict:
    """Every annotation of every trajectory through the parser and the rule tree, scored per sentence."""
    cfg = cfg or planner.PlannerConfig()
    t0 = time.perf_counter()
    texts = sorted({s for t in trajs for a in t["turk_annotations"]["anns"] for s in [a["task_desc"], *a["high_descs"]]})
    parsed = dict(zip(texts, planner.parse_sentences(model, tokenizer, texts, raw=raw)))
    parse_seconds = time.perf_counter() - t0
    rows, annotations, episodes_right = [], 0, 0
    counts = collections.Counter()
    for traj in trajs:
        gold = alfred.gold_subgoals(traj)
        for ann in traj["turk_annotations"]["anns"]:
            annotations += 1
            descs = ann["high_descs"]
            goal = parsed[ann["task_desc"]]
            per_sentence = planner.annotation_behaviours(goal if goal.words else None, [parsed[s] for s in descs],
                                                         graph, cfg, descs)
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
                    b = planner.main_behaviour(per_sentence[i])
                    r = score_behaviour(b, g, planner.NAVIGATION_ONLY)
                    if b.subgoal == "NoOp":
                        r["reason"] = b.note or "nothing doable"
                    r["sentence"] = descs[i]
                rows.append(r)
                right = right and r["type"] and (r["arg"] or r["gold"] not in planner.MANIPULATIONS)
            episodes_right += right
    return language_metrics(rows, annotations, episodes_right, counts, parse_seconds, time.perf_counter() - t0,
                            planner.MANIPULATIONS)


def slot_data_overlap(trajs: list[dict], slot_dir: Path) -> dict:
    """How many step sentences of `trajs` appear word for word among the sentences the language module
    trains and stops on (the slot data's train and dev splits in `slot_dir`, where `python train.py lang
    --slot-data` usually reads them): sentences it may have learnt by heart. Empty when the slot data is
    not there."""
    if not (Path(slot_dir) / "train" / "seq.in").exists():
        return {}
    trained = {sentence_words(" ".join(ex.words)) for split in ("train", "dev")
               if (Path(slot_dir) / split / "seq.in").exists() for ex in models.read_slot_split(Path(slot_dir), split)}
    sentences = [sentence_words(d) for t in trajs for a in t.get("turk_annotations", {}).get("anns", [])
                 for d in a.get("high_descs", [])]
    shared = [w for w in sentences if w in trained]
    return {"slot_data": str(slot_dir), "sentences": len(sentences), "in_slot_data": len(shared),
            "distinct_in_slot_data_8_words": len({w for w in shared if len(w) >= 8})}


def print_language_report(m: dict) -> None:
    print(f"{m['sentences']} sentences scored ({m['annotations']} annotations) in {m['seconds']:.1f} s "
          f"(parsing {m['parse_seconds']:.1f} s)")
    for key in ("subgoal_type_accuracy", "manipulation_argument_accuracy", "manipulation_argument_top2_accuracy",
                "goto_argument_accuracy", "episode_accuracy"):
        print(f"  {key:38s} {m[key]}%")
    print(f"  {'sub-goal':14s} {'count':>6s} {'type':>7s} {'arg':>7s} {'arg top2':>9s}")
    for kind, f in m["per_subgoal"].items():
        print(f"  {kind:14s} {f['count']:6d} {f['type_accuracy']:7.2f} {f['argument_accuracy']:7.2f} "
              f"{f['argument_top2_accuracy']:9.2f}")
    print("  most common confusions:")
    for k, n in m["confusions"].items():
        print(f"    {n:5d}  {k}")
    for k in ("annotations_with_more_sentences_than_subgoals", "annotations_with_fewer_sentences_than_subgoals"):
        if k in m:
            print(f"  {k.replace('_', ' ')}: {m[k]}")
    o = m.get("slot_data_overlap")
    if o:
        print(f"  {o['in_slot_data']} of {o['sentences']} step sentences appear word for word in the language "
              f"module's training sentences ({o['slot_data']} train + dev; {o['distinct_in_slot_data_8_words']} "
              f"distinct ones of 8+ words)")


def add_language_only_flags(p) -> None:
    g = p.add_argument_group("--language-only (instructions -> behaviours, no simulator)")
    g.add_argument("--language-only", action="store_true",
                   help="parse every annotation of --episodes, run the planner's rule tree and score each "
                        "sentence's behaviour against the aligned plan.high_pddl sub-goal")
    g.add_argument("--episodes", type=Path, metavar="PATH",
                   help="ALFRED trajectories (.jsonl[.gz] or json_2.1.0 directory), "
                        "e.g. DATA/alfred/valid_seen.jsonl.gz")
    g.add_argument("--lang-ckpt", type=Path, help="language checkpoint (default: CHECKPOINTS/lang.pt)")
    g.add_argument("--graph", type=Path,
                   help="knowledge graph and name table written by `python train.py graph` "
                        "(default: CHECKPOINTS/graph.json)")
    g.add_argument("--no-graph", action="store_true", help="hand-written names only, no mined tables")
    g.add_argument("--raw", action="store_true", help="parse the sentences as written (no normalisation)")


def language_only_main(p, args) -> dict:
    if args.episodes is None:
        p.error("--language-only needs --episodes PATH")
    try:
        m = run_language_only(args.episodes, args.lang_ckpt, None if args.no_graph else args.graph, args.rooms or "all",
                              args.raw, args.data_root / "movilan_slots")
    except SystemExit as e:
        print(e, file=sys.stderr)
        sys.exit(2)
    print_language_report(m)
    return m


def run_language_only(episodes: Path, lang_ckpt: Path, graph_path: Path | None, room_split: str, raw: bool,
                      slot_dir: Path) -> dict:
    if not Path(episodes).exists():
        raise SystemExit(f"eval.py: --episodes {episodes}: no such file or directory")
    if not Path(lang_ckpt).exists():
        raise SystemExit(f"eval.py: --lang-ckpt {lang_ckpt} does not exist; make it with `{LANG_COMMAND}`")
    graph = None
    if graph_path is not None:
        if not Path(graph_path).exists():
            raise SystemExit(f"eval.py: --graph {graph_path} does not exist; make it with `python train.py graph` "
                             "(or pass --no-graph)")
        graph = planner.load_graph(graph_path)
    trajs = alfred.read_trajectories(episodes)
    if room_split != "all":
        keep = set(config.rooms(room_split))
        trajs = [t for t in trajs if alfred.trajectory_room(t) in keep]
    model, tokenizer = models.load_joint_bert(lang_ckpt)
    print(f"language only: {len(trajs)} trajectories from {episodes} (rooms: {room_split}), "
          f"graph: {graph_path or 'none'}, {'raw' if raw else 'normalised'} sentences", flush=True)
    m = eval_language(trajs, model, tokenizer, graph, raw=raw)
    return {"episodes_file": str(episodes), "rooms": room_split, "graph": str(graph_path), "raw": raw,
            "lang_ckpt": str(lang_ckpt), "trajectories": len(trajs), **m,
            "slot_data_overlap": slot_data_overlap(trajs, slot_dir)}
#CLI


# ---------------------------------------------------------------------------------------
# The command line: one parser, a function per job, and main's dispatch.
# ---------------------------------------------------------------------------------------

def build_parser():
    """Every flag of every job (an unknown flag is an error)."""
    p = argparse.ArgumentParser(
        description="Evaluate MoViLan modules. With no mode: the default job on the embedded "
                    "benchmark. Modes: --expert PATH replays ALFRED expert "
                    "demonstrations in the built-in house; --slots DIR scores the language module "
                    "(intent accuracy, slot F1, per-label F1, exact match).")
    p.add_argument("--expert", type=Path, metavar="PATH",
                   help="ALFRED episodes (json_2.1.0 directory, or .jsonl / .jsonl.gz) whose expert "
                        "plans to replay, e.g. DATA/alfred/valid_seen.jsonl.gz")
    p.add_argument("--sample", type=natural_int, default=0, metavar="N",
                   help="with --expert or --episodes: a fixed sample of N trajectories (default: all)")
    p.add_argument("--seed", type=int, default=None,
                   help="the agent's generated benchmark: which one (default: the --split's seed, house/config.py "
                        "DEV_SEED / TEST_SEED); --sample and the other jobs: their random seed (default: 0)")
    p.add_argument("--size", type=positive_int, default=300, help="frame width and height (default: %(default)s)")
    p.add_argument("--n", type=positive_int, default=None,
                   help="the agent's generated benchmark: how many episodes, a multiple of 7 (default: 56, 8 per task "
                        "type); "
                        "--mapping: how many panoramas (default: 60); --perception: how many frames (default: 240)")
    p.add_argument("--slots", type=Path, metavar="DIR",
                   help="slot data in the MoViLan/JointBERT layout ({train,dev,test}/seq.in, "
                        "seq.out, label), e.g. DATA/movilan_slots")
    p.add_argument("--split", default=None, choices=["train", "dev", "test"],
                   help="the agent's generated benchmark: dev (8 train rooms held out: trace failures and choose "
                        "rules here) or test (ALFRED's 12 unseen rooms: report only); with --slots: which split "
                        "of the slot data to score (default: test)")
    p.add_argument("--ckpt", type=Path, default=ROOT / "checkpoints" / "lang.pt",
                   help="checkpoint written by `python train.py lang` (default: %(default)s)")
    p.add_argument("--mapping", action="store_true",
                   help="the paper's mapping table: projection alone vs projection + GCN on panoramas "
                        "at random reachable poses")
    p.add_argument("--rooms", default=None, choices=["all", "unseen", "seen", "train", "dev", "training"],
                   help="--mapping: ALFRED's unseen rooms, the training rooms at new poses with "
                        "re-placed objects (seen), or the held-out train rooms (dev) (default: unseen); "
                        "--language-only and the agent on --episodes: keep trajectories whose room is in "
                        "this split of house.config.rooms (default: all)")
    p.add_argument("--gcn", type=Path, default=ROOT / "checkpoints" / "gcn.pt",
                   help="--mapping: checkpoint written by `python train.py gcn` (default: %(default)s)")
    p.add_argument("--figures", type=Path, metavar="DIR",
                   help="--mapping: also draw the first panorama's views and maps here (mapping_ROOMS_0.png)")
    p.add_argument("--perception", action="store_true",
                   help="score the segmentation U-Net on frames of the unseen rooms, plain and jittered")
    p.add_argument("--seg-figure", type=Path, metavar="PNG",
                   help="with --perception: also draw RGB | predicted classes | ground truth | predicted "
                        "instances for 4 unseen frames (the README's docs/perception.png)")
    p.add_argument("--look", choices=["plain", "varied"], default="plain",
                   help="with --expert and --perception: the house's look, plain (one colour per type, boxes) "
                        "or varied (materials, textures, light and shapes) (default: %(default)s)")
    p.add_argument("--colour-lookup", action="store_true",
                   help="with --perception: instead of the U-Net, score a quantised-RGB -> type table built "
                        "from training-room frames (how far colour alone names the type)")
    p.add_argument("--exact-head", action="store_true",
                   help="with --perception: evaluate the U-Net's head on every pixel, not coarse to fine "
                        "(the agent's way; the two agree on 99.96%% of pixels)")
    p.add_argument("--seg-ckpt", type=Path, default=ROOT / "checkpoints" / "seg.pt",
                   help="with --perception: checkpoint written by `python train.py seg` (default: %(default)s)")
    p.add_argument("--grounding", action="store_true",
                   help="only the grounding half of --perception: LingUNet on unseen-room expressions "
                        "with 2+ same-type candidates in view (--n of them, default 300)")
    p.add_argument("--lingunet-ckpt", type=Path, default=ROOT / "checkpoints" / "lingunet.pt",
                   help="with --perception / --grounding: checkpoint written by `python train.py lingunet` "
                        "(default: %(default)s)")
    p.add_argument("--ground-figure", type=Path, metavar="PNG",
                   help="with --perception / --grounding: also draw frame | LingUNet heat map | chosen "
                        "instance for 4 unseen expressions (the README's docs/grounding.png)")
    p.add_argument("--image-bank", type=Path, metavar="DIR",
                   help="with --grounding: also score pixel comparison against DIR/<word>/*.png (e.g. the bank "
                        "`python train.py lingunet` writes to ~/.cache/movilan-pytorch/image_bank)")
    p.add_argument("--disambiguation", type=Path, nargs="?", const=DISAMBIGUATION_LIST, metavar="FILE",
                   help="score label comparison on a TSV of word, true type, candidate types "
                        "(default FILE: tests/alternative_names.tsv)")
    p.add_argument("--backend", choices=["inprocess", "fifo", "unity"], default="inprocess",
                   help="with --expert: where episodes run: the built-in house in-process (the fastest), the "
                        "built-in house through the real ai2thor Controller (fifo), or Unity AI2-THOR (unity)")
    p.add_argument("--out", type=Path, metavar="JSON", help="also write the figures here")
    p.add_argument("--resume", type=Path, metavar="JSON",
                   help="--expert and the default job: continue the run whose --out JSON this is (after "
                        "Ctrl-C it says \"partial\": true), replaying only the episodes it has not "
                        "finished; writes to --out, default this file")
    p.add_argument("--compare", nargs=2, type=Path, metavar=("A.json", "B.json"),
                   help="list the agent records (row, task id, annotation) whose outcome or step count differ "
                        "between two result files; exits 1 when any do")
    p.add_argument("--threads", type=positive_int, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--data-root", type=Path, metavar="DIR",
                   help="DATA: where ALFRED's trajectories (DATA/alfred) and the MoViLan slot data "
                        "(DATA/movilan_slots) lie, for the jobs that look there unasked (--language-only's "
                        f"overlap with the slot data) (default: $MOVILAN_DATA, else {DATA_ROOT})")
    p.add_argument("--checkpoints", type=Path, default=CHECKPOINTS, metavar="DIR",
                   help="the agent's checkpoints (lang.pt, graph.json, gcn.pt, seg.pt, lingunet.pt); a row that "
                        "needs one that is missing stops with the command that makes it (default: %(default)s)")
    add_debug_flag(p)
    add_language_only_flags(p)
    add_agent_flags(p)
    return p


def add_agent_flags(p):
    g = p.add_argument_group("the MoViLan agent (the default job, or --episodes PATH)")
    g.add_argument("--rows", help=f"comma-separated ablation rows of: {', '.join(ROWS)} "
                   f"(default: the first {len(DEFAULT_ROWS)})")
    g.add_argument("--parse", default="language", choices=["language", "expert"],
                   help="behaviours from the instruction (language module + rule tree), or from the "
                        "expert's high-level plan (an execution-only upper bound, not a paper row) "
                        "(default: %(default)s)")
    g.add_argument("--subgoals", action="store_true", help="also Table 2 (sub-goal evaluation)")
    g.add_argument("--max-steps", type=int, help="stop each episode after this many steps (default: ALFRED's "
                                                  "1000; smaller only for smoke tests)")
    g.add_argument("--workers", type=positive_int, default=min(2, os.cpu_count() or 1),
                   help="episodes in parallel processes (default: %(default)s, up to 2 cores)")
    g.add_argument("--shard", metavar="i/n", help="run only pairs i, i+n, i+2n, ... (one slice of an array job)")
    g.add_argument("--merge", nargs="+", type=Path, metavar="JSON", help="merge shard results into --out")
    g.add_argument("--scene", help="one instruction: the room, e.g. FloorPlan301")
    g.add_argument("--instruction", help="one instruction: the sentence the agent follows")
    g.add_argument("--gif", type=Path, help="one instruction: write the episode's frames here")


def read_args(p):
    """The flags, checked across jobs (in this order: the first problem found is the one reported), and
    the --resume JSON when there is one."""
    args = p.parse_args()
    args.data_root = data_root(args.data_root)
    if args.resume is not None:
        if args.slots is not None:
            p.error("--resume goes with --expert or the default job")
        args.out = args.out or args.resume
    if args.out:
        check_output_path(args.out)
    args.lang_ckpt = args.lang_ckpt or args.checkpoints / "lang.pt"
    args.graph = args.graph or args.checkpoints / "graph.json"
    agent_job = not (args.expert is not None or args.slots is not None or args.mapping or args.perception
                     or args.grounding or args.language_only or args.disambiguation is not None)
    if args.split == "train" and args.slots is None:
        raise UsageError("--split train: only with --slots (the agent's splits are dev and test)")
    if args.split is not None and args.episodes is not None:
        raise UsageError("--split picks a generated benchmark; with --episodes choose the rooms with --rooms")
    if args.split is not None and not (agent_job or args.slots is not None):
        raise UsageError("--split goes with the agent's generated benchmark or --slots")
    if args.perception or args.grounding:
        if args.rooms not in (None, "unseen", "dev", "training", "train"):
            raise UsageError(f"--rooms {args.rooms}: --perception and --grounding take unseen, dev, training or train")
    if not agent_job or args.episodes is not None or args.scene is not None or args.instruction is not None:
        args.seed = 0 if args.seed is None else args.seed
    resume = read_json(args.resume, "--resume") if args.resume is not None else None
    if args.threads:
        torch.set_num_threads(args.threads)
    if sum([args.expert is not None, args.slots is not None, args.mapping, args.perception, args.language_only,
            args.disambiguation is not None]) > 1:
        p.error("choose one mode: --expert, --slots, --mapping, --perception, --language-only or --disambiguation")
    return args, resume


def fail(message):
    """A job's bad input (a missing file or checkpoint): one line on stderr and exit code 2."""
    print(message, file=sys.stderr)
    raise SystemExit(2)


def compare_main(args) -> int:
    differ = compare_results(*(read_json(path, "--compare") for path in args.compare))
    for line in differ:
        print(line)
    print(f"{len(differ)} records differ between {args.compare[0]} and {args.compare[1]}")
    return 1 if differ else 0


def mapping_main(args) -> dict:
    try:
        metrics = eval_mapping(args.rooms or "unseen", args.n or 60, args.seed, args.gcn, args.figures, args.threads or 1)
    except (FileNotFoundError, ValueError) as e:
        fail(f"eval.py --mapping: {e}")
    print_mapping_report(metrics)
    return metrics


def disambiguation_main(args) -> dict:
    if not args.disambiguation.is_file():
        fail(f"eval.py --disambiguation: {args.disambiguation} is not a file")
    metrics = eval_disambiguation(args.disambiguation)
    print_disambiguation_report(metrics)
    return metrics


def expert_main(args, resume) -> dict:
    metrics = eval_expert(args.expert, args.sample, args.seed, args.size, resume=resume, backend=args.backend,
                          look=args.look)
    print_expert_report(metrics)
    return metrics


def perception_main(args) -> dict:
    """--perception: the segmentation U-Net, then LingUNet's grounding (or, with --colour-lookup, the
    colour table instead of both)."""
    if args.colour_lookup:
        metrics = eval_colour_lookup(args.rooms or "unseen", 240 if args.n is None else args.n, args.seed, args.look)
        print_colour_lookup_report(metrics)
        return metrics
    metrics = eval_perception(args.seg_ckpt, 240 if args.n is None else args.n, args.seed,
                              split=args.rooms or "unseen", exact_head=args.exact_head, look=args.look)
    print_perception_report(metrics)
    if args.seg_figure:
        perception_figure(args.seg_ckpt, args.seg_figure, args.seed)
    metrics.update(eval_grounding(args.lingunet_ckpt, 300 if args.n is None else args.n, args.seed,
                                  args.rooms or "unseen", size=None if args.size == 300 else args.size))
    print_grounding_report(metrics)
    if args.ground_figure:
        grounding_figure(args.lingunet_ckpt, args.ground_figure, args.seed)
    return metrics


def grounding_main(args) -> dict:
    """--grounding: LingUNet's grounding, and with --image-bank pixel comparison."""
    metrics = eval_grounding(args.lingunet_ckpt, 300 if args.n is None else args.n, args.seed,
                             args.rooms or "unseen", size=None if args.size == 300 else args.size)
    print_grounding_report(metrics)
    if args.image_bank is not None:
        if not args.image_bank.is_dir():
            fail(f"eval.py --image-bank: {args.image_bank} is not a folder")
        metrics.update(eval_pixel_comparison(args.image_bank, 100 if args.n is None else args.n, args.seed,
                                             size=None if args.size == 300 else args.size))
        print_pixel_comparison_report(metrics)
    if args.ground_figure:
        grounding_figure(args.lingunet_ckpt, args.ground_figure, args.seed)
    return metrics


def slots_main(args) -> dict:
    try:
        metrics = eval_slots(args.slots, args.ckpt, args.split or "test")
    except (FileNotFoundError, ValueError) as e:   # checkpoint, pip package or data: one line
        fail(f"eval.py --slots: {e}")
    print_slot_report(metrics)
    return metrics


def one_instruction_main(p, args) -> int:
    if not (args.instruction and args.scene):
        p.error("one instruction needs both --scene and --instruction")
    try:
        return one_instruction(args.scene, args.instruction, args.seed, args.gif, args.lang_ckpt,
                               False if args.no_graph else args.graph, args.max_steps or 300, args.checkpoints)
    except (FileNotFoundError, ValueError) as e:
        fail(f"eval.py: {e}")


def agent_main(p, args) -> dict:
    """The agent's jobs: the default benchmark, --episodes, --merge, one instruction."""
    if args.merge:
        if not args.out:
            p.error("--merge needs --out all.json")
        return merge_results(args.merge)
    rows = [r.strip() for r in args.rows.split(",")] if args.rows else list(DEFAULT_ROWS)
    for r in rows:
        if r not in ROWS:
            p.error(f"--rows: unknown row '{r}' (choose from: {', '.join(ROWS)})")
    if args.episodes is not None:
        episodes, skipped = alfred.load_episodes(args.episodes)
        for line in skipped:
            print(line, file=sys.stderr)
        if args.rooms and args.rooms != "all":
            keep = set(config.rooms(args.rooms))
            episodes = [e for e in episodes if e.scene["scene_num"] in keep]
        data = str(args.episodes) + (f" (rooms {args.rooms})" if args.rooms else "")
        about = {"split": args.rooms or "all", "episodes_file": str(args.episodes), "seed": args.seed or 0,
                 "data_description": f"ALFRED trajectories of {args.episodes.name}, human instructions, "
                                     f"built-in house, rooms {args.rooms or 'all'}"}
    else:
        split, seed = args.split or "test", args.seed
        seed = config.AGENT_SPLITS[split][1] if seed is None else seed
        n = args.n or 56
        if n % 7:
            raise UsageError(f"--n {n}: a multiple of 7 (one episode per task type), e.g. 7 or 14")
        episodes = default_episodes(n // 7, split, seed)
        data = f"generated benchmark (split {split}, seed {seed}, first annotation of each trajectory)"
        about = {"split": split, "seed": seed,
                 "data_description": f"generated instructions, built-in house, split {split}, seed {seed}"}
    about.update(sample=args.sample, paper_description=PAPER_DESCRIPTION)
    spec = {"parse": args.parse, "lang_ckpt": args.lang_ckpt, "graph": False if args.no_graph else args.graph,
            "max_steps": args.max_steps, "checkpoints": args.checkpoints}
    missing = missing_checkpoints(rows, spec)
    if missing:
        raise UsageError(missing[0])
    sample_seed = (args.seed or 0) if args.episodes is not None else 0
    result = eval_agent(episodes, data, rows, spec, args.workers, args.shard, args.sample, sample_seed,
                        subgoals=args.subgoals, figures=args.figures, first_annotation=args.episodes is None)
    result.update(about)
    return result


def main() -> int:
    p = build_parser()
    args, resume = read_args(p)
    if args.compare:
        return compare_main(args)
    if args.mapping:
        metrics = mapping_main(args)
    elif args.language_only:
        metrics = language_only_main(p, args)
    elif args.disambiguation is not None:
        metrics = disambiguation_main(args)
    elif args.expert is not None:
        metrics = expert_main(args, resume)
    elif args.perception:
        metrics = perception_main(args)
    elif args.grounding:
        metrics = grounding_main(args)
    elif args.slots is not None:
        metrics = slots_main(args)
    elif args.instruction is not None or args.scene is not None:
        return one_instruction_main(p, args)
    else:
        try:
            metrics = agent_main(p, args)
        except (FileNotFoundError, ValueError) as e:
            fail(f"eval.py: {e}")
        print_agent_report(metrics)
    replay = "evaluated" in metrics   # --expert counts what it read
    if args.out and (not replay or metrics["evaluated"] or metrics["partial"]):
        write_json(args.out, metrics)
        print(f"wrote {args.out}" + (" (partial: continue with --resume)" if metrics.get("partial") else ""))
    return expert_exit_code(metrics) if replay else 0


if __name__ == "__main__":
    sys.exit(cli_errors(main)())
