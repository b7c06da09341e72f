#!/usr/bin/env python3
"""Time the tactile-bench estimator network in PyTorch on the CPU (optional, not in CI).

Same architecture as estimator/src/net.rs: 1-channel 128x128 input, stem conv k x k stride s
(+ BN + ReLU, optional 2x2/2 max-pool), 4 stages x 2 basic blocks of widths w*(1,2,4,8),
global average pool, fc(8w -> hidden) + ReLU + dropout + fc(hidden -> 2).

    python3 -m venv VENV && VENV/bin/pip install torch     # outside the repository
    VENV/bin/python benches/torch_resnet.py --threads 2 --width 8 --stem-stride 4
    VENV/bin/python benches/torch_resnet.py --threads 2 --paper --json torch-paper.json

(The CPU-only wheel index, --index-url https://download.pytorch.org/whl/cpu, is smaller
where it is reachable.) Prints batch-1 eval forward latency (median ms) and training
images/s (batch 32, Adam), to compare with `tactile-bench bench estimator` (same flags;
`--paper` is the paper's ResNet18: width 64, 7x7 stride-2 stem + 2x2 max-pool). `--json OUT`
also writes `forward_ms` and `train_images_per_s` with the flags and torch's version.
"""
import json
import argparse
import statistics
import time

import torch
import torch.nn as nn


class Block(nn.Module):
    def __init__(self, cin, cout, stride):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.down = None
        if stride != 1 or cin != cout:
            self.down = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x):
        y = torch.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        s = x if self.down is None else self.down(x)
        return torch.relu(y + s)


class Net(nn.Module):
    def __init__(self, width, stem_kernel, stem_stride, stem_pool, hidden, p):
        super().__init__()
        w = [width, 2 * width, 4 * width, 8 * width]
        self.stem = nn.Sequential(
            nn.Conv2d(1, w[0], stem_kernel, stem_stride, stem_kernel // 2, bias=False),
            nn.BatchNorm2d(w[0]),
            nn.ReLU(),
            *( [nn.MaxPool2d(2)] if stem_pool else [] ),
        )
        blocks, cin = [], w[0]
        for i, c in enumerate(w):
            stride = 1 if i == 0 else 2
            blocks += [Block(cin, c, stride), Block(c, c, 1)]
            cin = c
        self.blocks = nn.Sequential(*blocks)
        self.head = nn.Sequential(nn.Linear(w[3], hidden), nn.ReLU(), nn.Dropout(p), nn.Linear(hidden, 2))

    def forward(self, x):
        h = self.blocks(self.stem(x))
        return self.head(h.mean(dim=(2, 3)))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--width", type=int, default=8)
    ap.add_argument("--stem-kernel", type=int, default=7)
    ap.add_argument("--stem-stride", type=int, default=4)
    ap.add_argument("--stem-pool", action="store_true")
    ap.add_argument("--hidden", type=int, default=8192)
    ap.add_argument("--iters", type=int, default=50)
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--paper", action="store_true", help="width 64, 7x7/2 stem + pool (as train --paper)")
    ap.add_argument("--json", help="also write the numbers to this JSON file")
    a = ap.parse_args()
    if a.paper:
        a.width, a.stem_kernel, a.stem_stride, a.stem_pool = 64, 7, 2, True
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    net = Net(a.width, a.stem_kernel, a.stem_stride, a.stem_pool, a.hidden, 0.1)
    x1 = (torch.rand(1, 1, 128, 128) < 0.3).float()
    net.eval()
    with torch.no_grad():
        for _ in range(5):
            net(x1)
        t = []
        for _ in range(a.iters):
            t0 = time.perf_counter()
            net(x1)
            t.append((time.perf_counter() - t0) * 1e3)
    forward_ms = statistics.median(t)
    print(f"torch {torch.__version__}, {a.threads} thread(s): deterministic batch-1 forward {forward_ms:.2f} ms")
    net.train()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3, weight_decay=1e-3)
    xb = (torch.rand(a.batch_size, 1, 128, 128) < 0.3).float()
    yb = torch.zeros(a.batch_size, 2)
    rates = []
    for rep in range(4):
        t0 = time.perf_counter()
        for _ in range(5):
            opt.zero_grad()
            loss = ((net(xb) - yb) ** 2).mean()
            loss.backward()
            opt.step()
        if rep > 0:
            rates.append(5 * a.batch_size / (time.perf_counter() - t0))
    train_rate = statistics.median(rates)
    print(f"training (batch {a.batch_size}): {train_rate:.0f} images/s")
    if a.json:
        report = {
            "torch": torch.__version__,
            "threads": a.threads,
            "net": {"width": a.width, "stem_kernel": a.stem_kernel, "stem_stride": a.stem_stride,
                    "stem_pool": a.stem_pool, "hidden": a.hidden},
            "forward_ms": forward_ms,
            "train_batch_size": a.batch_size,
            "train_images_per_s": train_rate,
        }
        with open(a.json + ".tmp", "w") as f:
            json.dump(report, f, indent=2)
        import os
        os.replace(a.json + ".tmp", a.json)


if __name__ == "__main__":
    main()
