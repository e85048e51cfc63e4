"""PyTorch reference of ql-models' tiny Stage I model, for `cargo xtask bench models`.

The same architecture and shapes as `AnchorModelConfig::tiny`: a Michelangelo-style point
encoder (Fourier features with 8 frequencies plus normals, 256 learned latents of width 256,
one cross-attention, 2 self-attention blocks) and a 2-4-2 hourglass of width 256 (4 heads,
feed-forward 1024, shortening by 3, RoPE theta 1e6, residual cross-attention in every block),
vocabulary 3076. Training: batch 4 x 512 tokens, 2048 points per cloud, AdamW (0.9 / 0.95,
weight decay 1e-4), gradient-norm clipping. Decoding: a full forward pass over the prefix per
token (no cache), batch 1. Prints one JSON line.
"""

import json
import math
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

torch.set_num_threads(int(sys.argv[1]) if len(sys.argv) > 1 else 2)
torch.manual_seed(0)

V, W, H, FF, NF = 3076, 256, 4, 1024, 8
B, T, N, M = 4, 512, 2048, 256


def fourier(x):
    freqs = (2.0 ** torch.arange(NF, dtype=torch.float32)) * math.pi
    a = (x[..., None] * freqs).flatten(-2)
    return torch.cat([x, a.sin(), a.cos()], -1)


def rope_tables(n, dh, theta=1e6):
    i = torch.arange(dh // 2, dtype=torch.float64)
    freq = theta ** (-2 * i / dh)
    ang = torch.arange(n, dtype=torch.float64)[:, None] * freq
    ang = torch.cat([ang, ang], -1)
    return ang.cos().float(), ang.sin().float()


def rope(x, cos, sin):
    h = x.shape[-1] // 2
    rot = torch.cat([-x[..., h:], x[..., :h]], -1)
    return x * cos + rot * sin


class Attn(nn.Module):
    def __init__(self, d, dc):
        super().__init__()
        self.q, self.k, self.v, self.o = nn.Linear(d, d), nn.Linear(dc, d), nn.Linear(dc, d), nn.Linear(d, d)

    def split(self, x):
        b, t, d = x.shape
        return x.view(b, t, H, d // H).transpose(1, 2)

    def forward(self, x, ctx=None, tables=None, causal=False):
        src = x if ctx is None else ctx
        q, k, v = self.split(self.q(x)), self.split(self.k(src)), self.split(self.v(src))
        if tables is not None:
            q, k = rope(q, *tables), rope(k, *tables)
        y = F.scaled_dot_product_attention(q, k, v, is_causal=causal)
        b, h, t, dh = y.shape
        return self.o(y.transpose(1, 2).reshape(b, t, h * dh))


class Block(nn.Module):
    def __init__(self, cross):
        super().__init__()
        self.n1, self.sa = nn.LayerNorm(W), Attn(W, W)
        self.n2, self.ca = (nn.LayerNorm(W), Attn(W, W)) if cross else (None, None)
        self.n3 = nn.LayerNorm(W)
        self.ff = nn.Sequential(nn.Linear(W, FF), nn.GELU(), nn.Linear(FF, W))

    def forward(self, x, ctx=None, tables=None, causal=False):
        x = x + self.sa(self.n1(x), tables=tables, causal=causal)
        if self.ca is not None:
            x = x + self.ca(self.n2(x), ctx=ctx)
        return x + self.ff(self.n3(x))


class Encoder(nn.Module):
    def __init__(self):
        super().__init__()
        self.inp = nn.Linear(3 + 6 * NF + 3, W)
        self.lat = nn.Parameter(torch.randn(M, W) * 0.02)
        self.nq, self.np, self.ca = nn.LayerNorm(W), nn.LayerNorm(W), Attn(W, W)
        self.nf = nn.LayerNorm(W)
        self.ff = nn.Sequential(nn.Linear(W, FF), nn.GELU(), nn.Linear(FF, W))
        self.blocks = nn.ModuleList([Block(False) for _ in range(2)])
        self.out = nn.LayerNorm(W)

    def forward(self, pts):
        e = self.inp(torch.cat([fourier(pts[..., :3]), pts[..., 3:]], -1))
        q = self.lat.expand(pts.shape[0], -1, -1)
        x = q + self.ca(self.nq(q), ctx=self.np(e))
        x = x + self.ff(self.nf(x))
        for b in self.blocks:
            x = b(x)
        return self.out(x)


class Hourglass(nn.Module):
    def __init__(self):
        super().__init__()
        self.emb = nn.Embedding(V, W)
        self.pre = nn.ModuleList([Block(True) for _ in range(2)])
        self.short = nn.ModuleList([Block(True) for _ in range(4)])
        self.post = nn.ModuleList([Block(True) for _ in range(2)])
        self.shorten, self.up = nn.Linear(3 * W, W), nn.Linear(W, 3 * W)
        self.norm, self.head = nn.LayerNorm(W), nn.Linear(W, V)

    def forward(self, tok, ctx):
        b, t = tok.shape
        p = -(-t // 3) * 3
        x = self.emb(tok)
        if p > t:
            x = torch.cat([x, x.new_zeros(b, p - t, W)], 1)
        full, short = rope_tables(p, W // H), rope_tables(p // 3, W // H)
        for blk in self.pre:
            x = blk(x, ctx, full, True)
        res = x
        s = torch.cat([x.new_zeros(b, 2, W), x[:, : p - 2]], 1).reshape(b, p // 3, 3 * W)
        s = self.shorten(s)
        for blk in self.short:
            s = blk(s, ctx, short, True)
        x = self.up(s).reshape(b, p, W) + res
        for blk in self.post:
            x = blk(x, ctx, full, True)
        return self.head(self.norm(x))[:, :t]


enc, dec = Encoder(), Hourglass()
params = list(enc.parameters()) + list(dec.parameters())
opt = torch.optim.AdamW(params, lr=1e-4, betas=(0.9, 0.95), weight_decay=1e-4)
pts = torch.rand(B, N, 6) * 2 - 1
seq = torch.randint(0, 3072, (B, T + 1))


def step():
    logits = dec(seq[:, :-1], enc(pts))
    loss = F.cross_entropy(logits.reshape(-1, V), seq[:, 1:].reshape(-1))
    opt.zero_grad()
    loss.backward()
    for p in params:
        torch.nn.utils.clip_grad_norm_([p], 1.0)
    opt.step()
    return loss.item()


t0 = time.perf_counter()
step()
warm = time.perf_counter() - t0
steps = 3
t0 = time.perf_counter()
for _ in range(steps):
    loss = step()
train_s = (time.perf_counter() - t0) / steps

with torch.no_grad():
    ctx = enc(pts[:1])
    prefix = seq[:1, :1]
    n_dec = 128
    t0 = time.perf_counter()
    for i in range(n_dec):
        logits = dec(prefix, ctx)[:, -1]
        _ = logits.numpy()
        prefix = torch.cat([prefix, seq[:1, i + 1 : i + 2]], 1)
    uncached = n_dec / (time.perf_counter() - t0)

print(json.dumps({
    "backend": "pytorch",
    "torch": torch.__version__,
    "threads": torch.get_num_threads(),
    "params": sum(p.numel() for p in params),
    "warmup_step_s": warm,
    "train_step_s": train_s,
    "train_tokens_per_s": B * T / train_s,
    "last_loss": loss,
    "decode_uncached_tokens_per_s": uncached,
}))
