"""Speed figures, one line per figure as `name: value unit` (speed targets live here, not in tests).

    python bench.py sim        # renderer frames/s, Controller ms/step, sim process memory [--look varied]
    python bench.py alfred     # generated episodes/min, expert replay episodes/min
    python bench.py lang       # parse ms/sentence (one thread), JointBERT training step s (batch 32)
    python bench.py map        # BEV projection + GCN ms per panorama (one thread)
    python bench.py seg        # segmentation ms per 300x300 frame (one thread): U-Net + instance split
    python bench.py soak       # resident memory over 1,000 generated episodes replayed by the expert
    python bench.py ground     # LingUNet ms per 300x300 frame (one thread) on top of the shared backbone pass
    python bench.py agent      # MoViLan.act ms per step (one thread, simulator excluded), learned and GT segmentation

Pin to one core for the per-core figures: `taskset -c 0 python bench.py sim`. The torch figures (lang, map,
seg, agent, ground) start with a host line: the CPU, its vector instructions and a 1-thread matmul rate.
"""
import argparse
import sys
import time

import numpy as np
from pathlib import Path

from house import fifo, sim
from house.materials import DEFAULT_LOOK
from house.cli import add_debug_flag, cli_errors, positive_int
from house.config import ALFRED_CAMERA
from house.episode import alfred_action

BENCH_SCENES = ("FloorPlan1", "FloorPlan201", "FloorPlan301", "FloorPlan401")


def tour(n):
    """A fixed mix of rotations, looks and moves, like an agent exploring."""
    return [("RotateRight", "LookDown", "MoveAhead", "RotateLeft", "LookUp", "MoveAhead")[i % 6] for i in range(n)]


def frames_per_second(size, steps=60, look=DEFAULT_LOOK):
    """In-process House.step with RGB + depth + instance segmentation, one core, in the house's `look`."""
    total, count = 0.0, 0
    for scene in BENCH_SCENES:
        house = sim.House(scene, size, size, ALFRED_CAMERA.fov, camera_height=ALFRED_CAMERA.camera_height, look=look)
        house.step(action="LookDown", degrees=ALFRED_CAMERA.start_horizon)  # the view is full of furniture
        t = time.perf_counter()
        for a in tour(steps):
            house.step(alfred_action({"action": a}))  # ALFRED's camera and steps, not THOR's defaults
        total += time.perf_counter() - t
        count += steps
    return count / total


def controller_ms_per_step(size=300, steps=60, look=DEFAULT_LOOK):
    """ms per Controller.step over the FIFO protocol, and the in-process ms for the same steps."""
    from ai2thor.controller import Controller
    c = Controller(local_executable_path=fifo.executable_path(), x_display="0", scene="FloorPlan1",
                   width=size, height=size, renderDepthImage=True, renderInstanceSegmentation=True, look=look)
    try:
        c.step(action="Pass")
        t = time.perf_counter()
        for a in tour(steps):
            c.step(action=a)
        via_controller = (time.perf_counter() - t) / steps * 1000
        pid = c.server.unity_proc.pid
        rss = sim_rss_mb(pid)
    finally:
        c.stop()
    house = sim.House("FloorPlan1", size, size, look=look)
    house.step(action="Pass")
    t = time.perf_counter()
    for a in tour(steps):
        house.step(action=a)
    in_process = (time.perf_counter() - t) / steps * 1000
    return via_controller, in_process, rss


