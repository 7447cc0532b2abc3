"""ALFRED's camera, the room splits and where the data lies, defined once for the episode wrapper and
every job.

The simulator's own defaults may move towards THOR's; ALFRED's settings live here and are passed
explicitly (as ALFRED's `env/thor_env.py` passes them to THOR), so training data never changes with them.
"""
import os
from dataclasses import dataclass
from pathlib import Path

DATA_ROOT = Path(__file__).resolve().parents[2] / "shared" / "data"
"""DATA, where the data the pip packages do not hold is looked for: ALFRED's trajectories in
DATA/alfred/{train,valid_seen,valid_unseen}.jsonl.gz and the MoViLan authors' slot-labelled sentences in
DATA/movilan_slots. The default is shared/data beside the checkout; data_root() reads the overrides."""
DATA_ROOT_VARIABLE = "MOVILAN_DATA"


def data_root(flag=None):
    """DATA: the --data-root flag when given, else the environment variable MOVILAN_DATA when set, else
    DATA_ROOT. The variable is read at each call, not at import, so that what a job or a test sets counts."""
    return Path(flag or os.environ.get(DATA_ROOT_VARIABLE) or DATA_ROOT)


@dataclass(frozen=True)
class AlfredCamera:
    width: int = 300
    """ALFRED's frames are 300x300."""
    height: int = 300
    fov: float = 60.0
    """Vertical field of view in degrees (what FILM and HLSM use for ALFRED)."""
    look_step: float = 15.0
    """LookUp / LookDown step in degrees, passed explicitly (THOR's own default is 30)."""
    rotate_step: float = 90.0
    """RotateLeft / RotateRight step in degrees."""
    camera_height: float = 0.75
    """ALFRED's `cameraY`: the camera this far above the agent position (agent y is about 0.90)."""
    start_horizon: float = 30.0
    """ALFRED's episodes start looking 30 degrees down (THOR horizon: positive looks down)."""
    visibility_distance: float = 1.5
    """Metres within which objects are interactable."""
    grid: float = 0.25
    """Metres per MoveAhead and per reachable cell."""


ALFRED_CAMERA = AlfredCamera()

# ALFRED's unseen rooms (valid_unseen: 10, 219, 308, 424; tests_unseen: the other 8): evaluation only.
UNSEEN_ROOMS = (9, 10, 29, 215, 219, 226, 308, 315, 325, 404, 424, 425)
# Two train rooms per room type held out of every training job and every statistic mined from ALFRED's
# train annotations: the "unseen-room slice of train" that development figures are measured on.
DEV_ROOMS = (5, 25, 214, 224, 305, 316, 417, 427)
ALL_ROOMS = tuple(base + i for base in (0, 200, 300, 400) for i in range(1, 31))

# The generated benchmarks of the agent, fixed before any run is made with them. dev: episodes in
# DEV_ROOMS, where failures are traced and every rule, threshold and variant is chosen. test: episodes
# in UNSEEN_ROOMS, the default job, run to report and never to debug. The seed-0 episodes of the
# unseen rooms were traced while the agent's rules were written, so they are neither dev nor test.
DEV_SEED = 0
TEST_SEED = 2026
AGENT_SPLITS = {"dev": ("dev", DEV_SEED), "test": ("unseen", TEST_SEED)}
"""Agent split -> (room split of rooms(), the seed of its generated episodes)."""


def rooms(split):
    """FloorPlan numbers of a split.

    'unseen': ALFRED's 12 unseen rooms; 'train': ALFRED's 108 train rooms (the generator's default);
    'dev': 8 train rooms held out for development figures; 'training': train minus dev, the only rooms
    a training job renders in or mines statistics from.
    """
    if split == "unseen":
        return list(UNSEEN_ROOMS)
    if split == "train":
        return [n for n in ALL_ROOMS if n not in UNSEEN_ROOMS]
    if split == "dev":
        return list(DEV_ROOMS)
    if split == "training":
        return [n for n in ALL_ROOMS if n not in UNSEEN_ROOMS and n not in DEV_ROOMS]
    raise ValueError(f"unknown room split '{split}' (unseen, train, dev or training)")


def room_number(scene):
    """'FloorPlan215' (or 'FloorPlan215_physics') -> 215."""
    return int(str(scene).removeprefix("FloorPlan").split("_")[0])
