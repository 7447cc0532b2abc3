"""Evaluation jobs.

    python eval.py [--split test|dev] [--n 56] [--rows ROWS] [--workers N] [--subgoals] [--out results.json]
        the default job, with no data beyond the pip packages: the MoViLan agent on a generated benchmark,
        Table 1 (SR, GC, PLW-SR, PLW-GC with 95% intervals) for the rows MoViLan and MoViLan + PerfectMap
        (--rows adds MoViLan + GTSeg, MoViLan (projection only), MoViLan + GTSeg + PerfectMap); --subgoals
        adds Table 2. --split test (the default): 56 episodes in ALFRED's 12 unseen rooms at TEST_SEED,
        run to report; --split dev: 56 episodes in the 8 dev rooms at DEV_SEED, where failures are traced
        and rules chosen (house/config.py).
        --report DIR writes a web page of the run: every episode, its cause and video (house/report.py).
    python eval.py --episodes DATA/alfred/valid_seen.jsonl.gz [--sample N] [--rooms dev] ...
        the agent on ALFRED trajectories, every (trajectory, annotation) pair; --shard i/n runs one
        slice, --merge A.json B.json --out all.json recomputes every figure from the slices' records.
        With --out, finished episodes are written as they come; Ctrl-C / SIGTERM leave "partial": true and
        the same command with --resume OUT runs only the rest.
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
The models and the agent run here; house/scoring.py, house/pictures.py and house/reports.py score, draw and
print what they give, house/replay.py replays the expert and house/benchmark.py makes the episodes.
"""
import argparse
import dataclasses
import os
import signal
import sys
import time
from contextlib import closing
from pathlib import Path

import numpy as np
import torch

import mapping
import models
import movilan
import planner
import skills
from house import alfred, config, scene as sc, sim, subgoals
from house import episode as ep
from house.materials import DEFAULT_LOOK, LOOKS
from house.episode import BoundaryError, Step, check_observation, observe
from house.benchmark import (alfred_benchmark, episode_pairs, expert_behaviours, generated_benchmark, shard_of,
                             taskless_episode)
from house.cli import (OneLineParser, UsageError, add_debug_flag, check_inputs_exist, check_not_an_input,
                       check_output_path, cli_errors, int_in, look_mismatch, natural_int, open_checkpoint, positive_int,
                       read_json, shard_spec, write_json)
from house.config import DATA_ROOT, data_root
from house.pictures import (Film, draw_episode, draw_grounding_figure, draw_segmentation_figure, figure_point,
                            mapping_figures, save_gif)
from house.report import EpisodeRecorder, begin_report, check_report_folder, each_of, write_report
from house.replay import eval_expert, expert_exit_code, mask_centre, print_expert_report
from house.reports import (PAPER_DESCRIPTION, print_agent_report, progress_line, print_colour_lookup_report,
                           print_disambiguation_report, print_grounding_report, print_language_report,
                           print_mapping_report, print_perception_report, print_pixel_comparison_report,
                           print_slot_report)
from house.runs import (PeriodicWrite, WorkerDied, check_resume, file_sha256, job_order, job_tasks, run_exit_code,
                        run_tasks)
from house.samples import JitterConfig, map_samples
from house.scoring import (agent_results, annotation_scores, compare_results, disambiguation_scores,
                           eval_colour_lookup, grounding_scores, language_metrics, mapping_table, merge_results,
                           pixel_comparison_scores, read_agent_result, segmentation_scores, slot_data_overlap,
                           successes)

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


def load_agent(row, parse="language", lang_ckpt=None, graph=None, checkpoints=None, rules_off=(), rules_on=(),
               image_bank=None):
    """The agent of one ablation row, every module from its checkpoint (row_checkpoints), with the rule
    groups `rules_off` / `rules_on` (skills.RULE_GROUPS) switched. Returns (agent, observe-flags).
    `graph`: a path, None for the default, False for no graph."""
    spec = {"parse": parse, "lang_ckpt": lang_ckpt, "graph": graph, "checkpoints": checkpoints}
    missing = missing_checkpoints([row], spec)
    if missing:
        raise FileNotFoundError(missing[0])
    need, flags = row_checkpoints(row, parse, lang_ckpt, graph, checkpoints), row_flags(row)
    def load(name, loader):   # a file that is not a checkpoint of its kind: one line naming it (exit 2)
        return open_checkpoint(need[name], loader, TRAIN_COMMANDS[name]) if name in need else None
    language, knowledge = load("lang.pt", models.load_joint_bert), load("graph.json", planner.load_graph)
    gcn, segmenter = load("gcn.pt", models.load_gcn), load("seg.pt", mapping.load_segmenter)
    grounding = load("lingunet.pt", lambda path: movilan.load_grounding(path, segmenter=need.get("seg.pt")))
    cfg = movilan.AgentConfig(rules_off=frozenset(rules_off), rules_on=frozenset(rules_on))
    agent = movilan.MoViLan(cfg, language=language, gcn=gcn, segmenter=segmenter, graph=knowledge,
                            grounding=grounding, image_bank=image_bank)
    return agent, flags


