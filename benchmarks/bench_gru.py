"""Forward + backward of a one-layer GRU: torch's nn.GRU vs gnc_meta.guidance.fused_gru.FusedGRU.

    python benchmarks/bench_gru.py [--reps 5] [--threads 1] [--input 50] [--hidden 38]

For T in (20, 60, 200) and B in (30, 160) (the PPO update's chunk lengths and numbers of chunks;
I = 50, H = 38 are the policy trunk's sizes): the loss y.sum() + h_T.sum() of both modules,
with the same weights, on an input that requires grad (as the trunk's does), timed as
forward + backward per call, in one process, alternating the two modules round by round;
the best round of --reps is reported, both as CPU time of this thread (robust on a shared
machine) and wall time, with the ratio nn.GRU / FusedGRU. Then the no-grad T = 1 rollout step,
where FusedGRU calls nn.GRU's own kernel (the ratio shows its wrapper's overhead).
The load average is printed before and after: on a busy machine trust the ratios, not the ms.
Run by hand, not by CI.

Measured on a shared 2-core Xeon (load average 1.4, one thread; CPU ms per call, nn.GRU / Fused):
T = 20: B = 30 2.76 / 0.86 (3.2x), B = 160 5.67 / 3.41 (1.7x); T = 60: 7.57 / 2.11 (3.6x),
16.98 / 10.01 (1.7x); T = 200: 23.69 / 6.70 (3.5x), 62.02 / 37.78 (1.6x).
"""

from __future__ import annotations

import argparse
import os
import time

import torch
from torch import nn

from gnc_meta.guidance import fused_gru


def _clock():
    return time.thread_time(), time.perf_counter()


def time_calls(fn, calls: int) -> tuple[float, float]:
    """(CPU ms, wall ms) per call over `calls` calls."""
    c0, w0 = _clock()
    for _ in range(calls):
        fn()
    c1, w1 = _clock()
    return (c1 - c0) * 1e3 / calls, (w1 - w0) * 1e3 / calls


def train_step(module: nn.Module, x: torch.Tensor, h0: torch.Tensor):
    def step():
        module.zero_grad(set_to_none=True)
        x.grad = None
        y, h_t = module(x, h0)
        (y.sum() + h_t.sum()).backward()
    return step


def rollout_step(module: nn.Module, x: torch.Tensor, h0: torch.Tensor):
    def step():
        with torch.no_grad():
            module(x, h0)
    return step


def compare(make, ref, new, x, h0, reps: int, calls: int) -> tuple[tuple[float, float], tuple[float, float]]:
    f_ref, f_new = make(ref, x, h0), make(new, x, h0)
    f_ref(), f_new()  # warm-up
    best_ref, best_new = (float("inf"),) * 2, (float("inf"),) * 2
    for _ in range(reps):
        r, n = time_calls(f_ref, calls), time_calls(f_new, calls)
        best_ref = tuple(map(min, best_ref, r))
        best_new = tuple(map(min, best_new, n))
    return best_ref, best_new


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--reps", type=int, default=5, help="timed rounds per module and size (best is kept)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--input", type=int, default=50)
    parser.add_argument("--hidden", type=int, default=38)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"load average before: {' '.join(f'{v:.2f}' for v in os.getloadavg())}  "
          f"(cores {os.cpu_count()}, torch threads {torch.get_num_threads()}, torch {torch.__version__})")
    t0 = time.perf_counter()
    ok = fused_gru.available()
    print(f"fused extension available: {ok} (loaded/built in {time.perf_counter() - t0:.1f} s)")
    if not ok:
        print(f"  why: {fused_gru._error or fused_gru.ENV_VAR + '=0'}; FusedGRU is nn.GRU here")

    torch.manual_seed(0)
    ref = nn.GRU(args.input, args.hidden, batch_first=True)
    new = fused_gru.FusedGRU(args.input, args.hidden)
    new.load_state_dict(ref.state_dict())

    print(f"\nforward + backward, I = {args.input}, H = {args.hidden}: ms per call (best of {args.reps} rounds)")
    print(f"{'T':>4} {'B':>4} | {'nn.GRU cpu':>10} {'Fused cpu':>10} {'ratio':>6} | "
          f"{'nn.GRU wall':>11} {'Fused wall':>10} {'ratio':>6}")
    for T in (20, 60, 200):
        for B in (30, 160):
            x = torch.randn(B, T, args.input, requires_grad=True)
            h0 = torch.randn(1, B, args.hidden)
            calls = max(1, int(600 / (T * (1 + B / 60))))
            (rc, rw), (nc, nw) = compare(train_step, ref, new, x, h0, args.reps, calls)
            print(f"{T:>4} {B:>4} | {rc:>10.2f} {nc:>10.2f} {rc / nc:>6.2f} | "
                  f"{rw:>11.2f} {nw:>10.2f} {rw / nw:>6.2f}", flush=True)

    print("\nno-grad rollout step (T = 1; FusedGRU uses nn.GRU's kernel): ms per call")
    for B in (30, 160):
        x, h0 = torch.randn(B, 1, args.input), torch.randn(1, B, args.hidden)
        (rc, rw), (nc, nw) = compare(rollout_step, ref, new, x, h0, args.reps, 200)
        print(f"   1 {B:>4} | {rc:>10.3f} {nc:>10.3f} {rc / nc:>6.2f} | "
              f"{rw:>11.3f} {nw:>10.3f} {rw / nw:>6.2f}", flush=True)
    print(f"\nload average after: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
