"""eval.py --report: the site's links and media stay inside its folder, the four-panel frames, the
folder checks and the swap over an earlier report, shards merged, the --gif video, and (slow) the pages
in a real headless Chromium: the URL fragment filters, the videos load, no request leaves the folder."""
import json
import os
import shutil
import subprocess
import sys
import tempfile
from html.parser import HTMLParser
from pathlib import Path
from types import SimpleNamespace
from urllib.parse import unquote, urlsplit

import numpy as np
import pytest
import torch
from PIL import Image

import eval as E
from house import pictures, report
from house.cli import UsageError, write_json
from house.episode import Step
from house.scoring import merge_results

ROOT = Path(__file__).resolve().parents[1]
ABOUT = {"sample": 0, "rules_off": [], "rules_on": [], "paper_description": "paper"}


def run_report(folder, episodes, max_steps=4, shard=None, row="MoViLan"):
    """The agent's job on `episodes` (one row, in this process) with a report written to `folder`."""
    _, data, about = E.generated_benchmark(7, "dev", None)
    spec = {"parse": "language", "max_steps": max_steps}
    metrics = E.eval_agent(episodes, [row], spec, {**about, **ABOUT, "data": data}, workers=1,
                           first_annotation=True, shard=shard, report=report.begin_report(folder))
    metrics["report"] = report.write_report(folder, metrics)
    return metrics


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """The agent on one torch thread, as in the job's workers: more threads than free cores cost time."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def dev_episodes():
    return E.generated_benchmark(7, "dev", None)[0]


@pytest.fixture(scope="module")
def small_report(tmp_path_factory, dev_episodes):
    """A 2-episode report, 4 steps each (both fail: every episode gets a video)."""
    folder = tmp_path_factory.mktemp("site") / "report"
    return folder, run_report(folder, dev_episodes[:2])


class Links(HTMLParser):
    """Every URL a page names (href, src), and the rows of its episodes table."""

    def __init__(self):
        super().__init__()
        self.urls, self.rows, self.in_episodes = [], [], False

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        self.urls += [attrs[k] for k in ("href", "src") if attrs.get(k)]
        if tag == "table" and attrs.get("id") == "episodes":
            self.in_episodes = True
        if tag == "tr" and self.in_episodes and "data-row" in attrs:
            self.rows.append(attrs)

    def handle_endtag(self, tag):
        if tag == "table":
            self.in_episodes = False


def links_of(page):
    parser = Links()
    parser.feed(page.read_text())
    return parser


def test_the_index_of_a_two_episode_report_names_only_files_inside_it(small_report):
    folder, metrics = small_report
    index = links_of(folder / "index.html")
    assert len(index.rows) == 2 and {r["data-success"] for r in index.rows} == {"0"}
    pages = [folder / "index.html"] + sorted((folder / "episodes").glob("*.html"))
    assert len(pages) == 3
    media = set()
    for page in pages:
        for url in links_of(page).urls:
            parts = urlsplit(url)
            assert not parts.scheme and not parts.netloc, f"{page.name} names {url}"
            if parts.path:   # a fragment alone stays on the page
                target = (page.parent / unquote(parts.path)).resolve()
                assert target.is_file() and folder.resolve() in target.parents, f"{page.name}: {url}"
                media |= {target} if target.suffix == ".webp" else set()
    videos = [m for m in media if not m.name.endswith(".thumb.webp")]
    assert len(videos) == 2 and all(Image.open(v).n_frames == 4 for v in videos)   # one frame an action
    assert json.loads((folder / "report.json").read_text())["kind"] == report.REPORT_KIND
    assert metrics["report"] == str(folder.resolve())


def fake_step(action="MoveAhead", success=True, index=3):
    """A trace Step with a small stand-in memory: what the four-panel frame reads."""
    pose = SimpleNamespace(x_cell=2, z_cell=-1, heading=90.0, horizon=30.0)
    nav = np.zeros((129, 129), np.int8)
    nav[60:70, 60:70] = 1
    behaviour = SimpleNamespace(subgoal="PickupObject", objects=(("Mug", "Cup"),), sentence="Take the mug.")
    plan = SimpleNamespace(index=0, at=0, ops=[SimpleNamespace(types=("Mug",))], path=["MoveAhead", "RotateLeft"])
    memory = SimpleNamespace(pose=pose, nav=nav, plan=plan, behaviours=[behaviour], log=[],
                             objects=SimpleNamespace(entries=[SimpleNamespace(kind="Mug", x=1.0, z=0.5)]),
                             segmentation=(np.ones((300, 300), np.int32), {1: "Mug"}))
    view = {"rgb": np.full((300, 300, 3), 128, np.uint8)}
    result = {"lastActionSuccess": success, "errorMessage": "" if success else "blocked"}
    return Step(index, view, action, result, memory, None)


def test_a_frame_is_four_panels_of_150_pixels():
    frame = pictures.four_panel_frame(fake_step(), [(0, 0), (1, -1), (2, -1)])
    assert frame.shape == (150, 600, 3) and frame.dtype == np.uint8
    mask = np.zeros((300, 300), bool)
    mask[100:200, 100:200] = True
    refused = pictures.four_panel_frame(fake_step(("PickupObject", mask), success=False), [])
    assert tuple(refused[75, 75]) != (128, 128, 128) and refused[75, 75, 0] > refused[75, 75, 1]   # tinted red
    assert tuple(refused[5, 5]) == (128, 128, 128)   # outside the mask: the frame as it was


def test_a_film_encodes_one_webp_frame_per_action(tmp_path):
    film = pictures.Film()
    for k in range(3):   # each frame says its step (the encoder merges identical frames)
        film(fake_step(index=k + 1))
    pictures.save_webp(film.frames, tmp_path / "v.webp")
    video = Image.open(tmp_path / "v.webp")
    assert video.format == "WEBP" and video.n_frames == 3 and video.size == (600, 150)


# ---------------------------------------------------------------------------------------------
# The folder
def unwritable_place(tmp_path):
    """A place this process cannot create anything in: under a read-only folder, or for root (whom
    permissions do not stop) under /sys, which refuses new entries."""
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    if not os.access(locked, os.W_OK):
        return locked / "report"
    try:
        os.rmdir(tempfile.mkdtemp(dir="/sys"))
    except OSError:
        return Path("/sys/movilan-report")
    pytest.skip("no unwritable folder on this machine")


@pytest.mark.parametrize("case, needle", [("file", "is a file"), ("unwritable", "cannot write in"),
                                          ("other files", "holding other files and no earlier report"),
                                          ("under a file", "is a file, not a folder")])
def test_a_folder_that_cannot_take_a_report_is_one_line(tmp_path, case, needle):
    (tmp_path / "notes.txt").write_text("mine")
    path = {"file": tmp_path / "notes.txt", "other files": tmp_path, "under a file": tmp_path / "notes.txt" / "r",
            "unwritable": unwritable_place(tmp_path) if case == "unwritable" else None}[case]
    with pytest.raises(UsageError) as err:
        report.check_report_folder(path)
    assert needle in str(err.value) and str(path) in str(err.value) and "\n" not in str(err.value)
    assert (tmp_path / "notes.txt").read_text() == "mine"


def test_new_empty_and_earlier_report_folders_are_accepted(tmp_path, small_report):
    report.check_report_folder(tmp_path / "new" / "report")
    (tmp_path / "empty").mkdir()
    report.check_report_folder(tmp_path / "empty")
    report.check_report_folder(small_report[0])
    with pytest.raises(UsageError, match="only with the agent's benchmark runs"):
        report.check_report_folder(tmp_path / "new", usable=False)


def test_a_report_over_an_earlier_one_is_written_beside_it_and_swapped_in_with_two_renames(tmp_path, small_report,
                                                                                           monkeypatch):
    folder = tmp_path / "report"
    shutil.copytree(small_report[0], folder)
    (folder / "old-only.txt").write_text("from the earlier report")
    metrics = dict(small_report[1])
    staging = report.begin_report(folder)
    shutil.copytree(small_report[0] / "parts", staging / "parts", dirs_exist_ok=True)
    shutil.copytree(small_report[0] / "episodes", staging / "episodes", dirs_exist_ok=True)
    assert staging.parent == folder.parent and (folder / "old-only.txt").exists()   # the old one untouched so far
    renames = []
    real_rename = os.rename
    monkeypatch.setattr(os, "rename", lambda a, b: (renames.append((Path(a).name, Path(b).name)), real_rename(a, b)))
    report.write_report(folder, metrics)
    assert renames == [("report", ".report.old"), (".report.writing", "report")]
    assert not (folder / "old-only.txt").exists() and (folder / "index.html").is_file()
    assert sorted(p.name for p in folder.parent.iterdir()) == ["report"]   # nothing left beside it


def test_an_interrupted_run_keeps_its_parts_for_resume(tmp_path):
    folder = tmp_path / "report"
    staging = report.begin_report(folder)
    (staging / "parts" / "x.json").write_text("{}")
    assert report.write_report(folder, {"partial": True}) is None and not folder.exists()
    assert report.begin_report(folder, resumed=True) == staging and (staging / "parts" / "x.json").exists()
    report.begin_report(folder)
    assert not (staging / "parts" / "x.json").exists()   # a new run starts empty


def test_merged_shards_make_one_report(tmp_path, dev_episodes):
    results = []
    for k in range(2):
        metrics = run_report(tmp_path / f"shard{k}", dev_episodes[:2], max_steps=2, shard=f"{k}/2")
        write_json(tmp_path / f"shard{k}.json", metrics)
        results.append(tmp_path / f"shard{k}.json")
    merged = merge_results(results, E.planner.SUBGOALS)
    report.write_report(tmp_path / "all", merged, results)
    index = links_of(tmp_path / "all" / "index.html")
    assert len(index.rows) == 2 and len(list((tmp_path / "all" / "episodes").glob("*.html"))) == 2
    assert all(Path(tmp_path / "all" / "episodes", p.name).is_file()
               for k in range(2) for p in (tmp_path / f"shard{k}" / "episodes").glob("*.webp"))
    (tmp_path / "plain.json").write_text(json.dumps({k: v for k, v in json.loads(results[0].read_text()).items()
                                                     if k != "report"}))
    with pytest.raises(UsageError, match="wrote no report"):
        report.write_report(tmp_path / "again", merged, [tmp_path / "plain.json"])


# ---------------------------------------------------------------------------------------------
# Through the command line
def run(*args, timeout=300):
    return subprocess.run([sys.executable, "eval.py", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.slow
def test_a_bad_report_folder_stops_the_job_before_it_runs(tmp_path):
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    p = run("--n", "7", "--report", str(tmp_path / "other"), timeout=120)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert "--report" in p.stderr and "pairs" not in p.stdout   # no episode was started
    p = run("--expert", str(tmp_path / "other" / "notes.txt"), "--report", str(tmp_path / "r"), timeout=120)
    assert p.returncode == 2 and "only with the agent's benchmark runs" in p.stderr


@pytest.mark.slow
def test_gif_writes_the_four_panel_video(tmp_path):
    gif = tmp_path / "a.gif"
    p = run("--scene", "FloorPlan301", "--instruction", "Pick up the alarm clock", "--max-steps", "5",
            "--gif", str(gif))
    assert p.returncode == 0, p.stderr
    video = Image.open(gif)
    assert video.size == (600, 150) and video.n_frames >= 2


# ---------------------------------------------------------------------------------------------
# A real browser
CHROMIUM = shutil.which("chromium")
BROWSER_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--disable-extensions", "--hide-scrollbars", "--virtual-time-budget=5000",
                 "--host-resolver-rules=MAP * ~NOTFOUND"]   # no host name resolves: a request out cannot succeed


def browse(url, tmp_path, name, *extra):
    """Headless Chromium on `url`: (what it printed, the page requests of its network log). The browser's
    own background requests (initiator 'not an origin') are left out; a file:// load is not logged."""
    log = tmp_path / f"{name}.netlog.json"
    p = subprocess.run([CHROMIUM, *BROWSER_FLAGS, f"--user-data-dir={tmp_path / ('profile-' + name)}",
                        f"--log-net-log={log}", *extra, url], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    net = json.loads(log.read_text())
    kinds = {v: k for k, v in net["constants"]["logEventTypes"].items()}
    starts = [e.get("params", {}) for e in net["events"] if kinds[e["type"]] == "URL_REQUEST_START_JOB"]
    return p.stdout, [s["url"] for s in starts if "url" in s and s.get("initiator") != "not an origin"]


class Dom(HTMLParser):
    """The episode rows (their data-* and hidden attributes), the count shown and the videos' attributes."""

    def __init__(self):
        super().__init__()
        self.rows, self.videos, self.shown, self._in_shown = [], [], None, False

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "tr" and "data-row" in attrs:
            self.rows.append(attrs)
        if tag == "img" and "video" in (attrs.get("class") or ""):
            self.videos.append(attrs)
        self._in_shown = attrs.get("id") == "shown"

    def handle_data(self, data):
        if self._in_shown:
            self.shown, self._in_shown = int(data), False


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="headless Chromium is absent: Debian's chromium package, which .ci/run "
                                             "installs (apt-get install chromium)")
