"""eval.py --expert: ALFRED's expert demonstrations (plan.low_actions) replayed in the built-in house
through the episode wrapper the agent uses. Every record read is counted, finished episodes survive
Ctrl-C / SIGTERM ("partial": true) and --resume continues from them. Behind a Controller, an episode
whose simulator dies fails and the simulator is restarted; one that cannot restart ends the replay as
partial. Also where, in the frame, the object an expert action acts on is drawn (for the sub-goal
evaluation's replayed prefix)."""
import collections
import signal
import sys
import time
from pathlib import Path

import numpy as np

from house import alfred, episode
from house.materials import DEFAULT_LOOK
from house.cli import UsageError
from house.runs import check_resume, records_of


def _episode_key(record_or_episode) -> str:
    """Which episode a record is: its source ('file:line' or 'generated:split:seed:i')."""
    r = record_or_episode
    return r["source"] if isinstance(r, dict) else r.source


def eval_expert(path: Path, sample: int = 0, seed: int = 0, size: int = 300, episodes=None,
                resume: dict | None = None, backend: str = "inprocess", look: str = DEFAULT_LOOK) -> dict:
    """Replay the expert plans of the episodes at `path` (ALFRED layout or .jsonl[.gz]), or of
    already loaded `episodes`, skipping those `resume` (a previous run's JSON) has finished.
    Ctrl-C / SIGTERM end the replay early: the figures of the finished episodes come back with
    "partial": true and "interrupted" naming the signal. Behind a Controller ('fifo', 'unity') the JSON
    also counts "simulator_restarts" and says in "simulator_lost" why a simulator could not restart
    (then "partial": true too)."""
    if episodes is None:
        got = alfred.read_episodes(path)
        episodes, read, skipped, errors = got.items, got.read, got.skipped, got.errors
        data = str(Path(path).resolve())
    else:
        read, skipped, errors, data = len(episodes), [], [], str(path)
    n_valid = len(episodes)
    if sample:
        episodes = alfred.fixed_sample(episodes, sample, seed)
    settings = {"data": data, "sample": sample, "seed": seed, "size": size}
    if look != "plain":   # the house's look (--look); plain runs keep their JSON as it was
        settings["look"] = look
    check_resume(resume, settings)
    records = records_of(resume, "records", _episode_key)
    done = {_episode_key(r) for r in records}
    todo = [e for e in episodes if _episode_key(e) not in done]
    if not episodes:
        raise UsageError(f"{path}: 0 episodes to evaluate (read {read} records, skipped {len(skipped)}"
                         + "".join(f"; {n} {reason}" for reason, n in alfred.skip_reasons(skipped).items()) + ")")
    print(f"replaying {len(todo)} expert demonstrations from {path} at {size}x{size}"
          + (f" ({len(records)} already done)" if records else ""), flush=True)
    t0 = time.perf_counter()
    interrupted, lost, restarts = _replay_all(todo, records, skipped, size, backend, look)
    seconds = time.perf_counter() - t0
    failures = collections.Counter(r["failure"] for r in records if r.get("failure"))
    backend_notes = {"simulator_restarts": restarts, "simulator_lost": lost} if backend != "inprocess" else {}
    return {**settings, "partial": interrupted is not None or lost is not None,
            "interrupted": signal.Signals(interrupted).name if interrupted else None, **backend_notes,
            "read": read, "skipped": len(skipped), "skip_reasons": alfred.skip_reasons(skipped), "sampled_out": n_valid - len(episodes),
            "evaluated": len(records), "input_errors": errors, **episode.summarize(records),
            "failures": dict(failures.most_common()), "skipped_records": skipped,
            "seconds": round(seconds, 1), "episodes_per_minute": round(60 * (len(records) - len(done)) / max(seconds, 1e-9), 1),
            "records": records}


def _simulator_death(backend: str):
    """The exception that says the simulator child died (or stopped answering) under an episode: after
    it a restarted simulator goes on with the next episode. In-process there is none: ()."""
    if backend == "inprocess":
        return ()
    from house.controller import SimExited   # imports ai2thor, which only these backends need
    return SimExited


def _open_simulator(backend: str, size: int, look: str):
    """(controller, hints) for `backend` (house.controller.open_backend); in-process (None, True)."""
    if backend == "inprocess":
        return None, True
    from house.controller import open_backend
    return open_backend(backend, size, size, look=look)


def _simulator_failed_record(ep, err) -> dict:
    """The record of an episode whose simulator died under it: a failed episode, counted like any other."""
    record = episode.episode_record(ep, 0, episode.goal_total(ep), 0)
    return {**record, "source": ep.source, "failure": err.cause}


