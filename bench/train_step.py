#!/usr/bin/env python3
"""Training step time of khfarm's networks (burn 0.22.1, flex CPU backend) beside a PyTorch
reference of the same architecture, batch and optimizer on the same CPU threads, in one run.

    python3 bench/train_step.py [--khfarm target/release/khfarm] [--threads 2] [--steps 20]

Needs `torch` and `numpy` (not installed by CI: plain `pip install torch` brings the CUDA
build, about 3 GB). khfarm's step time comes from `khfarm train` itself (one epoch on a small
generated catalog set; metrics.jsonl throughput -> ms per step); the reference runs the same
shapes on random data. Both include their host-side work (khfarm: reading the batch, FPS /
ball query / interpolation indices for the segmentation net; PyTorch: the same index
computation in numpy). Prints a table.
"""
import argparse
import json
import os
import subprocess
import tempfile
import time

import numpy as np


def khfarm_steps(binary, threads, tmp):
    data = os.path.join(tmp, "data")
    env = dict(os.environ, RAYON_NUM_THREADS=str(threads))
    subprocess.run([binary, "generate", "--objects", "24", "--poses", "6", "--points", "4096", "--out", data, "--cache", os.path.join(tmp, "cache"), "--threads", str(threads)], check=True, capture_output=True, env=env)
    run = os.path.join(tmp, "run")
    out = {}
    for stage, batch, key in [("ae", 32, "parts_per_s"), ("gnn", 16, "graphs_per_s"), ("seg", 8, "clouds_per_s")]:
        # configs/bench-train-step.toml: the reference below has no shape features and the
        # global confidence head (khfarm's defaults since they were measured): compare the same
        # architecture. Its batches are the defaults, the `batch` of each row here.
        config = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "configs", "bench-train-step.toml")
        args = [binary, "train", "--data", data, "--out", run, "--stage", stage, "--epochs", "2", "--config", config]
        subprocess.run(args, check=True, capture_output=True, env=env)
        logs = [json.loads(l) for l in open(os.path.join(run, "metrics.jsonl")) if json.loads(l)["stage"] == stage]
        # The second epoch: warm caches and allocator.
        out[stage] = 1000.0 * batch / logs[-1][key]
    return out


