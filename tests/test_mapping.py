"""Mapping: the BEV projection against a hand-written ray caster, the GCN layer against Algorithm 1
written out, the persistent map, the true maps, and the entry points through a subprocess."""
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import mapping
from house import maps, scene, sim
from models import DenseGCN, DenseGCNConfig, GCNLayer, cross_aggregate, lattice_adjacency, load_gcn

ROOT = Path(__file__).resolve().parents[1]

CFG = mapping.MappingConfig()
H = W = 90


def ray_cast(box_lo, box_hi, horizon, fov=60.0, height=CFG.camera_height):
    """Depth (H, W) and instances (1 floor, 2 the box) of a floor plane and one box given in the
    agent frame (X right, Y up from the floor, Z ahead), from a camera `height` above the floor
    tilted `horizon` degrees down: an oracle written without the code under test."""
    f = (H / 2) / math.tan(math.radians(fov) / 2)
    j, i = np.meshgrid(np.arange(W), np.arange(H))
    u, v = (j + 0.5 - W / 2) / f, (H / 2 - i - 0.5) / f
    t = math.radians(horizon)
    right, up, forward = np.array([1.0, 0, 0]), np.array([0, math.cos(t), math.sin(t)]), np.array([0, -math.sin(t), math.cos(t)])
    d = u[..., None] * right + v[..., None] * up + forward                 # (H, W, 3), depth 1 along the axis
    eye = np.array([0.0, height, 0.0])
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = np.where(d[..., 1] < 0, -height / d[..., 1], np.inf)
        t0 = (np.asarray(box_lo) - eye) / d
        t1 = (np.asarray(box_hi) - eye) / d
    near, far = np.minimum(t0, t1).max(-1), np.maximum(t0, t1).min(-1)
    t_box = np.where((far >= near) & (near > 0), near, np.inf)
    depth = np.minimum(np.minimum(t_floor, t_box), 19.99).astype(np.float32)
    instances = np.where(t_box < t_floor, 2, np.where(np.isfinite(t_floor), 1, 0)).astype(np.int32)
    return depth, instances


BOX = ([-0.1, 0.0, 0.8], [0.1, 1.6, 1.2])        # one cell wide, 0.8-1.2 m ahead: rows c-3 .. c-5
TYPES = {1: "Floor", 2: "Sofa"}


@pytest.mark.parametrize("horizon", [0.0, 30.0, 60.0])
@pytest.mark.parametrize("theta", [0.0, 90.0, 180.0, 270.0])
def test_projection_puts_a_box_at_its_cells(horizon, theta):
    depth, instances = ray_cast(*BOX, horizon)
    classes = mapping.pixel_classes(instances, TYPES, "Sofa")
    p = mapping.project_view(depth, classes, horizon, theta, CFG)             # (s, s, 4)
    c = CFG.size // 2
    ahead = {0.0: (-1, 0), 90.0: (0, 1), 180.0: (1, 0), 270.0: (0, -1)}[theta]  # (row, col) step of "ahead"
    expected = {(c + k * ahead[0], c + k * ahead[1]) for k in (3, 4, 5)}
    hit = {tuple(rc) for rc in np.argwhere(p[..., mapping.TARGET_HITS] > 0)}
    assert hit and hit <= expected, (hit, expected)
    assert (c + 3 * ahead[0], c + 3 * ahead[1]) in hit                      # the front face
    assert p[..., mapping.OBSTACLE_HITS].sum() == 0
    assert p[..., mapping.TALL_HITS].sum() > 0 if horizon < 60 else True   # its top half is > 1.5 m
    floor = np.argwhere(p[..., mapping.FLOOR] > 0)
    if horizon == 0.0:                                                      # at 0 the near floor is never seen
        assert (np.abs(floor - c).max(1) >= 5).all()


def test_free_space_is_what_the_rays_pass_through():
    depth, _ = ray_cast(*BOX, 30.0)
    fs = mapping.free_space(depth, 30.0, CFG.size, CFG)                      # (s, s, 6)
    free, seen = fs[..., :3], fs[..., 3:]                                     # per height
    c = CFG.size // 2
    assert ((free > 0) <= (seen > 0)).all()
    for k, h in enumerate(CFG.free_heights):                                 # the box is 1.6 m tall
        assert seen[c - 4, c, k] and not free[c - 4, c, k]                   # inside the box
        assert seen[c - 7, c, k] and not free[c - 7, c, k]                   # behind it: occluded
        assert free[c - 4, c - 1, k] and free[c - 7, c + 2, k]               # beside it: free
        assert not seen[c + 2, c, k]                                         # behind the camera
    assert not seen[c - 2, c, 0] and seen[c - 8, c, 0]                       # the floor ring under it