def spec_agent(row, spec):
    """load_agent with the evaluation's `spec` (parse, checkpoints, rule switches)."""
    keys = ("lang_ckpt", "graph", "checkpoints", "rules_off", "rules_on", "image_bank")
    return load_agent(row, spec["parse"], **{k: spec[k] for k in keys if spec.get(k) is not None})


def take(env, action):
    """Send the agent's action through the episode wrapper (interactions by ALFRED's mask protocol)."""
    if isinstance(action, str):
        env.step({"action": action})
    else:
        env.interact(action[0], action[1])


def run_episode(agent, flags, episode, annotation, parse="language", trace=None, max_steps=None, look=DEFAULT_LOOK):
    """One (trajectory, annotation) pair, ALFRED's eval_task.py loop: act until Stop, 1000 steps or 10
    failed actions; the agent sees only agent_view (and, for its ablation rows, the true map or the
    ground-truth instances), in the house's `look`. `trace(Step)` is called after every action, Stop included."""
    env = ep.EpisodeEnv(episode, look=look)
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
        take(env, action)   # Stop too: the episode wrapper counts it as ALFRED does
        seen, view = view, observe(env, flags, failed_before)
        if trace is not None:
            trace(Step(env.steps, seen, action, view, memory, env))
        if action == "Stop":
            break
    record = env.record()
    record["failed_behaviours"] = [reason for _, reason in memory.failed_behaviours]
    record["first_failure"] = ep.failure_cause(*env.failed[0]) if env.failed else ""
    return record, memory, env


def run_subgoal(agent, flags, episode, annotation, index, parse="language", look=DEFAULT_LOOK):
    """ALFRED's sub-goal evaluation of sub-goal `index`: the expert's actions before it are replayed (the
    agent takes their frames and actions as its own history), then the agent acts on that sub-goal's
    sentence alone until the condition holds (house.subgoals), Stop, 1000 steps or 10 failed actions."""
    env = ep.EpisodeEnv(episode, look=look)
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
    pixel = mask_centre(event, object_id)
    if pixel is None:
        return ""
    if "instances" in view:
        instances, types = view["instances"], view["instance_types"]
    else:
        instances, types = agent.segmenter(view["rgb"], view["depth"])
    return types.get(int(np.asarray(instances)[pixel]), "")


def pair_subgoals(agent, flags, episode, a, parse="language", look=DEFAULT_LOOK):
    """Table 2's records of one pair: every evaluable sub-goal; an exception in one is counted as its failure."""
    annotation = episode.annotations[a] if episode.annotations else {}
    records = []
    for index in subgoals.evaluable(episode):
        try:
            record = run_subgoal(agent, flags, episode, annotation, index, parse, look)
        except BoundaryError:
            raise
        except Exception as err:   # kept in the record and counted as a failure
            record = {"task_id": episode.task_id, "subgoal": subgoals.discrete(episode, index)[0], "index": index,
                      "success": False, "agent_steps": 0, "error": f"{type(err).__name__}: {err}"}
        record["annotation"] = a
        records.append(record)
    return records


def episode_record(agent, flags, row, episode, a, spec, figures=None, report=None):
    """Table 1's record of one pair with one row's agent (with `figures`, its trajectory picture; with
    `report`, its video and page part, house/report.py). An
    exception inside the episode is kept in the record and counted as a failure: one broken episode never
    stops the evaluation."""
    annotation = episode.annotations[a] if episode.annotations else {}
    t1 = time.perf_counter()
    try:
        path, film = [], EpisodeRecorder(report, row, episode, a, annotation) if report else None
        figure = (lambda step: path.append(figure_point(step.env))) if figures else None
        record, memory, env = run_episode(agent, flags, episode, annotation, spec["parse"], look=spec.get("look", "plain"),
            max_steps=spec.get("max_steps"), trace=each_of(figure, film))
        if figures:
            draw_episode(Path(figures), f"{row}_{episode.task_id}_{a}", env, memory, path, record)
        if film:
            film.save(record, memory)
    except BoundaryError:
        raise
    except Exception as err:
        try:
            total = ep.goal_total(episode)
        except Exception:
            total = 1
        record = ep.episode_record(episode, 0, total, 0)
        record.update(failed_behaviours=[], first_failure=f"exception: {type(err).__name__}: {err}")
        print(f"  {episode.task_id}: {type(err).__name__}: {err}", file=sys.stderr, flush=True)
    record.update(annotation=a, row=row, seconds=round(time.perf_counter() - t1, 2))
    return record


_JOB = {}
"""What every process of the agent job reads: the pairs, the spec and the figures folder (set by eval_agent
before the workers are forked, so they inherit it instead of receiving it through a pipe)."""
_AGENTS = {}
"""row -> (agent, flags) of this process, each loaded once."""


def job_task(task):
    """One task of the agent job, in whichever process runs it: ('episode' | 'subgoals', row, pair index)
    -> its records."""
    kind, row, i = task
    if row not in _AGENTS:
        _AGENTS[row] = spec_agent(row, _JOB["spec"])
    agent, flags = _AGENTS[row]
    episode, a = _JOB["pairs"][i]
    if kind == "subgoals":
        return pair_subgoals(agent, flags, episode, a, _JOB["spec"]["parse"], _JOB["spec"].get("look", "plain"))
    return [episode_record(agent, flags, row, episode, a, _JOB["spec"], _JOB["figures"], _JOB["report"])]