def _replay_all(todo, records, skipped, size, backend, look):
    """Replay `todo` onto `records` / `skipped` with one simulator, restarting it when it dies (that
    episode fails). Returns (the signal that interrupted the replay or None, why the simulator could not
    restart or None, how many times it was restarted)."""
    died = _simulator_death(backend)
    try:
        controller, hints = _open_simulator(backend, size, look)
    except died as err:   # the simulator cannot start at all: one line, exit 1
        raise SystemExit(f"eval.py: --backend {backend}: {err}") from None
    interrupted, lost, restarts = None, None, 0
    try:
        for n, ep in enumerate(todo):
            dead = False
            try:
                record = episode.replay_one(ep, size, size, controller, hints, look=look)
            except (ValueError, KeyError) as err:   # the house cannot restore it
                skipped.append(f"{ep.source}: {err}; skipped")
                print(skipped[-1], file=sys.stderr)
                continue
            except died as err:
                record, dead = _simulator_failed_record(ep, err), True
                print(f"{ep.source}: {err}; the episode counts as failed, restarting the simulator",
                      file=sys.stderr, flush=True)
            records.append(record)
            if dead:
                controller.stop()
                controller = None
                try:
                    controller, hints = _open_simulator(backend, size, look)
                except (died, OSError) as err:   # it died again while starting, or cannot be launched
                    lost = f"the simulator could not restart: {err}"
                    print(f"eval.py: {lost}; writing the finished episodes as partial", file=sys.stderr)
                    break
                restarts += 1
            if (n + 1) % 25 == 0:
                print(f"  {n + 1}/{len(todo)} episodes, {sum(r['success'] for r in records)} succeeded "
                      f"in all", file=sys.stderr, flush=True)
    except KeyboardInterrupt as err:   # Ctrl-C, or SIGTERM through house.cli.cli_errors
        interrupted = getattr(err, "signum", signal.SIGINT)
    finally:
        if controller is not None:
            controller.stop()
    return interrupted, lost, restarts


def print_expert_report(m: dict) -> None:
    note = f", PARTIAL: interrupted by {m['interrupted']}" if m["interrupted"] else \
        f", PARTIAL: {m['simulator_lost']}" if m.get("simulator_lost") else ""
    sampled = f", {m['sampled_out']} left out by --sample" if m["sampled_out"] else ""
    print(f"{m['data']}: read {m['read']} records, skipped {m['skipped']}{sampled}, evaluated "
          f"{m['evaluated']} episodes{note}; {m['seconds']} s ({m['episodes_per_minute']} episodes/min)")
    for reason, n in m["skip_reasons"].items():
        print(f"  skipped {n:4d}  {reason}")
    for line in m["input_errors"]:
        print(f"  INPUT INCOMPLETE: {line}")
    if m.get("simulator_restarts"):
        print(f"  the simulator died under {m['simulator_restarts']} episodes (each counted as failed) and was restarted")
    print(f"success rate          {100 * m['success_rate']:6.2f}%  ({m['successes']}/{m['episodes']})")
    print(f"goal-condition rate   {100 * m['goal_condition_rate']:6.2f}%  ({m['gc_satisfied']}/{m['gc_total']})")
    print(f"{'task type':36s} {'episodes':>8s} {'SR':>7s} {'GC':>7s}")
    for kind, r in m["per_type"].items():
        print(f"{kind:36s} {r['episodes']:8d} {100 * r['success_rate']:7.2f} {100 * r['goal_condition_rate']:7.2f}")
    if m["failures"]:
        print("failure causes (first failed action of each failed episode):")
        for cause, n in m["failures"].items():
            print(f"  {n:4d}  {cause}")


def expert_exit_code(m: dict) -> int:
    """0 for a complete run; 128 + the signal when interrupted; 1 when the simulator could not restart,
    part of the input was unreadable or no episode was evaluated (the figures cover less than the input)."""
    if m["interrupted"]:
        return 128 + signal.Signals[m["interrupted"]]
    if m.get("simulator_lost"):   # reported above; --resume goes on from the partial file
        return 1
    if m["input_errors"] or not m["evaluated"]:
        print(f"eval.py: the figures cover only part of the input ({m['evaluated']} episodes evaluated); "
              "see INPUT INCOMPLETE above", file=sys.stderr)
        return 1
    return 0


def mask_centre(event, object_id):
    """(row, column) of the pixel of the object's drawn mask nearest the mask's centre, or None when the
    object is not in the frame."""
    colour = next((c for c, name in event.color_to_object_id.items() if name == object_id), None)
    if colour is None:
        return None
    rows, cols = np.nonzero((event.instance_segmentation_frame == np.asarray(colour)).all(-1))
    if not len(rows):
        return None
    k = int(np.argmin((rows - rows.mean()) ** 2 + (cols - cols.mean()) ** 2))
    return rows[k], cols[k]
