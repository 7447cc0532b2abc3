"""Every checkpoint that ships in checkpoints/ loads through its own loader, describes itself (config,
the command and commit that made it, its figures, the look a pixel-reading one was trained on) and the lot
stays within the 20 MB budget."""
import json
from pathlib import Path

import torch

import models
import planner
from house.materials import DEFAULT_LOOK

CHECKPOINTS = Path(__file__).resolve().parents[1] / "checkpoints"
LOADERS = {"lang.pt": lambda p: models.load_joint_bert(p)[0], "gcn.pt": models.load_gcn,
           "seg.pt": models.load_segmentation_unet, "lingunet.pt": models.load_lingunet}


def test_the_shipped_checkpoints_are_all_there_and_small():
    names = {p.name for p in CHECKPOINTS.iterdir()}
    assert set(LOADERS) | {"graph.json"} <= names, names
    assert sum(p.stat().st_size for p in CHECKPOINTS.iterdir()) <= 20 * 2 ** 20


def test_the_pixel_reading_checkpoints_were_trained_on_the_default_look():
    for name in ("seg.pt", "lingunet.pt", "gcn.pt"):
        stored = torch.load(CHECKPOINTS / name, map_location="cpu", weights_only=True)
        assert stored.get("look") == DEFAULT_LOOK, f"{name} was trained on the {stored.get('look', 'plain')} look"


def test_each_checkpoint_loads_and_describes_itself():
    for name, load in LOADERS.items():
        stored = torch.load(CHECKPOINTS / name, map_location="cpu", weights_only=True)
        for key in ("model", "config", "command", "commit", "metrics"):
            assert key in stored, f"{name} has no {key!r}"
        assert "train.py" in stored["command"], name
        model = load(CHECKPOINTS / name)
        assert isinstance(model, torch.nn.Module) and not model.training, name
        config = vars(model.cfg) if hasattr(model, "cfg") else {}
        assert config, f"{name}: the rebuilt module keeps no config"


def test_the_mined_graph_describes_itself_and_loads():
    raw = json.loads((CHECKPOINTS / "graph.json").read_text())
    assert {"config", "command", "commit"} <= set(raw) and "train.py graph" in raw["command"]
    graph = planner.load_graph(CHECKPOINTS / "graph.json")
    assert graph["names"] and graph["edges"]