def sim_rss_mb(pid):
    """Resident memory of the sim process (Linux /proc)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def bench_sim(look=DEFAULT_LOOK):
    """The simulator's figures in the house's `look` (plain or varied)."""
    print(f"look: {look}")
    print(f"sim_fps_300: {frames_per_second(300, look=look):.1f} frames/s")
    print(f"sim_fps_150: {frames_per_second(150, look=look):.1f} frames/s")
    via, direct, rss = controller_ms_per_step(300, look=look)
    print(f"controller_step_300: {via:.2f} ms/step")
    print(f"inprocess_step_300: {direct:.2f} ms/step")
    print(f"controller_overhead_300: {via - direct:.2f} ms/step")
    print(f"sim_process_rss: {rss:.0f} MB")


def bench_alfred(n=42):
    """Episodes per minute: generating the embedded benchmark, and replaying expert plans (ALFRED's
    valid_seen when it is in DATA, house/config.py's data_root(), else the generated episodes)."""
    from house import alfred, config, episode, tasks
    t = time.perf_counter()
    records = tasks.generate(n, "train", 0)
    print(f"generate_episodes: {60 * len(records) / (time.perf_counter() - t):.0f} episodes/min")
    valid_seen = config.data_root() / "alfred" / "valid_seen.jsonl.gz"
    if valid_seen.exists():
        episodes, _ = alfred.load_episodes(valid_seen, quiet=True)
        episodes, source = alfred.fixed_sample(episodes, n, 0), "valid_seen"
    else:
        episodes = [alfred.episode_from_record(r, f"generated:{i}") for i, r in enumerate(records)]
        source = "generated"
    t = time.perf_counter()
    episode.replay_expert(episodes, log=None)
    print(f"replay_episodes_{source}: {60 * len(episodes) / (time.perf_counter() - t):.0f} episodes/min")


# Instructions of the kind the agent parses (written for this benchmark, ALFRED-like).
LANG_SENTENCES = [
    "Turn left and walk to the counter to the right of the stove.",
    "Pick up the red apple on the counter.",
    "Turn around, go forward two steps, then turn right to face the fridge.",
    "Open the microwave, put the mug inside and close it.",
    "Put the knife in the sink to the left of the faucet.",
    "Walk across the room to the small wooden desk under the window.",
    "Pick up the yellow pencil next to the laptop on the desk.",
    "Turn on the lamp.",
]


def bench_lang(ckpt=None, n=40):
    """Milliseconds to parse one sentence on one thread (the agent parses one sentence per sub-goal),
    and seconds per JointBERT training step at batch 32 (train.py lang's default)."""
    import torch
    import models
    threads = torch.get_num_threads()   # torch's default, what train.py lang uses
    torch.set_num_threads(1)
    if ckpt and Path(ckpt).exists():
        model, tokenizer = models.load_joint_bert(ckpt)
    else:  # freshly initialised heads cost the same as trained ones
        model = models.pretrained_joint_bert(models.JointBertConfig()).eval()
        tokenizer = models.WordPieceTokenizer.from_file(models.minilm_dir() / "vocab.txt")
    times = []
    for i in range(n + 5):
        t = time.perf_counter()
        models.parse(model, tokenizer, [LANG_SENTENCES[i % len(LANG_SENTENCES)]])
        times.append(time.perf_counter() - t)
    print(f"parse_one_sentence: {1000 * sorted(times[5:])[n // 2]:.1f} ms (median of {n}, 1 thread)")
    torch.set_num_threads(threads)
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    words = [s.replace(",", "").replace(".", "").split() for s in LANG_SENTENCES] * 4   # 32 sentences
    batch = models.encode_words(tokenizer, words, model.cfg.max_len)
    slots = torch.where(batch.word_mask, 0, -100)
    times = []
    for _ in range(6):
        t = time.perf_counter()
        intent, slot = model(batch.input_ids, batch.attention_mask, batch.word_starts)
        loss = models.joint_loss(intent, slot, torch.zeros(len(words), dtype=torch.long), slots)
        opt.zero_grad()
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - t)
    step = sorted(times[1:])[2]
    print(f"lang_train_step: {step:.2f} s per batch of 32 ({torch.get_num_threads()} threads); "
          f"10 epochs of MoViLan train (290 steps) ~ {290 * step / 60:.1f} min")


