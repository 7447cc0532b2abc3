"""The evaluation's pictures, drawn from arrays and episode records: the paper's map figure (a marker
per cell), the trajectory figure of an episode, and the rows of the segmentation and grounding figures.
The models that fill the arrays are run by eval.py; nothing here imports them."""
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from house import episode as ep, grounding_data
from house.samples import class_labels, perception_frames

MAP_COLORS = {0: (120, 120, 120), 1: (90, 200, 90), 2: (230, 60, 60), 3: (60, 60, 200)}
MAP_MARKERS = "?-*I"
SLOT_TAGS = {"target_obj": "T", "target_attri": "TA", "target_rel": "TR", "refinement_obj": "R",
             "refinement_rel": "RR", "refinement_attri": "RA"}
"""The short tag the grounding figure writes after each slot-labelled word."""


def draw_map(labels, cell=10):
    """A map (s, s) as the paper draws it: a marker per cell (? unknown, - navigable, * target,
    I obstacle), the agent A in the centre and an arrow for its heading (up)."""
    size = labels.shape[0]
    img = Image.new("RGB", (size * cell, size * cell), (255, 255, 255))
    draw = ImageDraw.Draw(img)
    for r in range(size):
        for c in range(size):
            v = int(labels[r, c])
            draw.text((c * cell + 2, r * cell - 1), MAP_MARKERS[v], fill=MAP_COLORS[v])
    m, half = size // 2, cell // 2
    draw.rectangle([m * cell, m * cell, (m + 1) * cell - 1, (m + 1) * cell - 1], fill=(255, 255, 255))
    draw.text((m * cell + 2, m * cell - 1), "A", fill=(0, 0, 0))
    draw.line([(m * cell + half, m * cell), (m * cell + half, (m - 2) * cell)], fill=(0, 0, 0), width=2)
    draw.polygon([(m * cell + half, (m - 3) * cell), (m * cell, (m - 2) * cell), (m * cell + cell, (m - 2) * cell)],
                 fill=(0, 0, 0))
    return img


def mapping_figures(out_dir: Path, samples, projected, refined, split, seed) -> list[str]:
    """One picture per sample: the four views (RGB, then depth) on top; below, the projection
    alone (`projected`), the GCN map (`refined`) and the true map, with the paper's markers."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, (s, proj_map, gcn_map) in enumerate(zip(samples, projected, refined)):
        views = s["views"]
        tile = 165
        rgb = [Image.fromarray(v["rgb"]).resize((tile, tile)) for v in views]
        depth = [Image.fromarray((255 * np.clip(v["depth"] / 5.0, 0, 1)).astype(np.uint8)).resize((tile, tile))
                 for v in views]
        maps_ = [draw_map(proj_map), draw_map(gcn_map), draw_map(s["truth"])]
        w = max(4 * tile, 3 * maps_[0].width + 20)
        img = Image.new("RGB", (w, 2 * tile + maps_[0].height + 40), (255, 255, 255))
        draw = ImageDraw.Draw(img)
        for k in range(4):
            img.paste(rgb[k], (k * tile, 0))
            img.paste(depth[k].convert("RGB"), (k * tile, tile))
            draw.text((k * tile + 4, 4), f"view {int(views[k]['theta'])} deg", fill=(255, 255, 0))
        y = 2 * tile + 20
        for k, (title, m) in enumerate(zip(("projection alone", "projection + GCN", "true map"), maps_)):
            img.paste(m, (k * (m.width + 10), y))
            draw.text((k * (m.width + 10), y - 15), title, fill=(0, 0, 0))
        draw.text((4, img.height - 14), f"FloorPlan{s['room']} ({split}, seed {seed}), target {s['target']} "
                                        f"({s['group']}); ? unknown - navigable * target I obstacle, A agent",
                  fill=(0, 0, 0))
        path = out_dir / f"mapping_{split}_{i}.png"
        img.save(path)
        paths.append(str(path))
    return paths


def figure_point(env):
    """The agent's true position (x, z), for the trajectory picture: read from the house, never handed to the agent."""
    return float(env.house.position[0]), float(env.house.position[2])