def test_projection_equations_match_the_ray_caster():
    depth, instances = ray_cast(*BOX, 30.0)
    x, z, y = mapping.agent_points(depth, 30.0, CFG)
    assert np.abs(y[(instances == 1) & (depth < 19.9)]).max() < 1e-3         # floor pixels land at Y = 0
    points = np.stack([x, y, z], -1)[instances == 2]                         # box pixels on the box
    assert (points > np.array(BOX[0]) - 1e-3).all() and (points < np.array(BOX[1]) + 1e-3).all()


def test_panorama_is_the_average_of_the_rotated_views():
    views = []
    for theta in (0.0, 90.0, 180.0, 270.0):
        depth, instances = ray_cast(*BOX, 30.0)
        views.append({"depth": depth, "instances": instances, "instance_types": TYPES, "horizon": 30.0, "theta": theta})
    p = mapping.project_panorama(views, "Sofa", CFG)
    one = mapping.project_view(views[0]["depth"], mapping.pixel_classes(views[0]["instances"], TYPES, "Sofa"), 30.0, 0.0, CFG)
    assert np.allclose(p, sum(np.rot90(one, k=-k, axes=(0, 1)) for k in range(4)) / 4)
    labels = mapping.projection_labels(p)
    c = CFG.size // 2
    assert labels[c - 3, c] == labels[c, c + 4] == mapping.TARGET


def test_bad_frames_are_one_clear_error():
    depth, instances = ray_cast(*BOX, 30.0)
    bad = depth.copy()
    bad[3, 4] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        mapping.project_view(bad, instances, 30.0, 0.0, CFG)
    with pytest.raises(ValueError, match="shape"):
        mapping.project_view(depth[None], instances, 30.0, 0.0, CFG)
    with pytest.raises(ValueError, match="target type"):
        mapping.pixel_classes(instances, TYPES, "")


def test_gcn_layer_is_algorithm_1_written_out():
    torch.manual_seed(0)
    layer = GCNLayer(3, 5, 2)
    a_hat = lattice_adjacency(3) + torch.eye(9)
    x = torch.randn(2, 9, 3)
    by_hand = torch.zeros_like(x)
    for i in range(9):                  # x_i + Σ_{j: Manhattan distance 1} x_j, on a 3x3 grid
        ri, ci = divmod(i, 3)
        by_hand[:, i] = x[:, i]
        for j in range(9):
            rj, cj = divmod(j, 3)
            if abs(ri - rj) + abs(ci - cj) == 1:
                by_hand[:, i] += x[:, j]
    skip = torch.randn(2, 9, 2)                                             # each node's own input features
    assert torch.allclose(layer(x, skip, a_hat), layer.mlp(torch.cat([by_hand, skip], -1)), atol=1e-6)
    cross = torch.tensor([[0.0, 1, 0], [1, 1, 1], [0, 1, 0]]).expand(3, 1, 3, 3)  # the teaching note
    conv = torch.nn.functional.conv2d(x.transpose(1, 2).reshape(2, 3, 3, 3), cross, padding=1, groups=3)
    assert torch.allclose(conv.reshape(2, 3, 9).transpose(1, 2), by_hand, atol=1e-6)


def test_dense_gcn_outputs_log_probabilities_and_a_tiny_run_lowers_the_loss():
    torch.manual_seed(0)
    cfg = DenseGCNConfig(size=7, layers=1, hidden=16)
    model = DenseGCN(cfg)
    x = torch.rand(16, 49, cfg.in_features)
    y = (model.a_hat() @ x)[..., :4].argmax(-1)     # a labelling one graph convolution determines
    logp = model(x)
    assert logp.shape == (16, 49, 4) and torch.allclose(logp.exp().sum(-1), torch.ones(16, 49), atol=1e-5)
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    losses = []
    for _ in range(40):
        loss = torch.nn.functional.nll_loss(model(x).reshape(-1, 4), y.reshape(-1))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.6 * losses[0]
    assert not any("a_hat" in k for k in model.state_dict())