def test_a_real_browser_filters_by_the_fragment_loads_the_videos_and_stays_in_the_folder(tmp_path, dev_episodes):
    folder = tmp_path / "report"
    # on dev with ground-truth segmentation (the learned one solves none of these three): successes and a failure
    metrics = run_report(folder, dev_episodes[:3], max_steps=None, row="MoViLan + GTSeg")
    assert {r["success"] for r in metrics["records"]} == {True, False}
    index = (folder / "index.html").resolve().as_uri()
    out, requests = browse(index + "#success=0", tmp_path, "index", "--dump-dom")
    dom = Dom()
    dom.feed(out)
    failures = [r for r in metrics["records"] if not r["success"]]
    shown = [r for r in dom.rows if "hidden" not in r]
    assert len(dom.rows) == 3 and len(shown) == len(failures) == dom.shown
    assert {r["data-success"] for r in shown} == {"0"}
    assert requests == []
    page = folder / "episodes" / f"{report.pair_name(failures[0]['task_id'], 0)}.html"
    out, requests = browse(page.resolve().as_uri(), tmp_path, "episode", "--dump-dom")
    dom = Dom()
    dom.feed(out)
    assert dom.videos and all(v.get("data-loaded") == "yes" for v in dom.videos), dom.videos
    assert requests == []
    control = tmp_path / "control.html"   # the check sees a request out: a page that makes one
    control.write_text('<img src="http://example.com/a.png">')
    assert browse(control.as_uri(), tmp_path, "control")[1] == ["http://example.com/a.png"]
    shot = tmp_path / "index.png"
    browse(index, tmp_path, "shot", f"--screenshot={shot}", "--window-size=1280,1600")
    assert Image.open(shot).size == (1280, 1600)
    print(f"screenshot of the index: {shot}")
