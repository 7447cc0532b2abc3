"""Training data of the perception networks as tensors, built from the house's ground-truth samples:

    SegBuffer, empty_buffer,   the segmentation U-Net's replay buffer of rendered frames (the frozen
    render_into, sample_points encoder's maps, RGB, class labels) and the pixels each step is scored on
    GroundingSet, grounding_tensors, collect_crops
                               LingUNet's referring expressions (house/grounding_data.py) with the
                               backbone maps of their frames, and crops of the larger instances for
                               the image bank of pixel comparison

The networks are handed in (a model with `encode`, an `encode` function), so nothing of the agent is
imported here; train.py binds them.
"""
import time
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F

from house import grounding_data
from house.samples import appearance_jitter, class_labels


# ---------------------------------------------------------------------------------------------
# The segmentation U-Net's replay buffer: frames are costly to render and encode, so each is
# rendered once, kept with its encoder maps, and trained on about batch_size / new_frames times.

class SegBuffer(NamedTuple):
    """The replay buffer, preallocated: slot i holds one frame."""
    feats: list               # the frozen encoder's maps [(N, C_i, h_i, w_i)], fp16
    rgb: torch.Tensor         # (N, 3, H, W) uint8, as the model saw it (jittered or not)
    labels: torch.Tensor      # (N, ceil(H/2), ceil(W/2)) int64 class ids
    filled: list              # [number of slots filled]


def empty_buffer(size: int, shapes: list, side: int) -> SegBuffer:
    """A buffer of `size` frames of side x side pixels; `shapes`: the (C_i, h_i, w_i) of each encoder map."""
    return SegBuffer([torch.zeros(size, *s, dtype=torch.half) for s in shapes],
                     torch.zeros(size, 3, side, side, dtype=torch.uint8),
                     torch.zeros(size, -(-side // 2), -(-side // 2), dtype=torch.int64), [0])


def render_into(buffer: SegBuffer, model, frames, classes, rng, new_frames: int, jitter_p: float) -> None:
    """Render new_frames frames (jittered with probability jitter_p), encode them in one batch with
    model.encode and put them in free slots of the buffer, or over random old ones once it is full."""
    rgbs, labels = [], []
    for _ in range(new_frames):
        f = next(frames)
        rgbs.append(appearance_jitter(f.rgb, f.entity, rng) if rng.random() < jitter_p else f.rgb)
        labels.append(torch.from_numpy(class_labels(f, classes)[::2, ::2]))
    x = torch.from_numpy(np.stack(rgbs)).permute(0, 3, 1, 2)                 # (n, 3, H, W) uint8
    with torch.no_grad():
        feats = model.encode(x.float())
    n, size = buffer.filled[0], len(buffer.rgb)
    slots = torch.arange(n, min(n + len(rgbs), size))
    slots = torch.cat([slots, torch.from_numpy(rng.integers(size, size=len(rgbs) - len(slots)))])
    buffer.filled[0] = min(n + len(rgbs), size)
    for level, f in zip(buffer.feats, feats):
        level[slots] = f.half()
    buffer.rgb[slots] = x
    buffer.labels[slots] = torch.stack(labels)


def sample_points(labels: torch.Tensor, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """n pixels per frame of labels (B, H, W): n/2 uniform, n/2 with each class present equally
    likely (small objects get their share). Returns points (B, n, 2) (row, col), targets (B, n)."""
    b, h, w = labels.shape
    flat = labels.flatten(1)                                                   # (B, H*W)
    counts = torch.zeros(b, int(flat.max()) + 1).scatter_add_(1, flat, torch.ones_like(flat, dtype=torch.float))
    balanced = torch.multinomial(1.0 / counts.gather(1, flat), n - n // 2, replacement=True)
    uniform = torch.randint(0, h * w, (b, n // 2))
    idx = torch.cat([uniform, balanced], 1)                                    # (B, n)
    return torch.stack([idx // w, idx % w], -1), flat.gather(1, idx)


# ---------------------------------------------------------------------------------------------
# LingUNet's expressions: the backbone runs once per frame (a frame gives about 2 expressions), and
# the candidate masks are pooled to the stride-4 grid the choice loss reads.

class GroundingSet(NamedTuple):
    features: list            # 4 tensors (N_frames, C_i, h_i, w_i) float16: the backbone maps
    frame: torch.Tensor       # (N,) frame index of each expression
    texts: list               # (words, slots) per expression
    masks: list               # (n_candidates, h_1, w_1) float16 per expression: area-pooled candidate masks
    target: torch.Tensor      # (N,) index of the target among its candidates
    examples: list            # the GroundingExamples (frames dropped for the training set)
    classes: torch.Tensor | None = None   # (N_frames, n_classes, h_1, w_1) float16: the U-Net's class shares, or None


def grounding_tensors(split: str, n: int, seed: int, encode, keep_frames: bool = False, bank: dict | None = None,
                      bank_per_type: int = 0, size: int | None = None) -> GroundingSet:
    """Generate n expressions of rooms(split), encode each frame once, pool the candidate masks to the
    stride-4 grid. `encode(x)`, x (1, 3, H, W) uint8, gives the backbone maps at strides 2..32 and the
    class shares per stride-4 cell (float16) or None. `bank`, when given, collects up to bank_per_type
    crops per type."""
    feats, frame_of, texts, masks, target, kept, last = [[], [], [], []], [], [], [], [], [], None
    classes = []
    t0 = time.perf_counter()
    for i, ex in enumerate(grounding_data.examples(split, n, seed, size=size)):
        if ex.rgb is not last:
            last = ex.rgb
            x = torch.from_numpy(ex.rgb).permute(2, 0, 1)[None]
            with torch.no_grad():
                f, shares = encode(x)
            if shares is not None:
                classes.append(shares)
            for level, m in zip(feats, f[1:5]):
                level.append(m.half())
            if bank is not None:
                collect_crops(bank, ex, bank_per_type)
        frame_of.append(len(feats[0]) - 1)
        texts.append((ex.words, ex.slots))
        h, w = feats[0][-1].shape[-2:]
        cand = torch.from_numpy(np.stack([ex.instances == c for c in ex.candidates])).float()
        masks.append(F.adaptive_avg_pool2d(cand[:, None], (h, w))[:, 0].half())
        target.append(ex.candidates.index(ex.target))
        kept.append(ex if keep_frames else ex._replace(rgb=None, depth=None, instances=None))
        if (i + 1) % 500 == 0:
            print(f"  {split}: {i + 1}/{n} expressions, {len(feats[0])} frames "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)
    return GroundingSet([torch.cat(level) for level in feats], torch.tensor(frame_of), texts, masks,
                        torch.tensor(target), kept, torch.cat(classes) if classes else None)


def collect_crops(bank: dict, ex, per_type: int, min_pixels: int = 400, side: int = 96) -> None:
    """Crops (side x side RGB arrays) of the frame's larger instances, up to per_type per type."""
    from PIL import Image
    for inst, kind in ex.instance_types.items():
        if kind in ("Floor", "Wall", "Ceiling") or len(bank.get(kind, [])) >= per_type:
            continue
        ys, xs = np.nonzero(ex.instances == inst)
        if len(ys) < min_pixels:
            continue
        crop = ex.rgb[ys.min():ys.max() + 1, xs.min():xs.max() + 1]
        bank.setdefault(kind, []).append(np.asarray(Image.fromarray(crop).resize((side, side))))