def test_cross_convolution_equals_the_dense_product_of_algorithm_1():
    torch.manual_seed(0)
    model = DenseGCN(DenseGCNConfig(size=9, layers=3, hidden=8)).eval()
    x = torch.randn(3, 81, model.cfg.in_features)
    h = torch.randn(3, 81, 5)
    assert torch.allclose(cross_aggregate(h, 9), (lattice_adjacency(9) + torch.eye(81)) @ h, atol=1e-5)
    with torch.no_grad():
        assert torch.allclose(model(x), model(x, dense=True), atol=1e-5)   # the whole network, both ways


def test_gcn_checkpoint_errors_are_clear(tmp_path):
    with pytest.raises(FileNotFoundError, match="train.py gcn"):
        load_gcn(tmp_path / "missing.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a `train.py gcn` checkpoint"):
        load_gcn(bad)


def test_persistent_map_keeps_what_was_seen_and_marks_a_collision():
    depth, instances = ray_cast(*BOX, 30.0)
    seen = {"depth": depth, "instances": instances, "instance_types": TYPES}
    blank = {"depth": np.full_like(depth, 19.99), "instances": np.zeros_like(instances), "instance_types": {}}
    m0 = mapping.new_map(CFG)
    pose = mapping.Pose(2, -1, 90.0, 30.0)                   # facing the start frame's +x
    m1 = mapping.update_map(m0, seen, pose, CFG)
    assert m0.objects.shape[-1] == 0 and m0.floor.sum() == 0   # the old map is unchanged
    turned = pose._replace(heading=270.0)
    m2 = mapping.update_map(m1, blank, turned, CFG)            # turned away, sees nothing
    c = CFG.size // 2
    p, _, visited = mapping.map_window(m2, pose, "Sofa", CFG)
    assert p[c - 4, c, mapping.TARGET_HITS] > 0 and visited[c, c]
    p_back, _, _ = mapping.map_window(m2, turned, "Sofa", CFG)
    assert p_back[c + 4, c, mapping.TARGET_HITS] > 0           # now behind the agent
    m3 = mapping.register_collision(m2, turned)
    _, collision, _ = mapping.map_window(m3, turned, "Sofa", CFG)
    assert collision[c - 1, c] and collision.sum() == 1
    gcn = DenseGCN(DenseGCNConfig(layers=1, hidden=8)).eval()
    labels, logp = mapping.refine_map(gcn, *mapping.map_window(m3, turned, "Sofa", CFG))
    assert labels[c - 1, c] == mapping.OBSTACLE and labels[c, c] == mapping.NAVIGABLE and logp.shape == (33, 33, 4)
    with pytest.raises(ValueError, match="multiple of 90"):
        mapping.update_map(m0, seen, pose._replace(heading=45.0), CFG)


def test_persistent_map_of_a_panorama_equals_the_panorama():
    m = mapping.new_map(CFG)
    views = []
    for k, theta in enumerate((0.0, 90.0, 180.0, 270.0)):
        box = ([-0.1 + 0.3 * k, 0.0, 0.8], [0.1 + 0.3 * k, 1.6, 1.2])
        depth, instances = ray_cast(*box, 30.0)
        views.append({"depth": depth, "instances": instances, "instance_types": TYPES, "horizon": 30.0, "theta": theta})
        m = mapping.update_map(m, views[-1], mapping.Pose(0, 0, theta, 30.0), CFG)
    p, _, _ = mapping.map_window(m, mapping.Pose(0, 0, 0.0, 30.0), "Sofa", CFG)
    assert np.allclose(p, 4 * mapping.project_panorama(views, "Sofa", CFG))