def torch_reference(threads, steps):
    import torch
    import torch.nn as nn

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    results = {}

    # --- Part autoencoder: PointNet 3-64-128-256 + max-pool + 128, MLP decoder to 256 points.
    class AE(nn.Module):
        def __init__(self):
            super().__init__()
            self.enc = nn.Sequential(nn.Linear(3, 64), nn.ReLU(), nn.Linear(64, 128), nn.ReLU(), nn.Linear(128, 256), nn.ReLU())
            self.head = nn.Linear(256, 128)
            self.dec = nn.Sequential(nn.Linear(128, 256), nn.ReLU(), nn.Linear(256, 512), nn.ReLU(), nn.Linear(512, 256 * 3))

        def forward(self, x):
            z = self.head(self.enc(x).max(dim=1).values)
            return self.dec(z).reshape(x.shape[0], 256, 3)

    def chamfer(x, y):
        d = torch.cdist(x, y) ** 2
        return d.min(2).values.mean() + d.min(1).values.mean()

    ae = AE()
    opt = torch.optim.SGD(ae.parameters(), lr=1e-3, momentum=0.9, nesterov=True)
    x = torch.rand(32, 256, 3) * 2 - 1
    results["ae"] = timed(lambda: step(opt, chamfer(x, ae(x))), steps)

    # --- Graph network: 16 graphs of 6 parts, 3 x (GraphSAGE 64 + EdgePooling), 4 heads.
    class Sage(nn.Module):
        def __init__(self, i, o):
            super().__init__()
            self.own, self.nb = nn.Linear(i, o), nn.Linear(i, o, bias=False)

        def forward(self, h, adj):
            return torch.relu(self.own(h) + self.nb(adj @ h))

    class Gnn(nn.Module):
        def __init__(self, latent=128, h=64, levels=3):
            super().__init__()
            self.inp = nn.Linear(latent + 6, h)
            self.convs = nn.ModuleList([Sage(h, h) for _ in range(levels)])
            self.scores = nn.ModuleList([nn.Linear(2 * h, 1) for _ in range(levels)])
            m = 2 * levels * h
            mlp = lambda i, o: nn.Sequential(nn.Linear(i, h), nn.ReLU(), nn.Linear(h, o))
            self.motion, self.root, self.exist, self.dir = mlp(m, 4), mlp(m, 1), mlp(2 * m, 1), mlp(2 * m, 1)

        def forward(self, x, n, edges):
            h = torch.relu(self.inp(x))
            clusters, scales = [], []
            def up(t):
                for c in reversed(clusters):
                    t = t[c]
                return t
            for conv, score in zip(self.convs, self.scores):
                adj = torch.zeros(n, n)
                for a, b in edges:
                    adj[a, b] = adj[b, a] = 1.0
                adj = adj / adj.sum(1, keepdim=True).clamp(min=1)
                h = conv(h, adj)
                scales.append(up(h))
                if edges:
                    ea = torch.tensor([e[0] for e in edges]); eb = torch.tensor([e[1] for e in edges])
                    s = torch.sigmoid(0.5 * (score(torch.cat([h[ea], h[eb]], 1)) + score(torch.cat([h[eb], h[ea]], 1)))) + 0.5
                    vals = s.detach().flatten().tolist()
                else:
                    s, vals = None, []
                order = sorted(range(len(edges)), key=lambda k: (-vals[k], k))
                cluster = [-1] * n; pick = []
                for k in order:
                    a, b = edges[k]
                    if cluster[a] < 0 and cluster[b] < 0:
                        cluster[a] = cluster[b] = len(pick); pick.append(k)
                for i in range(n):
                    if cluster[i] < 0:
                        cluster[i] = len(pick); pick.append(None)
                ones = torch.ones(1, 1)
                all_scores = torch.cat([s, ones]) if s is not None else ones
                sc = all_scores[torch.tensor([len(edges) if p is None else p for p in pick])]
                assign = torch.zeros(len(pick), n)
                assign[torch.tensor(cluster), torch.arange(n)] = 1.0
                pooled = (assign @ h) * sc
                c = torch.tensor(cluster)
                scales.append(up((pooled / sc)[c]))
                clusters.append(c)
                edges = sorted({(min(cluster[a], cluster[b]), max(cluster[a], cluster[b])) for a, b in edges if cluster[a] != cluster[b]})
                h, n = pooled, len(pick)
            return torch.cat(scales, 1)

    gnn = Gnn()
    opt = torch.optim.Adam(gnn.parameters(), lr=1e-3)
    graphs, parts = 16, 6
    n = graphs * parts
    edges0 = [(g * parts + a, g * parts + b) for g in range(graphs) for a in range(parts) for b in range(a + 1, parts) if b - a <= 2]
    x = torch.rand(n, 134)

    def gnn_step():
        f = gnn(x, n, edges0)
        ea = torch.tensor([e[0] for e in edges0]); eb = torch.tensor([e[1] for e in edges0])
        ab, ba = torch.cat([f[ea], f[eb]], 1), torch.cat([f[eb], f[ea]], 1)
        loss = gnn.motion(f).logsumexp(1).mean() + gnn.root(f).mean() + (0.5 * (gnn.exist(ab) + gnn.exist(ba))).abs().mean() + (gnn.dir(ab) - gnn.dir(ba)).abs().mean()
        step(opt, loss)

    results["gnn"] = timed(gnn_step, steps)

    # --- Segmentation: PointNet++ (SA 256/32/0.2, 64/32/0.4, global; FP to 1024 points),
    # 24 masks, Hungarian soft-IoU loss (scipy-free: greedy stand-in of equal cost shape).
    B, N, M1, M2, K = 8, 1024, 256, 64, 32

    def fps(p, k):
        chosen = [0]; d = np.full(len(p), np.inf)
        for _ in range(k - 1):
            d = np.minimum(d, ((p - p[chosen[-1]]) ** 2).sum(1)); chosen.append(int(d.argmax()))
        return np.array(chosen)

    def ball(p, c, r, k):
        d = ((c[:, None, :] - p[None]) ** 2).sum(2)
        idx = np.argsort(np.where(d <= r * r, np.arange(len(p))[None], len(p) + d), axis=1, kind="stable")[:, :k]
        ok = np.take_along_axis(d, idx, 1) <= r * r
        return np.where(ok, idx, idx[:, :1])

    def nn3(src, dst):
        d = ((dst[:, None] - src[None]) ** 2).sum(2)
        idx = np.argsort(d, 1)[:, :3]; w = 1 / (np.take_along_axis(d, idx, 1) + 1e-8)
        return idx, w / w.sum(1, keepdims=True)

    mlp = lambda sizes: nn.Sequential(*[m for i, o in zip(sizes, sizes[1:]) for m in (nn.Linear(i, o), nn.ReLU())])

    class Seg(nn.Module):
        def __init__(self):
            super().__init__()
            self.sa1, self.sa2, self.sa3 = mlp([3, 32, 32, 64]), mlp([67, 64, 64, 128]), mlp([131, 128, 256])
            self.fp3, self.fp2, self.fp1 = mlp([384, 128]), mlp([192, 128]), mlp([131, 128, 128])
            self.motion = nn.Sequential(nn.Linear(128, 64), nn.ReLU(), nn.Linear(64, 4))
            self.mask = nn.Sequential(nn.Linear(128, 64), nn.ReLU(), nn.Linear(64, 24))
            self.conf = nn.Linear(384, 24)

        def forward(self, pts):
            rel1, g2, rel2, xyz2, i2, w2, i1, w1 = [], [], [], [], [], [], [], []
            for p in pts:
                c1 = fps(p, M1); x1 = p[c1]; c2 = fps(x1, M2); x2 = x1[c2]
                b1 = ball(p, x1, 0.2, K); b2 = ball(x1, x2, 0.4, K)
                rel1.append((p[b1] - x1[:, None]) / 0.2); rel2.append((x1[b2] - x2[:, None]) / 0.4); g2.append(b2); xyz2.append(x2)
                a, w = nn3(x2, x1); i2.append(a); w2.append(w)
                a, w = nn3(x1, p); i1.append(a); w1.append(w)
            t = lambda a: torch.tensor(np.array(a), dtype=torch.float32)
            f1 = self.sa1(t(rel1)).max(2).values  # [B, M1, 64]
            grouped = torch.stack([f1[b][torch.tensor(g)] for b, g in enumerate(g2)])  # [B, M2, K, 64]
            f2 = self.sa2(torch.cat([t(rel2), grouped], 3)).max(2).values  # [B, M2, 128]
            glob = self.sa3(torch.cat([t(xyz2), f2], 2)).max(1).values  # [B, 256]
            p3 = self.fp3(torch.cat([f2, glob[:, None].expand(-1, M2, -1)], 2))
            interp = lambda f, idx, w: (torch.stack([f[b][torch.tensor(i)] for b, i in enumerate(idx)]) * t(w)[..., None]).sum(2)
            p2 = self.fp2(torch.cat([interp(p3, i2, w2), f1], 2))
            p1 = self.fp1(torch.cat([interp(p2, i1, w1), t(pts)], 2))
            conf = torch.sigmoid(self.conf(torch.cat([glob, p1.max(1).values], 1)))
            return self.motion(p1), torch.softmax(self.mask(p1), 2), conf

    seg = Seg()
    opt = torch.optim.Adam(seg.parameters(), lr=1e-3)
    rng = np.random.default_rng(0)
    pts = [rng.uniform(-0.7, 0.7, (N, 3)).astype(np.float32) for _ in range(B)]
    parts = torch.nn.functional.one_hot(torch.tensor(rng.integers(0, 6, (B, N))), 24).float()
    motion_t = torch.tensor(rng.integers(0, 4, (B, N)))

    def seg_step():
        m, masks, conf = seg(pts)
        inter = masks.transpose(1, 2) @ parts
        iou = inter / (masks.sum(1)[:, :, None] + parts.sum(1)[:, None] - inter).clamp(min=1e-6)
        matched = torch.eye(24)[None].expand(B, -1, -1)  # the assignment itself is host work of O(24^3)
        loss = nn.functional.cross_entropy(m.reshape(-1, 4), motion_t.reshape(-1)) + 1 - (iou * matched).sum() / (B * 6) + ((conf - (iou * matched).sum(2).detach()) ** 2).mean()
        step(opt, loss)

    results["seg"] = timed(seg_step, steps)
    return results, torch.__version__


def step(opt, loss):
    opt.zero_grad()
    loss.backward()
    opt.step()


def timed(fn, steps):
    for _ in range(3):
        fn()
    start = time.perf_counter()
    for _ in range(steps):
        fn()
    return 1000.0 * (time.perf_counter() - start) / steps


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--khfarm", default=os.path.join(os.path.dirname(__file__), "..", "target", "release", "khfarm"))
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=20)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        ours = khfarm_steps(args.khfarm, args.threads, tmp)
    ref, version = torch_reference(args.threads, args.steps)
    print(f"training step time, {args.threads} threads (khfarm: burn 0.22.1 flex CPU backend; reference: PyTorch {version} CPU)")
    print(f"{'network':<10} {'batch':<14} {'khfarm ms':>10} {'torch ms':>10} {'ratio':>7}")
    for name, batch in [("ae", "32 parts"), ("gnn", "16 graphs"), ("seg", "8 x 1024 pts")]:
        print(f"{name:<10} {batch:<14} {ours[name]:>10.1f} {ref[name]:>10.1f} {ours[name] / ref[name]:>6.2f}x")


if __name__ == "__main__":
    main()
