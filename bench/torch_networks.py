#!/usr/bin/env python3
"""PyTorch timings of the same two networks and shapes as bench/networks.cpp, for a
side-by-side comparison on one machine (issue 3):

    python3 bench/torch_networks.py [--threads N] [--repeat R]

kpn_forward (1, 3, 416, 416), cullnet_forward (1 and 6, 4, 112, 112), kpn_train_step
(1, 3, 416, 416), cullnet_train_step (8, 4, 112, 112), width 1.0, random weights;
and at the widths trained on 2 cores kpn_train_update (8, 3, 160, 160) at width 0.125 and
(8, 3, 320, 320) at 0.25 (Adam), cullnet_train_update (32, 4, 112, 112) at 0.125 (SGD):
a train step plus the optimiser's update;
forward in eval mode under no_grad, a train step = train-mode forward + backward of
sum(r * y) (no optimiser update), as in the C++ benchmark. The networks are the ones
tests/models/make_golden.py checks our implementation against. Prints the median wall
time and process CPU time (all threads) of R runs after one warm-up, and the peak RSS
(ru_maxrss) so far. On a loaded machine compare CPU times at --threads 1.
"""
import argparse
import os
import re
import resource
import statistics
import sys
import time

import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests",
                                "models"))
from make_golden import CullNetTorch, DarknetFromCfg, yolov3_sections  # noqa: E402


def timed(fn, repeat):
    """Median wall time and median process CPU time (all threads) of `repeat` runs."""
    fn()  # warm-up: allocations, first touch of pages
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=os.cpu_count())
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--filter", default="",
                    help="regular expression: run only the cases whose name it matches "
                         "(as bench_networks --benchmark_filter)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    kpn = DarknetFromCfg(yolov3_sections(20), 1.0, 20)  # n = 9, c = 1
    cullnet = CullNetTorch(1.0, 4, 32)

    def forward(net, shape):
        x = torch.rand(shape)

        def run():
            net.eval()
            with torch.no_grad():
                net(x)
        return run

    def train_step(net, shape):
        x = torch.rand(shape)
        net.train()
        rs = [torch.rand(o.shape) for o in net(x)]

        def run():
            net.train()
            net.zero_grad()
            loss = sum((r * o).sum() for r, o in zip(rs, net(x)))
            loss.backward()
        return run

    def train_update(net, shape, optimiser):
        """A train step and the optimiser's update, as bench_networks' *_train_update."""
        x = torch.rand(shape)
        net.train()
        out = net(x)
        rs = [torch.rand(o.shape) for o in (out if isinstance(out, (list, tuple)) else [out])]
        opt = optimiser(net.parameters())

        def run():
            net.train()
            opt.zero_grad()
            y = net(x)
            ys = y if isinstance(y, (list, tuple)) else [y]
            loss = sum((r * o).sum() for r, o in zip(rs, ys))
            loss.backward()
            opt.step()
        return run

    def adam(params):  # train-kpn's default
        return torch.optim.Adam(params, lr=1e-6, weight_decay=5e-4)

    def sgd(params):  # train-cull's default
        return torch.optim.SGD(params, lr=1e-6, momentum=0.9, weight_decay=5e-4)

    def small_kpn(width):
        return DarknetFromCfg(yolov3_sections(20), width, 20)

    cases = [("kpn_forward", forward(kpn, (1, 3, 416, 416))),
             ("cullnet_forward/1", forward(cullnet, (1, 4, 112, 112))),
             ("cullnet_forward/6", forward(cullnet, (6, 4, 112, 112))),
             ("kpn_train_step", train_step(kpn, (1, 3, 416, 416))),
             ("cullnet_train_step", train_step(cullnet, (8, 4, 112, 112))),
             # The widths trained on 2 cores (bench_networks' r:1 and r:2 rows).
             ("kpn_train_update/w_milli:125/s:160/b:8",
              lambda: train_update(small_kpn(0.125), (8, 3, 160, 160), adam)),
             ("kpn_train_update/w_milli:250/s:320/b:8",
              lambda: train_update(small_kpn(0.25), (8, 3, 320, 320), adam)),
             ("cullnet_train_update/w_milli:125/s:112/b:32",
              lambda: train_update(CullNetTorch(0.125, 4, 32), (32, 4, 112, 112), sgd))]
    print("torch %s, %d threads" % (torch.__version__, args.threads))
    for name, fn in cases:
        if not re.search(args.filter, name):
            continue
        if name.startswith(("kpn_train_update", "cullnet_train_update")):
            fn = fn()  # built only when asked for
        t, c = timed(fn, args.repeat)
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        print("%-20s %10.1f ms wall %10.1f ms cpu   peak_rss %.0f MiB" %
              (name, t * 1e3, c * 1e3, rss))


if __name__ == "__main__":
    main()
