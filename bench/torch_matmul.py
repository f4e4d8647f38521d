"""The reference side of `ata-worker bench matmul`: each matrix product of
one training step, timed in PyTorch on the same shapes and operand layouts
(a transposed operand is the transposed view of a row-major matrix).

Usage: torch_matmul.py --products '<JSON list>' [--iters 50] [--threads 1]
Prints a JSON list: seconds per call of each product, in the given order.
"""

import argparse
import json
import time

import torch


def operand(batch, rows, cols, transposed):
    if transposed:
        x = torch.rand(batch, cols, rows) - 0.5
        x = x.transpose(1, 2)
    else:
        x = torch.rand(batch, rows, cols) - 0.5
    return x[0] if batch == 1 else x


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--products", required=True)
    ap.add_argument("--iters", type=int, default=50)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    seconds = []
    for p in json.loads(a.products):
        lhs = operand(p["batch"], p["m"], p["k"], p["lhs_t"])
        rhs = operand(p["batch"], p["k"], p["n"], p["rhs_t"])
        for _ in range(3):
            torch.matmul(lhs, rhs)
        start = time.perf_counter()
        for _ in range(a.iters):
            torch.matmul(lhs, rhs)
        seconds.append((time.perf_counter() - start) / a.iters)
    print(json.dumps(seconds))


if __name__ == "__main__":
    main()
