"""One code path for the built-in house and Unity AI2-THOR: ALFRED episodes restored with
THOR's own actions through the real ai2thor Controller give what the in-process house gives."""
import copy
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from house import alfred, config, episode, tasks
from house.controller import SimExited, open_backend

ROOT = Path(__file__).resolve().parents[1]
VALID_SEEN = config.data_root() / "alfred" / "valid_seen.jsonl.gz"
SIZE = 120
STATE_KEYS = ("objectId", "objectType", "position", "isOpen", "openness", "isToggled", "isDirty", "isPickedUp",
              "isSliced", "isFilledWithLiquid", "temperature", "parentReceptacles", "receptacleObjectIds", "visible")


@pytest.fixture(scope="module")
def episodes():
    """Three episodes: from ALFRED's valid_seen when DATA holds it (one of them a cleaning
    task, restored with SetStateOfAllObjects), else generated ones."""
    if VALID_SEEN.exists():
        eps, _ = alfred.load_episodes(VALID_SEEN, quiet=True)
        eps = alfred.fixed_sample(eps, 40, 0)
        dirty = [e for e in eps if e.scene.get("dirty_and_empty")][:1]
        return dirty + [e for e in eps if e not in dirty][:3 - len(dirty)]
    records = tasks.generate(3, "train", 0, tasks.GeneratorConfig(size=SIZE))
    return [alfred.episode_from_record(r, f"generated:{i}") for i, r in enumerate(records)]


@pytest.fixture(scope="module")
def fifo():
    controller, hints = open_backend("fifo", SIZE, SIZE)
    assert hints
    yield controller
    controller.stop()


def state(event):
    meta = event.metadata
    return ([{k: o.get(k) for k in STATE_KEYS} for o in meta["objects"]],
            [o["objectId"] for o in meta["inventoryObjects"]], meta["agent"])


def test_fifo_restore_and_replay_equal_in_process(episodes, fifo):
    assert len(episodes) == 3
    for ep in episodes:
        here = episode.EpisodeEnv(ep, SIZE, SIZE)
        there = episode.EpisodeEnv(ep, SIZE, SIZE, controller=fifo)
        assert state(here.event) == state(there.event), ep.source
        for a in ep.plan["low_actions"][:10]:
            here.step(dict(a["api_action"]))
            there.step(dict(a["api_action"]))
            assert state(here.event) == state(there.event), (ep.source, a["api_action"])
        assert here.failed == there.failed and here.state == there.state and here.held == there.held
        assert here.record() == there.record()


def test_restore_uses_thors_actions(episodes):
    ep = next(e for e in episodes if e.scene.get("dirty_and_empty")) if any(
        e.scene.get("dirty_and_empty") for e in episodes) else episodes[0]
    names = [a["action"] for a in alfred.restore_actions(ep)]
    assert names[0] == "SetObjectToggles" and names[-1] == "SetObjectPoses"
    assert ("SetStateOfAllObjects" in names) == bool(ep.scene.get("dirty_and_empty"))
    plain = alfred.restore_actions(ep, hints=False)[-1]
    assert set(plain) == {"action", "objectPoses", "placeStationary"}  # what Unity THOR is sent


def test_restore_with_an_unknown_type_is_reported_and_skipped(episodes, fifo):
    bad = copy.deepcopy(episodes[0])
    bad.scene["object_poses"] = bad.scene["object_poses"] + [
        {"objectName": "Unicorn_1a2b3c", "position": {"x": 0, "y": 1, "z": 0}, "rotation": {"x": 0, "y": 0, "z": 0}}]
    for backend in ("inprocess", "fifo"):
        records, _, skipped = episode.replay_expert([bad], SIZE, SIZE, log=None, backend=backend)
        assert records == [] and len(skipped) == 1
        assert "SetObjectPoses" in skipped[0] and "Unicorn" in skipped[0]


def test_dead_sim_child_is_reported(episodes):
    controller, _ = open_backend("fifo", 32, 32)
    try:
        env = episode.EpisodeEnv(episodes[0], 32, 32, controller=controller)
        os.kill(controller.server.unity_proc.pid, signal.SIGKILL)
        t = time.monotonic()
        with pytest.raises(SimExited, match="SIGKILL"):
            env.step({"action": "RotateLeft"})
        assert time.monotonic() - t < 5.0
    finally:
        controller.stop()


@pytest.mark.slow
def test_unity_backend_without_unity_fails_in_one_line(tmp_path):
    records = tasks.generate(1, "train", 0, tasks.GeneratorConfig(size=32))
    path = tmp_path / "one.jsonl"
    path.write_text(__import__("json").dumps(records[0]) + "\n")
    env = dict(os.environ, HOME=str(tmp_path), DISPLAY="")
    out = subprocess.run([sys.executable, "eval.py", "--expert", str(path), "--backend", "unity"], cwd=ROOT,
                         env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode != 0
    lines = [line for line in out.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "Unity AI2-THOR" in lines[0] and "pip install ai2thor==5.0.0" in lines[0]


@pytest.mark.slow
def test_unknown_backend_is_refused():
    out = subprocess.run([sys.executable, "eval.py", "--expert", "x.jsonl", "--backend", "gpu"], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "invalid choice: 'gpu'" in out.stderr
    with pytest.raises(ValueError, match="unknown backend"):
        open_backend("gpu", 32, 32)
