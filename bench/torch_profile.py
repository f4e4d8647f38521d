"""Where PyTorch's training step of bench/torch_bc.py's model goes: the
reference side of `ata-worker bench train`, under `torch.profiler`, one
table of operators by their own CPU time (docs/policy.md, "Numerics 2",
compares it with a `perf` profile of burn's step).

Usage: torch_profile.py --config '<ModelConfig JSON>' [--batch 32] [--steps 50] [--threads 1]
(the JSON as `ata-worker bench train` passes it to torch_bc.py).
"""

import argparse
import json

import torch
from torch.profiler import ProfilerActivity, profile

import torch_bc


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", required=True)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    c = json.loads(a.config)
    t, b, d = c["window"], a.batch, c["embed"]
    model = torch_bc.Policy(c)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4, weight_decay=1e-4, eps=1e-5)
    pos = torch.arange(t)[:, None].float()
    freq = torch.pow(10000.0, -2.0 * torch.arange(d // 2).float() / d)
    time_enc = torch.zeros(t, d)
    time_enc[:, 0::2], time_enc[:, 1::2] = torch.sin(pos * freq), torch.cos(pos * freq)
    step_of = torch.arange(t * torch_bc.TOKENS) // torch_bc.TOKENS
    blocked = step_of[None, :] > step_of[:, None]
    ins, pro = torch.randn(b, t, c["instruction_dim"]), torch.randn(b, t, torch_bc.PROPRIO)
    obj, act = torch.randn(b, t, c["object_dim"]), torch.rand(b, t, torch_bc.ACTION) * 2 - 1

    def step():
        loss = torch_bc.nll(*model(ins, pro, obj, time_enc, blocked), act)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 100.0)
        opt.step()

    for _ in range(10):
        step()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(a.steps):
            step()
    total_us = sum(e.self_cpu_time_total for e in prof.key_averages())
    print(f"{a.steps} steps, {total_us / a.steps / 1000:.1f} ms a step")
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=25))
    products = sum(
        e.self_cpu_time_total for e in prof.key_averages() if e.key in ("aten::mm", "aten::addmm", "aten::bmm")
    )
    print(f"matrix products (mm, addmm, bmm): {100 * products / total_us:.1f}% of the step")


if __name__ == "__main__":
    main()
