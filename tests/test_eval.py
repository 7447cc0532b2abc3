"""Entry points through a subprocess with tiny budgets, and a real ALFRED trajectory replayed."""
import json
import subprocess
import sys
from pathlib import Path

import pytest
from house import alfred, config, episode, tasks

ROOT = Path(__file__).resolve().parents[1]
ALFRED_DATA = config.data_root() / "alfred"


def run(*args, timeout=300):
    return subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout)


PROTOCOL_KEYS = ("split", "seed", "sample", "data_description", "paper_description")


@pytest.mark.slow
@pytest.mark.parametrize("split, seed", [(None, 2026), ("dev", 0)])
def test_the_agent_job_says_what_it_measured(tmp_path, split, seed):
    out = tmp_path / "default.json"
    p = run("eval.py", *(["--split", split] if split else []), "--n", "7", "--rows", "MoViLan", "--max-steps", "30",
            "--out", str(out))
    assert p.returncode == 0, p.stderr
    m = json.loads(out.read_text())
    assert m["episodes"] == 7 and 0.0 <= m["success_rate"] <= 1.0
    assert {k: m[k] for k in ("split", "seed", "sample")} == {"split": split or "test", "seed": seed, "sample": 0}
    assert m["data_description"] == f"generated instructions, built-in house, split {split or 'test'}, seed {seed}"
    assert m["paper_description"] == "ALFRED tests_unseen, human instructions, Unity AI2-THOR"
    assert "Table 1" in p.stdout and m["data_description"] in p.stdout and m["paper_description"] in p.stdout
    rooms = set(config.rooms("dev" if split == "dev" else "unseen"))
    assert {r["scene"] for r in m["records"]} <= {f"FloorPlan{n}" for n in rooms}


@pytest.mark.slow
@pytest.mark.parametrize("args, needle", [
    (["--n", "10"], "--n 10: a multiple of 7"),
    (["--split", "train"], "--split train"),
    (["--split", "dev", "--episodes", "x.jsonl"], "--split"),
])
def test_bad_protocol_flags_exit_2_in_one_line(args, needle):
    p = run("eval.py", *args, timeout=60)
    assert p.returncode == 2 and needle in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr


def test_the_splits_are_fixed_and_apart():
    assert (config.DEV_SEED, config.TEST_SEED) == (0, 2026)
    assert config.AGENT_SPLITS == {"dev": ("dev", 0), "test": ("unseen", 2026)}
    assert not set(config.rooms("dev")) & set(config.rooms("unseen"))


@pytest.mark.slow
def test_compare_lists_the_records_that_differ(tmp_path):
    record = {"row": "MoViLan", "task_id": "t1", "annotation": 0, "success": True, "agent_steps": 40}
    a = {"records": [record, {**record, "task_id": "t2"}]}
    b = {"records": [{**record, "agent_steps": 41}, {**record, "task_id": "t2"}]}
    (tmp_path / "a.json").write_text(json.dumps(a))
    (tmp_path / "b.json").write_text(json.dumps(b))
    same = run("eval.py", "--compare", str(tmp_path / "a.json"), str(tmp_path / "a.json"), timeout=60)
    assert same.returncode == 0 and "0 records differ" in same.stdout
    differ = run("eval.py", "--compare", str(tmp_path / "a.json"), str(tmp_path / "b.json"), timeout=60)
    assert differ.returncode == 1 and "t1#0" in differ.stdout and "t2" not in differ.stdout
    assert "MoViLan 2/2" in differ.stdout   # each result's successes


def test_an_unknown_rule_group_is_one_line_naming_it():
    bad = run("eval.py", "--rules-off", "search,paths", "--n", "7", timeout=120)
    assert bad.returncode == 2 and "unknown rule group 'paths'" in bad.stderr
    assert "Traceback" not in bad.stderr


@pytest.mark.slow
@pytest.mark.skipif(not (ALFRED_DATA / "valid_seen.jsonl.gz").exists(), reason="DATA/alfred absent (house/config.py)")
def test_real_valid_seen_trajectory_replays_to_success():
    episodes, _ = alfred.load_episodes(ALFRED_DATA / "valid_seen.jsonl.gz", quiet=True)
    ep = episodes[0]
    env = episode.EpisodeEnv(ep)
    for a in ep.plan["low_actions"]:
        env.step(dict(a["api_action"]))
        assert not env.failed, env.failed
    satisfied, total = env.goal_conditions()
    assert satisfied == total > 0
    assert env.steps == ep.expert_length


@pytest.mark.slow
@pytest.mark.skipif(not (ALFRED_DATA / "valid_seen.jsonl.gz").exists(), reason="DATA/alfred absent (house/config.py)")
def test_expert_mode_writes_stable_keys(tmp_path):
    out = tmp_path / "expert.json"
    p = run("eval.py", "--expert", str(ALFRED_DATA / "valid_seen.jsonl.gz"), "--sample", "2", "--out", str(out))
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


@pytest.mark.slow
@pytest.mark.skipif(not (config.data_root() / "movilan_slots" / "test" / "seq.in").exists(), reason="slot data absent")
def test_slots_without_split_scores_the_test_split(tmp_path):
    out = tmp_path / "slots.json"
    p = run("eval.py", "--slots", str(config.data_root() / "movilan_slots"), "--out", str(out))
    assert p.returncode == 0, p.stderr
    assert json.loads(out.read_text())["split"] == "test"
