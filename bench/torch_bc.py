"""The BC-Transformer of worker/src/policy/model.rs in PyTorch, for
`ata-worker bench train`: the same tokens, attention widths, block-causal
mask, pre-LayerNorm blocks, GMM head and AdamW step, timed on the CPU or,
with --device cuda, on a GPU (synchronised before the clock stops).

Usage: torch_bc.py --config '<ModelConfig JSON>' --batch 32 --steps 200 --threads 1 [--device cuda]
Prints one JSON line: {"samples_per_second": ..., "threads": ..., "torch": ..., "device": ...}.
"""

import argparse
import json
import math
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

TOKENS = 4
PROPRIO = 9
ACTION = 7


class Attention(nn.Module):
    def __init__(self, c):
        super().__init__()
        inner = c["heads"] * c["head_dim"]
        self.q = nn.Linear(c["embed"], inner)
        self.k = nn.Linear(c["embed"], inner)
        self.v = nn.Linear(c["embed"], inner)
        self.o = nn.Linear(inner, c["embed"])
        self.drop = nn.Dropout(c["dropout"])
        self.h, self.hd = c["heads"], c["head_dim"]

    def forward(self, x, blocked):
        b, l, _ = x.shape
        split = lambda t: t.view(b, l, self.h, self.hd).transpose(1, 2)
        q, k, v = split(self.q(x)), split(self.k(x)), split(self.v(x))
        s = q @ k.transpose(2, 3) / math.sqrt(self.hd)
        w = torch.softmax(s.masked_fill(blocked, -1e9), dim=-1)
        ctx = (self.drop(w) @ v).transpose(1, 2).reshape(b, l, self.h * self.hd)
        return self.o(ctx)


class Block(nn.Module):
    def __init__(self, c):
        super().__init__()
        self.n1 = nn.LayerNorm(c["embed"])
        self.attn = Attention(c)
        self.n2 = nn.LayerNorm(c["embed"])
        self.fc1 = nn.Linear(c["embed"], c["mlp"])
        self.fc2 = nn.Linear(c["mlp"], c["embed"])
        self.drop = nn.Dropout(c["dropout"])

    def forward(self, x, blocked):
        x = x + self.drop(self.attn(self.n1(x), blocked))
        return x + self.drop(self.fc2(F.gelu(self.fc1(self.n2(x)))))


class Policy(nn.Module):
    def __init__(self, c):
        super().__init__()
        d = c["embed"]
        self.ins = nn.Linear(c["instruction_dim"], d)
        self.pro = nn.Linear(PROPRIO, d)
        self.obj = nn.Linear(c["object_dim"], d)
        self.action = nn.Parameter(torch.randn(d) * 0.02)
        self.modality = nn.Parameter(torch.randn(TOKENS, d) * 0.02)
        self.blocks = nn.ModuleList([Block(c) for _ in range(c["layers"])])
        self.norm = nn.LayerNorm(d)
        k, t = c["gmm_modes"], c["gmm_trunk"]
        self.t1, self.t2 = nn.Linear(d, t), nn.Linear(t, t)
        self.means, self.scales, self.logits = nn.Linear(t, k * ACTION), nn.Linear(t, k * ACTION), nn.Linear(t, k)
        self.k, self.d = k, d

    def forward(self, ins, pro, obj, time_enc, blocked):
        b, t, _ = pro.shape
        tok = torch.stack([self.ins(ins), self.pro(pro), self.obj(obj), self.action.expand(b, t, self.d)], dim=2)
        x = (tok + self.modality + time_enc[None, :, None, :]).reshape(b, t * TOKENS, self.d)
        for blk in self.blocks:
            x = blk(x, blocked)
        x = self.norm(x).view(b, t, TOKENS, self.d)[:, :, -1]
        h = F.relu(self.t2(F.relu(self.t1(x))))
        means = torch.tanh(self.means(h)).view(b, t, self.k, ACTION)
        stds = (F.softplus(self.scales(h)) + 1e-4).view(b, t, self.k, ACTION)
        return means, stds, self.logits(h)


def nll(means, stds, logits, actions):
    z = (actions[:, :, None, :] - means) / stds
    log_n = (-0.5 * z * z - stds.log() - 0.5 * math.log(2 * math.pi)).sum(-1)
    return -torch.logsumexp(log_n + torch.log_softmax(logits, -1), -1).mean()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", required=True)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--warmup", type=int, default=10)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--device", default="cpu")
    a = ap.parse_args()
    dev = torch.device(a.device)
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    c = json.loads(a.config)
    t, b, d = c["window"], a.batch, c["embed"]
    model = Policy(c).to(dev)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4, weight_decay=1e-4, eps=1e-5)
    pos = torch.arange(t)[:, None].float()
    freq = torch.pow(10000.0, -2.0 * torch.arange(d // 2).float() / d)
    time_enc = torch.zeros(t, d)
    time_enc[:, 0::2], time_enc[:, 1::2] = torch.sin(pos * freq), torch.cos(pos * freq)
    step_of = torch.arange(t * TOKENS) // TOKENS
    blocked = step_of[None, :] > step_of[:, None]
    ins, pro = torch.randn(b, t, c["instruction_dim"]), torch.randn(b, t, PROPRIO)
    obj, act = torch.randn(b, t, c["object_dim"]), torch.rand(b, t, ACTION) * 2 - 1
    time_enc, blocked = time_enc.to(dev), blocked.to(dev)
    ins, pro, obj, act = ins.to(dev), pro.to(dev), obj.to(dev), act.to(dev)

    def step():
        loss = nll(*model(ins, pro, obj, time_enc, blocked), act)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 100.0)
        opt.step()

    for _ in range(a.warmup):
        step()
    sync()
    start = time.perf_counter()
    for _ in range(a.steps):
        step()
    sync()
    secs = time.perf_counter() - start
    name = torch.cuda.get_device_name(dev) if dev.type == "cuda" else "cpu"
    print(json.dumps({"samples_per_second": a.steps * b / secs, "threads": a.threads, "torch": torch.__version__, "device": name}))


if __name__ == "__main__":
    main()
