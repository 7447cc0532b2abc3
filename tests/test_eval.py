"""Entry points through a subprocess with tiny budgets, and a real ALFRED trajectory replayed."""
import json
import subprocess
import sys
from pathlib import Path

import pytest
from house import alfred, episode, tasks

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data" / "alfred"


def run(*args, timeout=300):
    return subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def test_default_job_runs_with_no_data(tmp_path):
    out = tmp_path / "default.json"
    parse = [] if (ROOT / "checkpoints" / "lang.pt").exists() else ["--parse", "expert"]
    p = run("eval.py", "--n", "7", "--rows", "MoViLan", "--max-steps", "30", *parse, "--out", str(out))
    assert p.returncode == 0, p.stderr
    m = json.loads(out.read_text())
    assert m["episodes"] == 7 and 0.0 <= m["success_rate"] <= 1.0
    assert "Table 1" in p.stdout


@pytest.mark.skipif(not (SHARED / "valid_seen.jsonl.gz").exists(), reason="../shared/data/alfred absent")
def test_real_valid_seen_trajectory_replays_to_success():
    episodes, _ = alfred.load_episodes(SHARED / "valid_seen.jsonl.gz", quiet=True)
    ep = episodes[0]
    env = episode.EpisodeEnv(ep)
    for a in ep.plan["low_actions"]:
        env.step(dict(a["api_action"]))
        assert not env.failed, env.failed
    satisfied, total = env.goal_conditions()
    assert satisfied == total > 0
    assert env.steps == ep.expert_length


@pytest.mark.skipif(not (SHARED / "valid_seen.jsonl.gz").exists(), reason="../shared/data/alfred absent")
def test_expert_mode_writes_stable_keys(tmp_path):
    out = tmp_path / "expert.json"
    p = run("eval.py", "--expert", str(SHARED / "valid_seen.jsonl.gz"), "--sample", "2", "--out", str(out))
    assert p.returncode == 0, p.stderr
    m = json.loads(out.read_text())
    for key in ("success_rate", "goal_condition_rate", "per_type", "failures"):
        assert key in m
    assert m["episodes"] == 2


def test_broken_records_are_skipped_and_counted(tmp_path):
    good = json.loads(json.dumps(alfred_record()))
    path = tmp_path / "mixed.jsonl"
    path.write_text(json.dumps(good) + "\n{not json\n" + json.dumps({**good, "task_type": "juggle"}) + "\n")
    episodes, skipped = alfred.load_episodes(path, quiet=True)
    assert len(episodes) == 1 and len(skipped) == 2
    assert any("task_type" in s for s in skipped) and any("json" in s.lower() for s in skipped)


def alfred_record():
    return tasks.generate(1, "unseen", 0)[0]