def bench_map(ckpt, n=20):
    """ms per 4-view panorama (300x300, horizon 30) for the BEV projection, for the GCN, and for a
    persistent-map update + window, on one thread (views rendered beforehand, not timed)."""
    import numpy as np
    import torch
    import mapping
    from house import maps
    from models import DenseGCN, DenseGCNConfig, load_gcn
    torch.set_num_threads(1)
    gcn = load_gcn(ckpt) if Path(ckpt).exists() else DenseGCN(DenseGCNConfig()).eval()
    cfg = mapping.MappingConfig(size=gcn.cfg.size)
    house = sim.alfred_house("FloorPlan201")
    rng = np.random.default_rng(0)
    poses = [(*house.reachable[rng.integers(len(house.reachable))], 90.0 * rng.integers(4)) for _ in range(n)]
    panoramas = [maps.panorama(house, pose, 30.0) for pose in poses]
    mapping.refine_map(gcn, mapping.project_panorama(panoramas[0], "Sofa", cfg))          # warm up
    t0 = time.perf_counter()
    projections = [mapping.project_panorama(views, "Sofa", cfg) for views in panoramas]
    t1 = time.perf_counter()
    for p in projections:
        mapping.refine_map(gcn, p)
    t2 = time.perf_counter()
    sparse = (t2 - t1) / n
    with torch.no_grad():   # the paper's dense (A + I) H, the reference the cross convolution equals
        for p in projections[:5]:
            gcn(torch.from_numpy(mapping.gcn_features(p))[None], dense=True)
    dense = (time.perf_counter() - t2) / 5
    t2 = time.perf_counter()
    amap = mapping.new_map(cfg)
    for views in panoramas[:5]:
        for v in views:
            amap = mapping.update_map(amap, v, mapping.Pose(0, 0, v["theta"], 30.0), cfg)
        mapping.map_window(amap, mapping.Pose(0, 0, 0.0, 30.0), "Sofa", cfg)
    t3 = time.perf_counter()
    print(f"map_projection: {1000 * (t1 - t0) / n:.1f} ms per panorama (4 views of 300x300)")
    print(f"map_gcn: {1000 * sparse:.1f} ms per panorama ({gcn.cfg.layers} layers of {gcn.cfg.hidden}, "
          f"(A + I) H as the cross-shaped convolution); {1000 * dense:.1f} ms with the dense "
          f"{gcn.cfg.size ** 2}x{gcn.cfg.size ** 2} adjacency (the same maps)")
    print(f"map_projection_plus_gcn: {1000 * ((t1 - t0) / n + sparse):.1f} ms per panorama (target <= 5)")
    print(f"map_persistent_update: {1000 * (t3 - t2) / 20:.1f} ms per view (update + window, {cfg.map_size}-cell map)")