def job_checkpoints(rows, spec):
    """{name: path} of every checkpoint the rows run on."""
    return {name: path for row in rows for name, path in row_checkpoints(
        row, spec["parse"], spec.get("lang_ckpt"), spec.get("graph"), spec.get("checkpoints")).items()}


def job_settings(pairs, rows, spec, about, subgoals):
    """What a result records of the job that made it, and what --resume checks before it continues one:
    the data, split, seed, sample, shard, rows, parse, step limit, look, rule switches and every checkpoint's
    sha256."""
    keys = ("data", "split", "seed", "sample", "shard", "rules_off", "rules_on")
    return {**{k: about.get(k) for k in keys}, "rows": list(rows), "parse": spec["parse"], "pairs": len(pairs),
            "max_steps": spec.get("max_steps"), "with_subgoals": bool(subgoals), "look": spec.get("look", "plain"),
            "checkpoints": {name: file_sha256(path) for name, path in sorted(job_checkpoints(rows, spec).items())}}


def eval_agent(episodes, rows, spec, about, workers=1, shard=None, sample=0, seed=0, subgoals=False, figures=None,
               first_annotation=False, resume=None, out=None, report=None):
    """Table 1 (and with `subgoals` Table 2) of the agent on the episodes' (trajectory, annotation) pairs
    (with `first_annotation`, the first annotation of each trajectory only). Finished records are rewritten
    to `out` every few seconds; Ctrl-C / SIGTERM or a dead worker stop every worker and return the finished
    records with "partial": true; `resume`, such a result, is continued where it stopped."""
    if sample:
        episodes = alfred.fixed_sample(episodes, sample, seed)
    pairs = [(e, 0) for e in episodes] if first_annotation else episode_pairs(episodes)
    pairs = shard_of(pairs, shard) if shard else pairs
    settings = job_settings(pairs, rows, spec, {**about, "shard": shard}, subgoals)
    check_resume(resume, settings)
    todo, total, records, subs = job_tasks(pairs, rows, subgoals, resume)
    print(f"{about['data']}: {len(pairs)} (trajectory, annotation) pairs, rows: {', '.join(rows)}, {workers} "
          f"worker(s), behaviours from the {spec['parse']}" + (f", {total - len(todo)} tasks already done"
          if resume else "") + "".join(f", rules {k[6:]}: {', '.join(sorted(spec[k]))}"
                                       for k in ("rules_off", "rules_on") if spec.get(k)), flush=True)
    t0, before = time.perf_counter(), (resume or {}).get("seconds", 0.0)

    def result(stopped=None, error=None):
        rs, ss, done = job_order(records, subs, pairs, rows)
        m = agent_results(rs, rows, about["data"], before + time.perf_counter() - t0, ss, planner.SUBGOALS)
        return {**about, **m, **settings, "partial": done < total, "done": done,
                "total": total, "interrupted": stopped, "error": error}

    _JOB.update(pairs=pairs, spec=spec, figures=figures, report=report)
    saver, stopped, error = PeriodicWrite(out, result), None, None
    try:
        with closing(run_tasks(todo, job_task, workers)) as finished:
            for n, (task, got) in enumerate(finished):
                (subs if task[0] == "subgoals" else records).extend(got)
                print(progress_line(task, *pairs[task[2]], got, n, len(todo), time.perf_counter() - t0), flush=True)
                saver()
    except KeyboardInterrupt as err:   # Ctrl-C, or SIGTERM through house.cli.cli_errors
        stopped = signal.Signals(getattr(err, "signum", signal.SIGINT)).name
    except WorkerDied as err:
        error = str(err)
    return result(stopped, error)


def one_instruction(scene_name, instruction, seed=0, gif=None, lang_ckpt=None, graph=None, max_steps=300,
                    checkpoints=None):
    """Run the agent on one instruction in one room from a random start: prints the parse, the
    behaviours and every action with its result; with `gif`, writes the episode's frames."""
    episode = taskless_episode(config.room_number(sc.normalize_scene(scene_name)), seed)
    agent, flags = load_agent("MoViLan", "language", lang_ckpt, graph, checkpoints)
    model, tokenizer = agent.language
    for parse in planner.parse_sentences(model, tokenizer, [instruction]):
        print(f"parse: intent {parse.intent}; " + " ".join(f"{w}/{s}" for w, s in zip(parse.words, parse.slots)))
    film, shown = Film(), [0]

    def show(step):
        if step.index <= 1:   # the first action
            print("".join(f"behaviour: {b.subgoal} {b.branch} {b.objects} {b.note}\n" for b in step.memory.behaviours),
                  end="")
        print("".join(f"  [{at}] {message}\n" for at, _, message in step.memory.log[shown[0]:]), end="")
        shown[0] = len(step.memory.log)
        if gif:
            film.add(step)
        name = step.action if isinstance(step.action, str) else \
            f"{step.action[0]} (mask of {int(step.action[1].sum())} pixels)"
        outcome = "" if name == "Stop" else "ok" if step.success else f"failed: {step.result['errorMessage']}"
        print(f"{step.index:4d} {name:40s} {outcome}")

    run_episode(agent, flags, episode, {"high_descs": [instruction]}, trace=show, max_steps=max_steps)
    if gif:
        save_gif(film.frames, gif)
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