def draw_episode(out, name, env, memory, path, record, scale=24):
    """The paper's trajectory figure: the room's reachable cells from above, the agent's path (blue,
    start green), the episode's target objects (red) and its sub-goals (where each behaviour began)."""
    out.mkdir(parents=True, exist_ok=True)
    cells = env.house.reachable_cells
    xs, zs = [c[0] for c in cells], [c[1] for c in cells]
    x0, z0, x1, z1 = min(xs) - 2, min(zs) - 2, max(xs) + 2, max(zs) + 2
    img = Image.new("RGB", ((x1 - x0 + 1) * scale, (z1 - z0 + 1) * scale), (40, 40, 40))
    d = ImageDraw.Draw(img)

    def px(x, z):
        return ((x / 0.25 - x0 + 0.5) * scale, (z1 - z / 0.25 + 0.5) * scale)
    for i, k in cells:
        cx, cz = px(i * 0.25, k * 0.25)
        d.rectangle([cx - scale / 2 + 1, cz - scale / 2 + 1, cx + scale / 2 - 1, cz + scale / 2 - 1], fill=(200, 200, 200))
    t = ep.task_targets(env.episode)
    for o in env.event.metadata["objects"]:
        if o["objectType"] in (t["object"], t["parent"], t["toggle"], t["mrecep"]) or \
                t["object"] and o["objectId"].split("|")[-1].startswith(t["object"]):
            cx, cz = px(o["position"]["x"], o["position"]["z"])
            d.ellipse([cx - 6, cz - 6, cx + 6, cz + 6], fill=(220, 40, 40))
            d.text((cx + 7, cz - 6), o["objectType"], fill=(255, 255, 255))
    points = [px(x, z) for x, z in path]
    if len(points) > 1:
        d.line(points, fill=(40, 90, 230), width=3)
    if points:
        d.ellipse([points[0][0] - 7, points[0][1] - 7, points[0][0] + 7, points[0][1] + 7], fill=(40, 200, 60))
    for step, index, message in memory.log:
        if message.startswith("behaviour") and 0 < step <= len(points):
            cx, cz = points[step - 1]
            d.rectangle([cx - 4, cz - 4, cx + 4, cz + 4], fill=(250, 200, 0))
            d.text((cx + 5, cz + 2), message.split()[1], fill=(250, 220, 80))
    d.text((4, 4), f"{env.episode.task_type} {'success' if record['success'] else 'failure'} "
                   f"{record['agent_steps']} steps", fill=(255, 255, 255))
    img.save(out / f"{name.replace(' ', '').replace('+', 'plus').replace('(', '').replace(')', '')}.png")


def segmentation_row(rgb, pred, truth, instances, n_classes):
    """One row of the segmentation figure: RGB | predicted classes | true classes | predicted instances.
    Classes get a fixed palette per class id, instances one colour each (0, no instance, black)."""
    palette = np.random.default_rng(12).integers(40, 256, (n_classes, 3)).astype(np.uint8)
    ids = np.random.default_rng(0).integers(40, 256, (int(instances.max()) + 1, 3)).astype(np.uint8)
    ids[0] = 0
    return np.concatenate([rgb, palette[pred], palette[truth], ids[instances]], 1)


def grounding_row(rgb, words, p, instances, candidates, chosen, target):
    """One row of the grounding figure: the frame under its expression (each slot-labelled word with its
    SLOT_TAGS tag), the heat map `p` over it, and the chosen instance (green: the one meant; red: another;
    the other candidates lightened)."""
    heat = (255 * p / p.max()).astype(np.uint8)
    heat_rgb = (0.35 * rgb + 0.65 * np.stack([heat, heat // 3, 255 - heat], -1)).astype(np.uint8)
    pick = (0.4 * rgb).astype(np.uint8)
    for c in candidates:
        pick[instances == c] = (0.5 * rgb[instances == c] + 60).astype(np.uint8)
    pick[instances == chosen] = (40, 200, 60) if chosen == target else (220, 40, 40)
    caption = " ".join(f"{w}/{SLOT_TAGS[s]}" if s in SLOT_TAGS else w for w, s in words)
    band = Image.new("RGB", (3 * rgb.shape[1], 22), (255, 255, 255))
    ImageDraw.Draw(band).text((4, 5), caption, fill=(0, 0, 0))
    return np.concatenate([np.asarray(band), np.concatenate([rgb, heat_rgb, pick], 1)], 0)


def draw_segmentation_figure(segment, classes, out: Path, seed: int = 0, n: int = 4) -> None:
    """n frames of the unseen rooms, one segmentation_row each, written to `out` (PNG); `segment(rgb,
    depth) -> (classes, instances, types)` is the model drawn."""
    rows = []
    for frame in perception_frames("unseen", n, seed + 1):
        pred, instances, _ = segment(frame.rgb, frame.depth)
        rows.append(segmentation_row(frame.rgb, pred, class_labels(frame, classes), instances, len(classes)))
    save_rows(rows, out)


def draw_grounding_figure(heat_map, choose, out: Path, seed: int = 0, n: int = 4) -> None:
    """n unseen-room expressions with 2+ same-type candidates, one per room, one grounding_row each,
    written to `out` (PNG): `heat_map(example, words)` is the model's probability map (H, W), `choose(example,
    words)` the instance it picks."""
    rows, seen = [], set()
    for ex in grounding_data.examples("unseen", 10 ** 9, seed + 1):
        if len(ex.candidates) < 2 or ex.room in seen:
            continue
        seen.add(ex.room)
        words = list(zip(ex.words, ex.slots))
        p, chosen = heat_map(ex, words), choose(ex, words)
        rows.append(grounding_row(ex.rgb, words, p, ex.instances, ex.candidates, chosen, ex.target))
        if len(rows) == n:
            break
    save_rows(rows, out)


def save_rows(rows, out: Path) -> None:
    """Stack the picture's rows (H, W, 3) uint8 arrays of one width into one PNG at `out`."""
    out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.concatenate(rows, 0)).save(out)
    print(f"wrote {out}")


def save_gif(frames, out) -> None:
    """The episode's frames (H, W, 3) uint8 as an animated GIF, 150 ms a frame."""
    images = [Image.fromarray(f) for f in frames]
    images[0].save(out, save_all=True, append_images=images[1:], duration=150, loop=0)
    print(f"wrote {out}")