def median_ms(n, inputs, f):
    """Median milliseconds of f(i) over n calls after 3 warm-up calls, cycling i over `inputs` inputs."""
    times = []
    for i in range(n + 3):
        t = time.perf_counter()
        f(i % inputs)
        times.append(time.perf_counter() - t)
    return 1000 * sorted(times[3:])[n // 2]


def bench_seg(ckpt=None, n=30):
    """Milliseconds to segment one 300x300 frame on one thread (U-Net classes + instance split, as
    mapping.segment does), and its parts: the backbone alone and the instance split. Frames from
    the unseen rooms; an untrained decoder (same cost) when the checkpoint is absent."""
    import torch
    import models
    import mapping
    from house.samples import perception_frames, segmentation_classes
    torch.set_num_threads(1)
    if ckpt and Path(ckpt).exists():
        model = models.load_segmentation_unet(ckpt)
    else:
        model = models.SegmentationUNet(models.SegmentationUNetConfig(classes=segmentation_classes()[0])).eval()
    frames = list(perception_frames("unseen", 10, 0))
    small = lambda fr: torch.nn.functional.interpolate(torch.from_numpy(fr.rgb).permute(2, 0, 1)[None].float(),
                                                       size=(model.cfg.encoder_size,) * 2, mode="bilinear")
    with torch.no_grad():
        total = median_ms(n, len(frames), lambda i: mapping.segment(model, frames[i].rgb, frames[i].depth))
        enc = median_ms(n, len(frames), lambda i: model.backbone.features(small(frames[i])))
    classes = [model.classify(torch.from_numpy(fr.rgb).permute(2, 0, 1)[None], depth=torch.from_numpy(fr.depth)[None])[0].numpy()
               for fr in frames]
    split = median_ms(n, len(frames), lambda i: mapping.split_instances(classes[i], frames[i].depth,
                                                                        model.cfg.classes, rgb=frames[i].rgb))
    print(f"segment_300x300: {total:.1f} ms per frame (median of {n}, 1 thread; encoder at "
          f"{model.cfg.encoder_size}x{model.cfg.encoder_size})")
    print(f"seg_backbone: {enc:.1f} ms; seg_instance_split: {split:.1f} ms")


def rss_mb():
    """Resident memory of this process (Linux /proc)."""
    return sim_rss_mb("self")


def bench_soak(episodes=1000, every=100, size=300, split="unseen"):
    """Memory over a long evaluation: `episodes` generated episodes (blocks of `every`, block k generated
    with seed k, in ALFRED's unseen rooms) replayed by the expert through the episode wrapper at size x
    size, resident memory printed at the start, after every block and at the end (a leak shows as growth
    from block to block)."""
    from house import alfred, episode, tasks
    t0, done, failed, first = time.perf_counter(), 0, 0, None
    print(f"soak_rss_start: {rss_mb():.0f} MB", flush=True)
    for block in range(-(-episodes // every)):
        n = min(every, episodes - done)
        records = tasks.generate(n, split, block, tasks.GeneratorConfig(size=size))
        for i, r in enumerate(records):
            record = episode.replay_one(alfred.episode_from_record(r, f"generated:{split}:{block}:{i}"), size, size)
            failed += not record["success"]
        done += n
        rss = rss_mb()
        first = rss if first is None else first
        print(f"soak_rss_{done}: {rss:.0f} MB ({done} episodes, {len(records)} generated, {failed} failed "
              f"in all, {time.perf_counter() - t0:.0f} s)", flush=True)
    print(f"soak_rss_end: {rss:.0f} MB")
    print(f"soak_rss_growth_after_first_block: {100 * (rss - first) / first:+.1f}% (target: within 20%)")
    print(f"soak_seconds: {time.perf_counter() - t0:.0f} s for {done} episodes")


def bench_agent(n_episodes=2, seed=0):
    """Agent compute per step (MoViLan.act: dead reckoning, map update, object memory, planning), the
    simulator excluded, on generated dev-room episodes with the ground-truth segmentation (+GTSeg) and,
    when checkpoints/seg.pt exists, the learned one. Behaviours from the expert's plan (the language
    module runs once per episode, timed by bench.py lang)."""
    import torch
    import eval as E
    from house import alfred, tasks
    torch.set_num_threads(1)
    episodes = [alfred.episode_from_record(r, "bench") for r in tasks.generate(n_episodes, "dev", seed)]
    rows = ["MoViLan + GTSeg"] + (["MoViLan"] if (E.CHECKPOINTS / "seg.pt").exists() else [])
    for row in rows:
        agent, flags = E.load_agent(row, "expert")
        times = []
        act = agent.act

        def timed(view, memory):
            t0 = time.perf_counter()
            out = act(view, memory)
            times.append(time.perf_counter() - t0)
            return out
        agent.act = timed
        for episode in episodes:
            E.run_episode(agent, flags, episode, episode.annotations[0], "expert", max_steps=200)
        times = np.array(times) * 1000
        print(f"agent {row}: {np.mean(times):.1f} ms/step mean, {np.median(times):.1f} median, "
              f"{np.percentile(times, 95):.1f} p95 over {len(times)} steps (one thread, simulator excluded)")


def bench_ground(ckpt=None, n=30):
    """Milliseconds of LingUNet for one 300x300 frame on one thread, on top of the backbone pass it
    shares with segmentation (the class shares of the segmentation's map when LingUNet reads them,
    kernels, decoder, softmax over the frame's pixels, mass per instance), and of the backbone pass itself. Expressions from unseen-room frames; an untrained LingUNet (same
    cost) when the checkpoint is absent."""
    import torch
    import models
    import movilan
    from house import grounding_data
    torch.set_num_threads(1)
    backbone = models.load_efficientnet_lite0(models.EfficientNetLite0()).eval()
    if ckpt and Path(ckpt).exists():
        model = movilan.load_grounding(ckpt, backbone)
    else:
        model = movilan.GroundingModel(backbone, models.LingUNet(models.LingUNetConfig()).eval())
    lingunet = model.lingunet
    examples = [e for e in grounding_data.examples("unseen", 40, 0) if len(e.candidates) > 1][:10]
    x = [torch.from_numpy(e.rgb).permute(2, 0, 1)[None] for e in examples]
    with torch.no_grad():
        feats = [models.backbone_features(backbone, xi, lingunet.cfg.encoder_size) for xi in x]
        # the segmentation's class map, which the agent computes for every frame anyway
        classes = [model.segmenter.classify(xi, depth=torch.from_numpy(e.depth)[None])[0]
                   if model.segmenter is not None else None for xi, e in zip(x, examples)]

    def ground(i):
        e = examples[i]
        movilan.ground(model, e.rgb, list(zip(e.words, e.slots)), e.instances, e.instance_types,
                       [e.instance_types[e.target]], features=feats[i], classes=classes[i])

    with torch.no_grad():
        lu = median_ms(n, len(examples), ground)
        enc = median_ms(n, len(examples),
                        lambda i: models.backbone_features(backbone, x[i], lingunet.cfg.encoder_size))
    print(f"lingunet_ground_300x300: {lu:.1f} ms per frame on top of the backbone (median of {n}, 1 thread)")
    print(f"ground_backbone: {enc:.1f} ms (the pass shared with segmentation, encoder at "
          f"{lingunet.cfg.encoder_size}x{lingunet.cfg.encoder_size})")


def host_line(n=1024):
    """What the per-core figures depend on: the CPU, the vector instructions PyTorch uses on it and
    a 1-thread float32 matmul rate. Machines of one kind differ, and one machine differs from minute to
    minute (the same commit took 51 to 81 ms per agent step), so a figure is comparable only beside
    this line."""
    import platform
    import torch
    threads = torch.get_num_threads()    # restored after: bench.py lang times training on torch's default
    torch.set_num_threads(1)
    cpuinfo = Path("/proc/cpuinfo").read_text().splitlines() if Path("/proc/cpuinfo").exists() else []
    model = next((line.split(":", 1)[1].strip() for line in cpuinfo if line.startswith("model name")),
                 platform.processor() or "unknown CPU")
    a, b = torch.randn(n, n), torch.randn(n, n)
    seconds = median_ms(5, 1, lambda i: a @ b) / 1000
    torch.set_num_threads(threads)
    return (f"host: {model}, torch CPU capability {torch.backends.cpu.get_cpu_capability()}, "
            f"1-thread sgemm {2 * n ** 3 / seconds / 1e9:.0f} GFLOPS")


def main(argv=None):
    parser = argparse.ArgumentParser(description="Speed figures of movilan-pytorch (one line per figure).")
    parser.add_argument("what", choices=["sim", "alfred", "lang", "map", "seg", "soak", "agent", "ground"], help="which component to time")
    parser.add_argument("--ckpt", default=str(Path(__file__).resolve().parent / "checkpoints" / "lang.pt"),
                        help="lang: checkpoint to parse with (default: %(default)s; untrained heads if absent)")
    parser.add_argument("--gcn", default=str(Path(__file__).resolve().parent / "checkpoints" / "gcn.pt"),
                        help="map: GCN checkpoint (default: %(default)s; untrained if absent)")
    parser.add_argument("--seg-ckpt", default=str(Path(__file__).resolve().parent / "checkpoints" / "seg.pt"),
                        help="seg: U-Net checkpoint (default: %(default)s; an untrained decoder if absent)")
    parser.add_argument("--look", choices=["plain", "varied"], default=DEFAULT_LOOK,
                        help="sim: the house's look (default: %(default)s)")
    parser.add_argument("--episodes", type=positive_int, default=1000, help="soak: episodes (default: %(default)s)")
    parser.add_argument("--every", type=positive_int, default=100,
                        help="soak: print memory after this many episodes (default: %(default)s)")
    parser.add_argument("--size", type=positive_int, default=300, help="soak: frame size (default: %(default)s)")
    add_debug_flag(parser)
    parser.add_argument("--lingunet-ckpt", default=str(Path(__file__).resolve().parent / "checkpoints" / "lingunet.pt"),
                        help="ground: LingUNet checkpoint (default: %(default)s; untrained if absent)")
    args = parser.parse_args(argv)
    if args.what in ("lang", "map", "seg", "agent", "ground"):
        print(host_line(), flush=True)
    if args.what == "soak":
        bench_soak(args.episodes, args.every, args.size)
    elif args.what == "sim":
        bench_sim(args.look)
    elif args.what == "alfred":
        bench_alfred()
    elif args.what == "map":
        bench_map(args.gcn)
    elif args.what == "seg":
        bench_seg(args.seg_ckpt)
    elif args.what == "agent":
        bench_agent()
    elif args.what == "ground":
        bench_ground(args.lingunet_ckpt)
    else:
        bench_lang(args.ckpt)


if __name__ == "__main__":
    sys.exit(cli_errors(main)())
