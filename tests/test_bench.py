"""bench.py's host line, printed before every per-core torch figure."""
import re

import bench


def test_host_line_names_the_cpu_capability_and_a_positive_matmul_rate():
    import torch
    threads = torch.get_num_threads()
    line = bench.host_line(n=256)
    assert torch.get_num_threads() == threads          # the figures after it keep their thread count
    m = re.fullmatch(r"host: (.+), torch CPU capability (\S+), 1-thread sgemm (\d+) GFLOPS", line)
    assert m, line
    assert int(m.group(3)) > 0