# -- the house's true maps --------------------------------------------------------------------
def test_true_map_counter_top_is_its_slab_pieces_and_turns_with_the_agent():
    house = sim.House("FloorPlan1")
    grid = maps.room_grid(house)
    labels = grid.labels("CounterTop")
    counter = [o for o in house.objects if o["objectType"] == "CounterTop"]
    box_cells = 0
    for o in counter:
        lo, hi = scene.aabb(o)
        box_cells += ((grid.x[:, None] > lo[0]) & (grid.x[:, None] < hi[0]) & (grid.z[None] > lo[2]) & (grid.z[None] < hi[2])).sum()
    assert 0 < (labels == maps.TARGET).sum() < box_cells
    x, z = house.reachable[len(house.reachable) // 2]
    views = [maps.true_map(house, (x, z, r), "CounterTop") for r in (0.0, 90.0, 180.0, 270.0)]
    for k in range(4):
        assert (np.rot90(views[k], k=-k) == views[0]).all()     # R(θ) takes a turned view back
    assert views[0][16, 16] == maps.NAVIGABLE
    with pytest.raises(ValueError, match="unknown target type 'Sofaa'"):
        maps.true_map(house, None, "Sofaa")


@pytest.mark.parametrize("room", ["FloorPlan404", "FloorPlan303", "FloorPlan10"])
def test_walls_close_the_room(room):
    """The floor is an infinite plane: a side without wall would show floor outside the room (and
    the true map calls that unknown). From every reachable cell, no way out through the walls."""
    house = sim.alfred_house(room, size=16)
    g, r = house.geometry, scene.GRID / 2
    lo = np.minimum(g.floor_lo[[0, 2]], house.reachable.min(0)) - 1.0
    hi = np.maximum(g.floor_hi[[0, 2]], house.reachable.max(0)) + 1.0
    xs, zs = np.arange(lo[0], hi[0], r), np.arange(lo[1], hi[1], r)
    wall = ((xs[:, None, None] >= g.wall_lo[:, 0]) & (xs[:, None, None] <= g.wall_hi[:, 0])
            & (zs[None, :, None] >= g.wall_lo[:, 2]) & (zs[None, :, None] <= g.wall_hi[:, 2])).any(-1)
    open_ = np.zeros_like(wall)
    for x, z in house.reachable:
        open_[int(np.argmin(np.abs(xs - x))), int(np.argmin(np.abs(zs - z)))] = True
    open_ &= ~wall
    for _ in range(wall.shape[0] + wall.shape[1]):                          # flood fill through non-wall
        grown = open_.copy()
        grown[1:] |= open_[:-1]
        grown[:-1] |= open_[1:]
        grown[:, 1:] |= open_[:, :-1]
        grown[:, :-1] |= open_[:, 1:]
        grown &= ~wall
        if (grown == open_).all():
            break
        open_ = grown
    assert open_.any() and not (open_[0].any() or open_[-1].any() or open_[:, 0].any() or open_[:, -1].any())


def test_persistent_map_takes_the_agents_observation():
    from house import episode
    house = sim.House("FloorPlan201")
    event = house.step(action="LookDown", degrees=30)
    obs = episode.agent_view(event, ground_truth_segmentation=True)   # what eval.py hands the agent (+GTSeg)
    pose = mapping.Pose(0, 0, 0.0, 30.0)
    amap = mapping.update_map(mapping.new_map(CFG), obs, pose, CFG)
    p, _, _ = mapping.map_window(amap, pose, "Sofa", CFG)
    assert p[..., mapping.FLOOR].sum() > 0 and p[..., mapping.TARGET_HITS].sum() > 0
    assert "Floor" not in amap.types and "Wall" in amap.types


def run(*args, timeout=240):
    return subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout)


@pytest.mark.slow
def test_train_and_eval_mapping_through_a_subprocess(tmp_path):
    ckpt = tmp_path / "gcn.pt"
    p = run("train.py", "gcn", "--samples", "4", "--epochs", "1", "--layers", "1", "--hidden", "8",
            "--cache", str(tmp_path / "cache"), "--out", str(ckpt))
    assert p.returncode == 0, p.stderr
    assert "4/4 panoramas" in p.stdout and ckpt.exists()
    stored = torch.load(ckpt, weights_only=True)
    assert stored["config"]["layers"] == 1 and "command" in stored and "metrics" in stored
    out = tmp_path / "m.json"
    p = run("eval.py", "--mapping", "--n", "2", "--gcn", str(ckpt), "--out", str(out), "--figures", str(tmp_path / "fig"))
    assert p.returncode == 0, p.stderr
    m = json.loads(out.read_text())
    assert m["samples"] == 2
    for key in ("projection", "gcn"):
        assert set(m[key]["recall"]) == {"navigable", "big", "medium", "small"}
        assert 0 <= m[key]["cell_accuracy"] <= 1 and 0 <= m[key]["precision"]["navigable"] <= 1
        assert 0 <= m[key]["observed"]["cell_accuracy"] <= 1 and 0 <= m[key]["miou"] <= 1
    assert (tmp_path / "fig" / "mapping_unseen_0.png").exists()
    p = run("eval.py", "--mapping", "--n", "2", "--gcn", str(tmp_path / "none.pt"))
    assert p.returncode == 2 and "train.py gcn" in p.stderr and len(p.stderr.strip().splitlines()) == 1
