"""The machine's ceiling: how many GFLOP/s torch's float32 matmul reaches here, at the shapes of
the training's hot paths, on one thread and on all of them.

    python benchmarks/bench_gemm.py [--threads 1 2] [--repeats 40]

A training run's gradient step is almost all matmuls (benchmarks/bench_stacked.py counts its
FLOPs), so its time cannot go below FLOPs / this rate: the floor any batching of seeds or arms
(``train_stacked``) meets. Shapes (rows x inputs x outputs): the thesis network's first dense layer
at batch 256 (256 x 1456 x 1024, the RGB arms of the study) and the patrol network's at batch 128
(a Double DQN forward of 64 transitions: 128 x 728 x 512). Best of 3 timings of ``--repeats``
matmuls each; quote the figures with what ran beside them.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time

import torch

SHAPES = {"thesis fc1, batch 256": (256, 1456, 1024), "patrol fc1, 2 x batch 64": (128, 728, 512)}


def gflops(rows: int, inputs: int, outputs: int, threads: int, repeats: int) -> float:
    torch.set_num_threads(threads)
    a, w = torch.randn(rows, inputs), torch.randn(outputs, inputs)
    out = torch.empty(rows, outputs)
    for _ in range(3):
        torch.mm(a, w.t(), out=out)
    best = float("inf")
    for _ in range(3):
        start = time.perf_counter()
        for _ in range(repeats):
            torch.mm(a, w.t(), out=out)
        best = min(best, (time.perf_counter() - start) / repeats)
    return 2 * rows * inputs * outputs / best / 1e9


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch threads to try")
    parser.add_argument("--repeats", type=int, default=40, help="matmuls a timing")
    args = parser.parse_args(argv)
    print(f"float32 matmul, torch {torch.__version__}, {platform.processor() or platform.machine()}, "
          f"CPU capability {torch.backends.cpu.get_cpu_capability()}")
    print(f"{'shape':<28} | " + " | ".join(f"{t} thread{'s' if t > 1 else ''} GFLOP/s" for t in args.threads))
    for name, shape in SHAPES.items():
        rates = [gflops(*shape, threads, args.repeats) for threads in args.threads]
        print(f"{name:<28} | " + " | ".join(f"{r:>17.1f}" for r in rates))
    print("command: python benchmarks/bench_gemm.py " + " ".join(sys.argv[1:] if argv is None else argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