# eval.py --disambiguation FILE: label comparison on alternative names of house objects (FILE's
# format: house/scoring.py read_disambiguation_rows).

DISAMBIGUATION_LIST = ROOT / "tests" / "alternative_names.tsv"


def eval_disambiguation(path: Path) -> dict:
    """Answer each row by label comparison (movilan.disambiguate): `accuracy` is the share of rows whose
    most similar candidate is the true type (the paper's rule); with the agent's "not in view" threshold,
    also the share answered right and, on each row with its true type taken out, the share answered
    "not in view"."""
    return {"disambiguation": disambiguation_scores(path, movilan.disambiguate, movilan.LABEL_THRESHOLD)}


# eval.py --mapping: the paper's mapping table (projection alone vs projection + GCN)

MAP_ROOM_SPLITS = {"unseen": "unseen", "seen": "training", "dev": "dev"}


def eval_mapping(split="unseen", n=60, seed=0, ckpt=None, figures=None, threads=1, look=DEFAULT_LOOK) -> dict:
    """Projection alone vs projection + GCN on n panoramas of the chosen rooms (unseen: ALFRED's 12;
    seen: the training rooms at new poses with re-placed objects; dev: the 8 held-out train rooms)."""
    torch.set_num_threads(threads)
    ckpt = Path(ckpt or ROOT / "checkpoints" / "gcn.pt")
    gcn = open_checkpoint(ckpt, models.load_gcn, TRAIN_COMMANDS["gcn.pt"])
    cfg = mapping.MappingConfig(size=gcn.cfg.size)
    print(look_mismatch(ckpt, look) or f"{ckpt}: trained on the {look} look")
    print(f"mapping: {n} panoramas in the {split} rooms (seed {seed}), GCN {ckpt}", flush=True)
    t0 = time.perf_counter()
    samples = list(map_samples(MAP_ROOM_SPLITS[split], n, seed, cfg.size, mapping.TARGET_SIZE_GROUPS,
                               lambda views, target: mapping.project_panorama(views, target, cfg),
                               placements=split == "seen", progress=max(n // 4, 1), keep_views=1 if figures else 0,
                               look=look))
    p = np.stack([s["p"] for s in samples])
    observed = p[..., :3].sum(-1) > 0   # a cell with evidence: floor, target or obstacle hits
    proj = mapping.projection_labels(p)
    with torch.no_grad():
        logp = torch.cat([gcn(torch.from_numpy(mapping.gcn_features(p[i:i + 32]))) for i in range(0, len(p), 32)])
    refined = logp.argmax(-1).reshape(p.shape[:3]).numpy()
    out = {**mapping_table(samples, proj, refined, observed, {"rooms": split, "seed": seed, "checkpoint": str(ckpt)}),
           "seconds": round(time.perf_counter() - t0, 1)}
    if figures:
        out["figures"] = mapping_figures(Path(figures), samples[:1], proj[:1], refined[:1], split, seed)
    return out


# Perception: the segmentation figures on frames of house/samples.py (house/scoring.py
# segmentation_scores); train.py seg draws its frames from the same sampler, in rooms('training').

COLOUR_SHORTCUTS = {"upsample": "colour_upsample", "refine": "colour_refine", "split": "colour_split"}
"""--colour-off's names for the segmentation U-Net's colour shortcuts (models.SegmentationUNetConfig)."""


def colour_names(text: str) -> tuple:
    """'upsample,split' -> ('upsample', 'split'), each a key of COLOUR_SHORTCUTS."""
    names = tuple(n for n in text.split(",") if n)
    unknown = [n for n in names if n not in COLOUR_SHORTCUTS]
    if unknown:
        raise argparse.ArgumentTypeError(f"{unknown[0]!r} is none of {', '.join(COLOUR_SHORTCUTS)}")
    return names


def eval_perception(ckpt: Path, n: int = 240, seed: int = 0, split: str = "unseen",
                    jitter: JitterConfig | None = None, exact_head: bool = False,
                    look: str = DEFAULT_LOOK, colour_off: tuple = ()) -> dict:
    """The segmentation figures on n frames of rooms(split), plain and jittered (`jitter`: default
    JitterConfig()); `exact_head`: the U-Net's head on every pixel instead of coarse to fine
    (SegmentationUNet.classify); `colour_off`: the U-Net's colour shortcuts to switch off (COLOUR_SHORTCUTS)."""
    model = open_checkpoint(ckpt, models.load_segmentation_unet, TRAIN_COMMANDS["seg.pt"])
    model.cfg = dataclasses.replace(model.cfg, **{COLOUR_SHORTCUTS[name]: False for name in colour_off})
    classes = model.cfg.classes
    print(look_mismatch(ckpt, look) or f"{ckpt}: trained on the {look} look")

    def segment(rgb, depth):   # the agent's way: the U-Net's classes, then instances split by depth
        return mapping.segment(model, rgb, depth, exact_head, with_classes=True)

    t0 = time.perf_counter()
    print(f"perception: {n} frames from rooms('{split}') (seed {seed}), {ckpt}", flush=True)
    with torch.no_grad():
        scores = segmentation_scores(segment, classes, split, n, seed, jitter or JitterConfig(), look,
                                     {"checkpoint": str(ckpt), "exact_head": exact_head, "colour_off": list(colour_off)})
    return {"segmentation": {**scores, "seconds": round(time.perf_counter() - t0, 1)}}


def perception_figure(ckpt: Path, out: Path, seed: int = 0, n: int = 4) -> None:
    """RGB | predicted classes | ground truth | predicted instances for n frames of the unseen
    rooms (one row each), written to `out` (PNG). Class colours: a fixed palette per class id."""
    model = models.load_segmentation_unet(ckpt)
    draw_segmentation_figure(lambda rgb, depth: mapping.segment(model, rgb, depth, with_classes=True),
                             model.cfg.classes, out, seed, n)


# Grounding: LingUNet's choice among 2+ instances of the target's type in view, on
# expressions generated in unseen-room frames (house/grounding_data.py), with the ground-truth
# instance masks (the figure measures the grounding, not the segmentation under it). A LingUNet
# that reads the segmentation's classes gets the U-Net's (checkpoints/seg.pt), as the agent would.

def eval_grounding(ckpt: Path, n: int = 300, seed: int = 0, split: str = "unseen", size: int | None = None,
                   look: str = DEFAULT_LOOK) -> dict:
    """Share of n expressions with 2+ same-type candidates in view whose chosen instance
    (movilan.ground: the largest LingUNet probability mass) is the one the expression refers to,
    and the chance level (mean of 1 / candidates)."""
    model = open_checkpoint(ckpt, movilan.load_grounding, TRAIN_COMMANDS["lingunet.pt"])
    print(look_mismatch(ckpt, look) or f"{ckpt}: trained on the {look} look")

    def encode(rgb, depth):   # once per frame: the backbone's features and, when LingUNet reads them, the U-Net's classes
        x = torch.from_numpy(rgb).permute(2, 0, 1)[None]
        classes = (model.segmenter.classify(x, depth=torch.from_numpy(depth)[None])[0]
                   if model.segmenter is not None else None)
        return models.backbone_features(model.backbone, x, model.lingunet.cfg.encoder_size), classes

    def choose(ex, encoded):
        return movilan.ground(model, ex.rgb, list(zip(ex.words, ex.slots)), ex.instances, ex.instance_types,
                              [ex.instance_types[ex.target]], features=encoded[0], classes=encoded[1])

    with torch.no_grad():
        return {"grounding": grounding_scores(encode, choose, n, seed, split, size, {"checkpoint": str(ckpt), "look": look})}


def eval_pixel_comparison(bank: Path, n: int = 100, seed: int = 0, split: str = "unseen", size: int | None = None,
                          max_types: int = 5) -> dict:
    """Pixel comparison on frames of rooms(split): per frame, the target's type names the word (its
    bank folder), one instance of each of up to max_types visible types are the candidates; right when
    movilan.disambiguate_by_pixels picks the instance of the word's type (no threshold)."""
    backbone = models.load_efficientnet_lite0(models.EfficientNetLite0()).eval()

    def choose(ex, candidates):
        word = models.normalize_word(models.class_name_words(ex.instance_types[ex.target]))
        try:
            return movilan.disambiguate_by_pixels(backbone, word, ex.rgb, ex.instances, candidates, bank,
                                                  threshold=-1.0)
        except ValueError as e:
            fail(f"eval.py --image-bank: {e}")

    return {"pixel_comparison": pixel_comparison_scores(choose, n, seed, split, size, max_types, bank)}


def grounding_figure(ckpt: Path, out: Path, seed: int = 0, n: int = 4) -> None:
    """n unseen-room expressions with 2+ same-type candidates, one row each: the frame under its
    expression (slot tags: T target_obj, R refinement_obj, RR refinement_rel, TA / RA attributes),
    LingUNet's heat map over it, and the chosen instance (green: the one meant; red: another; the
    other candidates outlined in grey). Written to `out` (PNG)."""
    model = movilan.load_grounding(ckpt)
    draw_grounding_figure(
        lambda ex, words: movilan.grounding_map(model, ex.rgb, words, depth=ex.depth).numpy(),
        lambda ex, words: movilan.ground(model, ex.rgb, words, ex.instances, ex.instance_types,
                                         [ex.instance_types[ex.target]], depth=ex.depth), out, seed, n)


# eval.py --language-only: instructions -> behaviours scored against ALFRED's plan.high_pddl,
# with no simulator (sentence i against the sub-goal whose high_idx is i, NoOp left out)

def eval_language(trajs: list[dict], model, tokenizer, graph, raw: bool = False, cfg=None) -> dict:
    """Every annotation of every trajectory through the parser and the rule tree, scored per sentence."""
    cfg = cfg or planner.PlannerConfig()
    t0 = time.perf_counter()
    texts = sorted({s for t in trajs for a in t["turk_annotations"]["anns"] for s in [a["task_desc"], *a["high_descs"]]})
    parsed = dict(zip(texts, planner.parse_sentences(model, tokenizer, texts, raw=raw)))
    parse_seconds = time.perf_counter() - t0

    def sentence_behaviours(ann):   # the rule tree over the annotation; per sentence, what stands for it
        goal, descs = parsed[ann["task_desc"]], ann["high_descs"]
        per_sentence = planner.annotation_behaviours(goal if goal.words else None, [parsed[s] for s in descs],
                                                     graph, cfg, descs)
        return [planner.main_behaviour(b) for b in per_sentence]

    rows, annotations, right, counts = annotation_scores(trajs, sentence_behaviours, planner.NAVIGATION_ONLY,
                                                         planner.MANIPULATIONS)
    return language_metrics(rows, annotations, right, counts, parse_seconds, time.perf_counter() - t0,
                            planner.MANIPULATIONS)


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
    m = run_language_only(args.episodes, args.lang_ckpt, None if args.no_graph else args.graph, args.rooms or "all",
                          args.raw, args.data_root / "movilan_slots")
    print_language_report(m)
    return m


def run_language_only(episodes: Path, lang_ckpt: Path, graph_path: Path | None, room_split: str, raw: bool,
                      slot_dir: Path) -> dict:
    graph = planner.load_graph(graph_path) if graph_path is not None else None   # checked by read_args
    trajs = alfred.read_trajectories(episodes)   # all of it, or one line naming what could not be read
    if room_split != "all":
        keep = set(config.rooms(room_split))
        trajs = [t for t in trajs if alfred.trajectory_room(t) in keep]
    model, tokenizer = open_checkpoint(lang_ckpt, models.load_joint_bert, LANG_COMMAND)
    print(f"language only: {len(trajs)} trajectories from {episodes} (rooms: {room_split}), "
          f"graph: {graph_path or 'none'}, {'raw' if raw else 'normalised'} sentences", flush=True)
    m = eval_language(trajs, model, tokenizer, graph, raw=raw)
    return {"episodes_file": str(episodes), "rooms": room_split, "graph": str(graph_path), "raw": raw,
            "lang_ckpt": str(lang_ckpt), "trajectories": len(trajs), **m,
            "slot_data_overlap": slot_data_overlap(trajs, slot_dir, models.read_slot_split)}


# ---------------------------------------------------------------------------------------
# The command line: one parser, a function per job, and main's dispatch.
# ---------------------------------------------------------------------------------------

def build_parser():
    """Every flag of every job (an unknown flag is an error)."""
    p = OneLineParser(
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
    p.add_argument("--size", type=int_in(1, sim.MAX_PIXELS), default=300, help="frame width and height (default: 300)")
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
    p.add_argument("--look", choices=LOOKS, default=DEFAULT_LOOK,
                   help="with --expert, --perception and the agent's jobs: the house's look, plain (one colour per type, boxes) "
                        "or varied (materials, textures, light and shapes) (default: %(default)s)")
    p.add_argument("--colour-lookup", action="store_true",
                   help="with --perception: instead of the U-Net, score a quantised-RGB -> type table built "
                        "from training-room frames (how far colour alone names the type)")
    p.add_argument("--exact-head", action="store_true",
                   help="with --perception: evaluate the U-Net's head on every pixel, not coarse to fine "
                        "(the agent's way; the two agree on 99.96%% of pixels)")
    p.add_argument("--colour-off", type=colour_names, default=(), metavar="NAMES",
                   help="with --perception: switch off these colour shortcuts of the U-Net, comma-separated: "
                        "upsample (colour-guided upsampling), refine (coarse to fine's colour test), split "
                        "(instances cut at colour edges)")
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
                   help="pixel comparison's pictures DIR/<word>/*.png (`python train.py lingunet` writes them to "
                        "~/.cache/movilan-pytorch/image_bank): scored with --grounding, used by --rules-on disambiguation")
    p.add_argument("--rules-off", default="", metavar="G[,G]", help="switch the agent's rule groups off (their worth: "
                   "docs/agent_rules.md): " + ", ".join(g for g in skills.RULE_GROUPS if g != "disambiguation"))
    p.add_argument("--rules-on", default="", metavar="G", help="disambiguation: the paper's call at run time (off by default)")
    p.add_argument("--disambiguation", type=Path, nargs="?", const=DISAMBIGUATION_LIST, metavar="FILE",
                   help="score label comparison on a TSV of word, true type, candidate types "
                        "(default FILE: tests/alternative_names.tsv)")
    p.add_argument("--backend", choices=["inprocess", "fifo", "unity"], default="inprocess",
                   help="with --expert: where episodes run: the built-in house in-process (the fastest), the "
                        "built-in house through the real ai2thor Controller (fifo), or Unity AI2-THOR (unity)")
    p.add_argument("--out", type=Path, metavar="JSON", help="also write the figures here")
    p.add_argument("--resume", type=Path, metavar="JSON",
                   help="--expert and the agent's jobs (the default, --episodes): continue the run whose --out JSON "
                        "this is (after Ctrl-C it says \"partial\": true), running only what it has not finished; "
                        "the same arguments and checkpoints are required; writes to --out, default this file")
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
    g.add_argument("--max-steps", type=positive_int, help="stop each episode after this many steps (default: ALFRED's "
                                                  "1000; smaller only for smoke tests)")
    g.add_argument("--workers", type=positive_int, default=min(2, os.cpu_count() or 1),
                   help="episodes in parallel processes (default: %(default)s, up to 2 cores)")
    g.add_argument("--shard", type=shard_spec, metavar="i/n",
                   help="run only pairs i, i+n, i+2n, ... (one slice of an array job)")
    g.add_argument("--merge", nargs="+", type=Path, metavar="JSON", help="merge shard results into --out")
    g.add_argument("--scene", help="one instruction: the room, e.g. FloorPlan301")
    g.add_argument("--instruction", help="one instruction: the sentence the agent follows")
    g.add_argument("--gif", type=Path, help="one instruction: write the four-panel video here (a .gif)")
    g.add_argument("--report", type=Path, metavar="DIR", help="write a web page of the run here: every episode "
                   "with its cause, failures and a sample of successes with a four-panel video (house/report.py)")


def job_flags(args):
    """The job flags given, in main's order of dispatch; none: the agent's benchmark run."""
    flags = ("--compare", "--mapping", "--language-only", "--disambiguation", "--expert", "--perception", "--grounding",
             "--slots", "--instruction", "--scene", "--merge")
    return [f for f in flags if getattr(args, f[2:].replace("-", "_")) not in (None, False)]   # a value, or on


def read_args(p):
    """The flags, checked across jobs before any work (in this order: the first problem found is the one
    reported), and the --resume JSON when there is one."""
    args = p.parse_args()
    args.data_root = data_root(args.data_root)
    jobs = job_flags(args)
    modules = {"--expert", "--slots", "--mapping", "--perception", "--language-only", "--disambiguation"}
    if len(modules & set(jobs)) > 1:
        p.error("choose one mode: --expert, --slots, --mapping, --perception, --language-only or --disambiguation")
    agent_job = not (modules | {"--grounding"}) & set(jobs)
    if args.resume is not None:
        for flag in [f for f in jobs if f != "--expert"][:1]:   # would overwrite the file with other figures
            raise UsageError(f"--resume: {flag} cannot resume (only --expert and the agent's benchmark runs do)")
        args.out = args.out or args.resume
    if args.split == "train" and args.slots is None:
        raise UsageError("--split train: only with --slots (the agent's splits are dev and test)")
    if args.split is not None and args.episodes is not None:
        raise UsageError("--split picks a generated benchmark; with --episodes choose the rooms with --rooms")
    if args.split is not None and not (agent_job or args.slots is not None):
        raise UsageError("--split goes with the agent's generated benchmark or --slots")
    if (args.perception or args.grounding) and args.rooms not in (None, "unseen", "dev", "training", "train"):
        raise UsageError(f"--rooms {args.rooms}: --perception and --grounding take unseen, dev, training or train")
    for flag, path, folder, suffix in (("--out", args.out, False, None), ("--gif", args.gif, False, ".gif"),
                                       ("--seg-figure", args.seg_figure, False, ".png"),
                                       ("--ground-figure", args.ground_figure, False, ".png"),
                                       ("--figures", args.figures, True, None)):
        if path is not None:
            check_output_path(path, flag, folder, suffix)
    args.lang_ckpt = args.lang_ckpt or args.checkpoints / "lang.pt"
    args.graph = args.graph or args.checkpoints / "graph.json"
    check_not_an_input(args.out, args, ("--expert", "--episodes", "--graph", "--disambiguation", "--lang-ckpt",
                                        "--ckpt", "--gcn", "--seg-ckpt", "--lingunet-ckpt", "--merge", "--compare"))
    check_inputs_exist(args, ("--expert", "--episodes", "--slots", "--disambiguation"))
    if args.report is not None:
        check_report_folder(args.report, agent_job and not {"--compare", "--instruction", "--scene"} & set(jobs))
    uses_graph = set(jobs) & {"--language-only", "--instruction", "--scene"} or not jobs and args.parse == "language"
    if uses_graph and not args.no_graph:
        check_graph(args.graph)
    if args.image_bank is not None and not args.image_bank.is_dir():
        raise UsageError(f"--image-bank {args.image_bank}: not a folder")
    if not agent_job or args.episodes is not None or args.scene is not None or args.instruction is not None:
        args.seed = 0 if args.seed is None else args.seed
    resume = read_json(args.resume, "--resume") if args.resume is not None else None
    if args.threads:
        torch.set_num_threads(args.threads)
    return args, resume


def check_graph(path):
    """--graph: a knowledge graph of `python train.py graph`, checked before any work (planner.load_graph
    reads any JSON, and on `{}` the agent would run on its hand-written names alone, saying nothing)."""
    if not Path(path).is_file():
        raise UsageError(f"--graph {path}: no such file; make it with `python train.py graph` (or pass --no-graph)")
    read_json(path, "--graph", "a knowledge graph of `python train.py graph`", ("types", "names", "nodes", "lies_on"))


def rule_groups(p, text):
    """The rule groups named in a --rules-off / --rules-on value (comma-separated), checked."""
    names = frozenset(g.strip() for g in text.split(",") if g.strip())
    for name in sorted(names - set(skills.RULE_GROUPS))[:1]:
        p.error(f"unknown rule group '{name}' (choose from: {', '.join(skills.RULE_GROUPS)})")
    return names


def fail(message):
    """A job's bad input (a missing file or checkpoint): one line on stderr and exit code 2."""
    print(message, file=sys.stderr)
    raise SystemExit(2)


def compare_main(args) -> int:
    results = [read_agent_result(path, "--compare") for path in args.compare]
    differ = compare_results(*results)
    for line in differ:
        print(line)
    for path, result in zip(args.compare, results):
        print(f"{path}: {successes(result)}")
    print(f"{len(differ)} records differ between {args.compare[0]} and {args.compare[1]}")
    return 1 if differ else 0


def mapping_main(args) -> dict:
    metrics = eval_mapping(args.rooms or "unseen", args.n or 60, args.seed, args.gcn, args.figures, args.threads or 1,
                           args.look)
    print_mapping_report(metrics)
    return metrics


def disambiguation_main(args) -> dict:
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
    n, split = 240 if args.n is None else args.n, args.rooms or "unseen"
    metrics = {**eval_colour_lookup(split, n, args.seed, args.look),
               **eval_perception(args.seg_ckpt, n, args.seed, split=split, exact_head=args.exact_head, look=args.look,
                                 colour_off=args.colour_off)}
    print_perception_report(metrics)
    if args.seg_figure:
        perception_figure(args.seg_ckpt, args.seg_figure, args.seed)
    return {**metrics, **grounding_main(args, image_bank=False)}


def grounding_main(args, image_bank=True) -> dict:
    """--grounding: LingUNet's grounding, and with --image-bank pixel comparison (not after --perception)."""
    metrics = eval_grounding(args.lingunet_ckpt, 300 if args.n is None else args.n, args.seed,
                             args.rooms or "unseen", size=None if args.size == 300 else args.size, look=args.look)
    print_grounding_report(metrics)
    if image_bank and args.image_bank is not None:
        metrics.update(eval_pixel_comparison(args.image_bank, 100 if args.n is None else args.n, args.seed,
                                             size=None if args.size == 300 else args.size))
        print_pixel_comparison_report(metrics)
    if args.ground_figure:
        grounding_figure(args.lingunet_ckpt, args.ground_figure, args.seed)
    return metrics


def slots_main(args) -> dict:
    metrics = eval_slots(args.slots, args.ckpt, args.split or "test")   # bad input: one line (cli_errors)
    print_slot_report(metrics)
    return metrics


def one_instruction_main(p, args) -> int:
    if not (args.instruction and args.scene):
        p.error("one instruction needs both --scene and --instruction")
    return one_instruction(args.scene, args.instruction, args.seed, args.gif, args.lang_ckpt,
                           False if args.no_graph else args.graph, args.max_steps or 300, args.checkpoints)


def agent_main(p, args, resume=None) -> dict:
    """The agent's jobs: the default benchmark, --episodes, --merge, one instruction."""
    if args.merge:
        if not args.out:
            p.error("--merge needs --out all.json")
        return merge_results(args.merge, planner.SUBGOALS)
    rows = [r.strip() for r in args.rows.split(",")] if args.rows else list(DEFAULT_ROWS)
    for r in [r for r in rows if r not in ROWS][:1]:
        p.error(f"--rows: unknown row '{r}' (choose from: {', '.join(ROWS)})")
    if args.episodes is not None:
        episodes, data, about = alfred_benchmark(args.episodes, args.rooms, args.seed)
    else:
        episodes, data, about = generated_benchmark(args.n or 56, args.split or "test", args.seed, args.look)
    spec = {"parse": args.parse, "lang_ckpt": args.lang_ckpt, "graph": False if args.no_graph else args.graph,
            "max_steps": args.max_steps, "checkpoints": args.checkpoints, "rules_off": rule_groups(p, args.rules_off),
            "rules_on": rule_groups(p, args.rules_on), "image_bank": args.image_bank, "look": args.look}
    about.update(data=data, sample=args.sample, paper_description=PAPER_DESCRIPTION,
                 rules_off=sorted(spec["rules_off"]), rules_on=sorted(spec["rules_on"]))
    missing = missing_checkpoints(rows, spec)
    if missing:
        raise UsageError(missing[0])
    notes = [look_mismatch(path, args.look) for name, path in sorted(job_checkpoints(rows, spec).items())
             if name in ("seg.pt", "gcn.pt", "lingunet.pt")]   # the networks that read pixels
    print("".join(f"{line}\n" for line in notes if line), end="")
    sample_seed = (args.seed or 0) if args.episodes is not None else 0
    return eval_agent(episodes, rows, spec, about, args.workers, args.shard, args.sample, sample_seed, args.subgoals,
                      args.figures, first_annotation=args.episodes is None, resume=resume, out=args.out,
                      report=args.report and begin_report(args.report, resumed=resume is not None))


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
            metrics = agent_main(p, args, resume)
        except (FileNotFoundError, ValueError) as e:
            fail(f"eval.py: {e}")
        print_agent_report(metrics)
        if args.report is not None:
            metrics["report"] = write_report(args.report, metrics, args.merge)
    replay = "evaluated" in metrics   # --expert counts what it read
    if args.out and (not replay or metrics["evaluated"] or metrics["partial"]):
        write_json(args.out, metrics)
        print(f"wrote {args.out}" + (" (partial: continue with --resume)" if metrics.get("partial") else ""))
    return expert_exit_code(metrics) if replay else run_exit_code(metrics, args.out)


if __name__ == "__main__":
    sys.exit(cli_errors(main)())
