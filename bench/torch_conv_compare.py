#!/usr/bin/env python3
"""Times PyTorch's convolution (torch.nn.functional.conv2d and aten.convolution_backward,
Debian's python3-torch) on the shapes of a bench_conv run and prints both side by side.

    bench_conv --benchmark_format=json --benchmark_out=conv.json
    python3 bench/torch_conv_compare.py conv.json [--threads 2] [--json torch.json]

The shapes (N, Cin, H, W, Cout, k, stride, pad) come from the counters bench_conv writes,
so both always measure the same layers. Effective GFLOP/s = direct-conv FLOPs / time.
Rows are the 'auto' entries of bench_conv (the algorithm it would run); 'ours' is its
wall-time rate (GFLOPs) and, in brackets, the CPU-time estimate (GFLOPs_cpu) that is
robust against other load on a shared machine. The fwd_train rows (bench_conv's training
forward: nothing kept between calls) compare with PyTorch's forward, which keeps nothing
either.
"""
import argparse
import json
import sys
import time

import torch
import torch.nn.functional as F


def flops(s):
    ho = (s["H"] + 2 * s["pad"] - s["k"]) // s["stride"] + 1
    wo = (s["W"] + 2 * s["pad"] - s["k"]) // s["stride"] + 1
    return 2.0 * s["N"] * s["Cout"] * ho * wo * s["Cin"] * s["k"] * s["k"]


def time_call(fn, min_time=0.2):
    fn()  # warm-up
    calls, start = 0, time.perf_counter()
    cpu0 = time.process_time()
    while True:
        fn()
        calls += 1
        elapsed = time.perf_counter() - start
        if elapsed >= min_time and calls >= 2:
            return elapsed / calls, (time.process_time() - cpu0) / calls


def torch_rates(s, threads, min_time):
    x = torch.randn(s["N"], s["Cin"], s["H"], s["W"])
    w = torch.randn(s["Cout"], s["Cin"], s["k"], s["k"]) * 0.1
    stride, pad = (s["stride"],) * 2, (s["pad"],) * 2
    with torch.no_grad():
        y = F.conv2d(x, w, None, stride, pad)
        dy = torch.randn_like(y)
        fwd = time_call(lambda: F.conv2d(x, w, None, stride, pad), min_time)
        bwd = lambda mask: torch.ops.aten.convolution_backward(
            dy, x, w, None, stride, pad, (1, 1), False, (0, 0), 1, mask)
        bwd_data = time_call(lambda: bwd([True, False, False]), min_time)
        bwd_weights = time_call(lambda: bwd([False, True, False]), min_time)
    f = flops(s)
    # (wall rate, cpu-per-thread rate) in GFLOP/s
    return {p: (f / t[0] / 1e9, f / (t[1] / threads) / 1e9)
            for p, t in (("fwd", fwd), ("bwd_data", bwd_data), ("bwd_weights", bwd_weights),
                         ("fwd_train", fwd))}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bench_json", help="bench_conv --benchmark_format=json output")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--min-time", type=float, default=0.2)
    ap.add_argument("--json", help="also write the torch rates here")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    with open(args.bench_json) as f:
        runs = json.load(f)["benchmarks"]
    ours, shapes = {}, {}
    for r in runs:
        parts = r["name"].split("/")
        if parts[0] != "conv" or parts[4] != "auto":
            continue
        net, layer, pas = parts[1], parts[2], parts[3]
        shapes[(net, layer)] = {k: int(r[k]) for k in ("N", "Cin", "H", "W", "Cout", "k", "stride", "pad", "count")}
        ours[(net, layer, pas)] = (r["GFLOPs"], r.get("GFLOPs_cpu", 0.0), r.get("label", ""))
    if not shapes:
        sys.exit("no conv/.../auto entries in " + args.bench_json)

    out = {}
    print(f"PyTorch {torch.__version__}, {args.threads} threads. GFLOP/s effective: ours [cpu est.] / torch [cpu est.]")
    print(f"{'layer':44s} {'n':>3s} {'pass':12s} {'algo':9s} {'ours':>15s} {'torch':>15s} {'ratio':>6s}")
    totals = {}
    for (net, layer), s in shapes.items():
        rates = torch_rates(s, args.threads, args.min_time)
        out[f"{net}/{layer}"] = rates
        for pas, (tw, tc) in rates.items():
            if (net, layer, pas) not in ours:
                continue
            ow, oc, algo = ours[(net, layer, pas)]
            f = flops(s) * s["count"]
            t = totals.setdefault((net, pas), [0.0, 0.0, 0.0, 0.0])
            t[0] += f / (ow * 1e9)
            t[1] += f / (tw * 1e9)
            t[2] += f / (oc * 1e9) if oc else 0
            t[3] += f / (tc * 1e9)
            print(f"{net + '/' + layer:44s} {s['count']:3d} {pas:12s} {algo:9s} "
                  f"{ow:6.1f} [{oc:6.1f}] {tw:6.1f} [{tc:6.1f}] {ow / tw:6.2f}")
    print("\nWhole network, sum over all layers x count (ms): ours [cpu est.] / torch [cpu est.]")
    for (net, pas), t in sorted(totals.items()):
        print(f"  {net:8s} {pas:12s} {1e3 * t[0]:9.1f} [{1e3 * t[2]:8.1f}]  {1e3 * t[1]:9.1f} [{1e3 * t[3]:8.1f}]")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
