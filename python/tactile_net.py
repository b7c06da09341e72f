#!/usr/bin/env python3
"""The tactile-bench pose network in plain PyTorch: train on a GPU here, servo in tactile-bench.

Dependencies: torch and safetensors only (PNG files are decoded with the standard library).

The network is the one of estimator/src/net.rs, built from a model folder's model.json:

    input [B, 1, 128, 128] = pixel / 255
    conv1 (k x k, stride s, pad k//2, no bias) + bn1 + ReLU (+ 2x2/2 max-pool if stem_pool)
    layer1..layer4: 2 ResNet basic blocks each, widths w * (1, 2, 4, 8); the first block of
        layers 2-4 has stride 2 and a downsample = (1x1 conv stride 2, BN)
    global average pool [B, 8w] -> fc1 (hidden) + ReLU (+ dropout p_tr while training)
    -> fc2 [B, 2]: x and yaw normalised to [-1, 1] by model.json's label ranges
    (fc2_logvar [B, 2], the log-variance head, when net.log_var)

BatchNorm: eps 1e-5, momentum 0.1 (PyTorch's defaults, as in tactile-bench); inference uses
the running statistics. Physical outputs: x_mm = centre + n * half_range (likewise yaw_deg).

Parameter names are torchvision's (conv1, bn1, layer1.0.conv1, layer2.0.downsample.0, ...);
tactile-bench maps them to its own on loading, and this module reads either naming.

Commands:
    export --width W --stem-stride S [--paper] --seed N --out DIR
        a PyTorch-initialised network written as a model folder tactile-bench loads
    predict --model DIR IMG...
        JSON list of {"x_mm", "yaw_deg"}, deterministic (as `tactile-bench predict
        --deterministic --json`)
    train --data DIR --out DIR [--epochs E] [--device cuda] ...
        train on a dataset folder (images/*.png + targets.csv) and write a model folder
"""
import argparse
import csv
import json
import math
import os
import random
import struct
import sys
import tempfile
import time
import zlib

import torch
import torch.nn as nn
from safetensors.torch import load_file, save_file

MODEL_FORMAT = 1
IMAGE_SIZE = 128
BN_EPS = 1e-5

DEFAULT_NET = {
    "width": 8,
    "stem_kernel": 7,
    "stem_stride": 4,
    "stem_pool": False,
    "hidden": 8192,
    "p_tr": 0.1,
    "train_dropout": "head_only",
    "log_var": False,
}
DEFAULT_ADF = {"input_var": 1e-3, "var_floor": 1e-6}


# ---------------------------------------------------------------------------------------
# The network


class BasicBlock(nn.Module):
    def __init__(self, cin, cout, stride):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout, eps=BN_EPS)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout, eps=BN_EPS)
        self.downsample = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(
                nn.Conv2d(cin, cout, 1, stride, 0, bias=False), nn.BatchNorm2d(cout, eps=BN_EPS)
            )

    def forward(self, x):
        y = torch.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        s = x if self.downsample is None else self.downsample(x)
        return torch.relu(y + s)


class TactileNet(nn.Module):
    """The network family of tactile-bench, from the `net` table of model.json."""

    def __init__(self, net):
        super().__init__()
        cfg = dict(DEFAULT_NET)
        cfg.update(net)
        self.cfg = cfg
        w = cfg["width"]
        widths = [w, 2 * w, 4 * w, 8 * w]
        k = cfg["stem_kernel"]
        self.conv1 = nn.Conv2d(1, w, k, cfg["stem_stride"], k // 2, bias=False)
        self.bn1 = nn.BatchNorm2d(w, eps=BN_EPS)
        self.pool = nn.MaxPool2d(2) if cfg["stem_pool"] else None
        cin = w
        for i, c in enumerate(widths):
            stride = 1 if i == 0 else 2
            setattr(self, f"layer{i + 1}", nn.Sequential(BasicBlock(cin, c, stride), BasicBlock(c, c, 1)))
            cin = c
        self.fc1 = nn.Linear(8 * w, cfg["hidden"])
        self.dropout = nn.Dropout(cfg["p_tr"])
        self.fc2 = nn.Linear(cfg["hidden"], 2)
        self.fc2_logvar = nn.Linear(cfg["hidden"], 2) if cfg["log_var"] else None

    def forward_heads(self, x):
        """x [B, 1, 128, 128] (pixel / 255) -> (mean [B, 2], log-variance [B, 2] or None)."""
        h = torch.relu(self.bn1(self.conv1(x)))
        if self.pool is not None:
            h = self.pool(h)
        for i in range(1, 5):
            h = getattr(self, f"layer{i}")(h)
        h = h.mean(dim=(2, 3))
        h = self.dropout(torch.relu(self.fc1(h)))
        lv = self.fc2_logvar(h) if self.fc2_logvar is not None else None
        return self.fc2(h), lv

    def forward(self, x):
        return self.forward_heads(x)[0]


# ---------------------------------------------------------------------------------------
# Names: torchvision style (here) <-> tactile-bench's own (estimator/src/net.rs)


def to_torch_name(name):
    """tactile-bench's name of a tensor -> this module's (unchanged if it is one already)."""
    if name.startswith("stem.conv."):
        return "conv1." + name[len("stem.conv."):]
    if name.startswith("stem.bn."):
        return "bn1." + name[len("stem.bn."):]
    if name.startswith("stage"):
        stage, block, tail = name.split(".", 2)
        s = int(stage[len("stage"):])
        b = int(block[len("block"):]) - 1
        tail = tail.replace("downsample.conv.", "downsample.0.", 1).replace("downsample.bn.", "downsample.1.", 1)
        return f"layer{s}.{b}.{tail}"
    return name


def load_state(net, path):
    """Load a model.safetensors of either naming into `net`; a mismatch names the tensor and
    both shapes."""
    raw = load_file(path)
    state = {}
    for k, v in raw.items():
        k = k[len("module."):] if k.startswith("module.") else k
        state[to_torch_name(k)] = v
    own = net.state_dict()
    for name, t in own.items():
        if name.endswith("num_batches_tracked"):
            state.setdefault(name, t.clone())
            continue
        if name not in state:
            raise ValueError(f"{path}: tensor '{name}' is missing")
        if tuple(state[name].shape) != tuple(t.shape):
            raise ValueError(
                f"{path}: tensor '{name}' has shape {list(state[name].shape)}, "
                f"model.json needs {list(t.shape)}"
            )
        state[name] = state[name].to(t.dtype)
    extra = sorted(set(state) - set(own))
    if extra:
        raise ValueError(f"{path}: unexpected tensor '{extra[0]}'")
    net.load_state_dict(state)


def load_model(model_dir, device="cpu"):
    """A model folder -> (TactileNet in eval mode, model.json as a dict)."""
    with open(os.path.join(model_dir, "model.json")) as f:
        info = json.load(f)
    if info.get("format") != MODEL_FORMAT:
        raise ValueError(f"{model_dir}/model.json: format {info.get('format')} (this reads {MODEL_FORMAT})")
    net = TactileNet(info["net"])
    load_state(net, os.path.join(model_dir, "model.safetensors"))
    return net.to(device).eval(), info


def save_model(net, info, out_dir, extra_files=None):
    """Write model.safetensors + model.json (+ extra text files), each via a temporary file."""
    os.makedirs(out_dir, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in net.state_dict().items()}
    _atomic(os.path.join(out_dir, "model.safetensors"), lambda p: save_file(state, p))
    files = {"model.json": json.dumps(info, indent=2)}
    files.update(extra_files or {})
    for name, text in files.items():
        _atomic(os.path.join(out_dir, name), lambda p, t=text: open(p, "w").write(t))


def _atomic(path, write):
    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=d, prefix=".tmp-")
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def model_info(net_cfg, x_range, yaw_range, epoch=0, val_loss=None):
    """The contents of model.json (val_loss None is written as null: not measured)."""
    return {
        "format": MODEL_FORMAT,
        "net": net_cfg,
        "adf": dict(DEFAULT_ADF),
        "labels": {
            "x_mm": {"min": x_range[0], "max": x_range[1]},
            "yaw_deg": {"min": yaw_range[0], "max": yaw_range[1]},
        },
        "epoch": epoch,
        "val_loss": val_loss,
    }


def denormalise(r, n):
    return 0.5 * (r["max"] + r["min"]) + n * 0.5 * (r["max"] - r["min"])


def normalise(r, v):
    return (v - 0.5 * (r["max"] + r["min"])) / (0.5 * (r["max"] - r["min"]))


# ---------------------------------------------------------------------------------------
# PNG (8-bit, non-interlaced) with the standard library


def read_png_gray(path):
    """Decode an 8-bit PNG to (width, height, bytes of gray pixels). Colour is converted with
    BT.601 weights (as tactile-bench's camera preprocessing)."""
    with open(path, "rb") as f:
        data = f.read()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError(f"{path}: not a PNG file")
    pos, idat, hdr = 8, [], None
    while pos < len(data):
        (n,) = struct.unpack(">I", data[pos:pos + 4])
        kind = data[pos + 4:pos + 8]
        body = data[pos + 8:pos + 8 + n]
        pos += 12 + n
        if kind == b"IHDR":
            hdr = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"IEND":
            break
    if hdr is None:
        raise ValueError(f"{path}: no IHDR chunk")
    w, h, depth, ctype, _, _, interlace = hdr
    channels = {0: 1, 2: 3, 4: 2, 6: 4}.get(ctype)
    if depth != 8 or channels is None or interlace:
        raise ValueError(f"{path}: only 8-bit non-interlaced gray/RGB(A) PNGs are supported")
    raw = zlib.decompress(b"".join(idat))
    stride = w * channels
    out = bytearray(h * stride)
    prev = bytearray(stride)
    p = 0
    for y in range(h):
        ftype = raw[p]
        line = bytearray(raw[p + 1:p + 1 + stride])
        p += 1 + stride
        if ftype == 1:
            for i in range(channels, stride):
                line[i] = (line[i] + line[i - channels]) & 255
        elif ftype == 2:
            for i in range(stride):
                line[i] = (line[i] + prev[i]) & 255
        elif ftype == 3:
            for i in range(stride):
                left = line[i - channels] if i >= channels else 0
                line[i] = (line[i] + ((left + prev[i]) >> 1)) & 255
        elif ftype == 4:
            for i in range(stride):
                a = line[i - channels] if i >= channels else 0
                b = prev[i]
                c = prev[i - channels] if i >= channels else 0
                pa, pb, pc = abs(b - c), abs(a - c), abs(a + b - 2 * c)
                pr = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                line[i] = (line[i] + pr) & 255
        elif ftype != 0:
            raise ValueError(f"{path}: bad PNG filter {ftype}")
        out[y * stride:(y + 1) * stride] = line
        prev = line
    if channels in (1, 2):
        gray = bytes(out[0::channels])
    else:
        gray = bytes(
            min(255, int(0.299 * out[i] + 0.587 * out[i + 1] + 0.114 * out[i + 2] + 0.5))
            for i in range(0, len(out), channels)
        )
    return w, h, gray


def load_image_tensor(path):
    """A 128x128 PNG -> [1, 128, 128] float32 tensor (pixel / 255)."""
    w, h, gray = read_png_gray(path)
    if (w, h) != (IMAGE_SIZE, IMAGE_SIZE):
        raise ValueError(
            f"{path}: image is {w}x{h}, expected {IMAGE_SIZE}x{IMAGE_SIZE} "
            "(tactile-bench train/evaluate apply the camera preprocessing to other sizes)"
        )
    t = torch.frombuffer(bytearray(gray), dtype=torch.uint8).to(torch.float32)
    return (t / 255.0).reshape(1, IMAGE_SIZE, IMAGE_SIZE)


@torch.no_grad()
def predict(net, info, images, device="cpu"):
    """Deterministic predictions: a list of {"x_mm", "yaw_deg"} per image tensor."""
    out = []
    for i in range(0, len(images), 64):
        x = torch.stack(images[i:i + 64]).to(device)
        y = net(x).double().cpu()
        for r in y:
            out.append({
                "x_mm": denormalise(info["labels"]["x_mm"], float(r[0])),
                "yaw_deg": denormalise(info["labels"]["yaw_deg"], float(r[1])),
            })
    return out


# ---------------------------------------------------------------------------------------
# Commands


def net_config(args):
    cfg = dict(DEFAULT_NET)
    if args.paper:
        cfg.update(width=64, stem_kernel=7, stem_stride=2, stem_pool=True)
    for key in ("width", "stem_stride", "stem_kernel", "hidden"):
        v = getattr(args, key, None)
        if v is not None:
            cfg[key] = v
    if getattr(args, "stem_pool", None) is not None:
        cfg["stem_pool"] = args.stem_pool == "true"
    return cfg


def randomise_bn(net, gen):
    """Non-trivial batch-norm parameters and running statistics (drawn from `gen`)."""
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, nn.BatchNorm2d):
                c = m.num_features
                m.weight.copy_(0.5 + torch.rand(c, generator=gen))
                m.bias.copy_(0.1 * torch.randn(c, generator=gen))
                m.running_mean.copy_(0.1 * torch.randn(c, generator=gen))
                m.running_var.copy_(0.5 + 1.5 * torch.rand(c, generator=gen))


def cmd_export(args):
    torch.manual_seed(args.seed)
    cfg = net_config(args)
    net = TactileNet(cfg)
    if args.bn_stats == "random":
        randomise_bn(net, torch.Generator().manual_seed(args.seed + 1))
    info = model_info(cfg, args.x_range, args.yaw_range)
    save_model(net, info, args.out)
    print(f"wrote a PyTorch-initialised network (width {cfg['width']}, stem {cfg['stem_kernel']}x"
          f"{cfg['stem_kernel']}/{cfg['stem_stride']}) to {args.out}", file=sys.stderr)


def cmd_predict(args):
    torch.set_num_threads(max(1, args.threads))
    net, info = load_model(args.model)
    images = [load_image_tensor(p) for p in args.images]
    print(json.dumps(predict(net, info, images)))


def read_dataset(data_dir, columns):
    """targets.csv + images -> (names, images [N,1,128,128], labels [N, 2] in mm / degrees)."""
    path = os.path.join(data_dir, "targets.csv")
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{path}: no samples")
    for key, col in columns.items():
        if col not in rows[0]:
            raise ValueError(f"{path}: missing column '{col}' (for {key})")
    names, images, labels = [], [], []
    for line, r in enumerate(rows, start=2):
        try:
            x, yaw = float(r[columns["x"]]), float(r[columns["yaw"]])
        except ValueError:
            raise ValueError(f"{path}: line {line}: a label is not a number")
        if not (math.isfinite(x) and math.isfinite(yaw)):
            raise ValueError(f"{path}: line {line}: a label is not finite")
        name = r[columns["image"]].strip()
        names.append(name)
        images.append(load_image_tensor(os.path.join(data_dir, "images", name)))
        labels.append((x, yaw))
    return names, torch.stack(images), torch.tensor(labels, dtype=torch.float64)


def parse_columns(text):
    cols = {"x": "pose_x_mm", "yaw": "pose_yaw_deg", "image": "sensor_image"}
    if text:
        given = {}
        for part in text.split(","):
            k, _, v = part.partition("=")
            if k.strip() not in cols or not v.strip():
                raise ValueError(f"--columns: '{part}' (expected x=COL,yaw=COL,image=COL)")
            given[k.strip()] = v.strip()
        missing = [k for k in cols if k not in given]
        if missing:
            raise ValueError(f"--columns: no mapping for '{missing[0]}'")
        cols = given
    return cols


def cmd_train(args):
    torch.manual_seed(args.seed)
    device = torch.device(args.device)
    names, images, labels = read_dataset(args.data, parse_columns(args.columns))
    n = len(names)
    if n < 3:
        raise ValueError(f"{args.data}: {n} samples, need at least 3")
    idx = list(range(n))
    random.Random(args.seed).shuffle(idx)
    nv = max(1, round(n * args.val_fraction))
    nt = max(1, round(n * args.test_fraction))
    val, test, train = idx[:nv], idx[nv:nv + nt], idx[nv + nt:]
    tl = labels[train]
    rng = lambda c: [float(tl[:, c].min()), float(tl[:, c].max())]
    x_range, yaw_range = rng(0), rng(1)
    for r in (x_range, yaw_range):
        if r[1] - r[0] < 1e-9:
            r[0], r[1] = r[0] - 1.0, r[1] + 1.0
    info = model_info(net_config(args), x_range, yaw_range)
    lab = info["labels"]
    y = torch.stack([normalise(lab["x_mm"], labels[:, 0]), normalise(lab["yaw_deg"], labels[:, 1])], 1).float()
    net = TactileNet(info["net"]).to(device)
    opt = torch.optim.Adam(net.parameters(), lr=args.lr)
    xs, ys = images.to(device), y.to(device)
    half = torch.tensor([0.5 * (r["max"] - r["min"]) for r in (lab["x_mm"], lab["yaw_deg"])], device=device)
    log = ["epoch,train_loss,val_loss,val_mae_x_mm,val_mae_yaw_deg,seconds,images_per_s"]
    best, best_state = None, None
    for epoch in range(1, args.epochs + 1):
        t0 = time.time()
        net.train()
        order = torch.randperm(len(train)).tolist()
        total = 0.0
        for i in range(0, len(order), args.batch_size):
            b = [train[j] for j in order[i:i + args.batch_size]]
            if len(b) < 2:  # batch-norm needs two samples
                continue
            loss = torch.mean((net(xs[b]) - ys[b]) ** 2)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss) * len(b)
        net.eval()
        with torch.no_grad():
            pv = net(xs[val])
            val_loss = float(torch.mean((pv - ys[val]) ** 2))
            mae = (torch.abs(pv - ys[val]) * half).mean(0)
        dt = time.time() - t0
        log.append(f"{epoch},{total / max(1, len(train)):.6f},{val_loss:.6f},{float(mae[0]):.4f},"
                   f"{float(mae[1]):.4f},{dt:.2f},{len(train) / max(dt, 1e-9):.1f}")
        print(f"epoch {epoch}: val MSE {val_loss:.5f}, MAE x {float(mae[0]):.3f} mm, "
              f"yaw {float(mae[1]):.2f} deg", file=sys.stderr)
        if best is None or val_loss < best[1]:
            best = (epoch, val_loss)
            best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
    net.load_state_dict(best_state)
    info["epoch"], info["val_loss"] = best
    split = {"seed": args.seed, "train": [names[i] for i in train],
             "val": [names[i] for i in val], "test": [names[i] for i in test]}
    save_model(net.cpu(), info, args.out, {
        "split.json": json.dumps(split, indent=2),
        "train_log.csv": "\n".join(log) + "\n",
    })
    print(f"best epoch {best[0]} (val MSE {best[1]:.5f}); model in {args.out}", file=sys.stderr)


def pair(text):
    a, b = (float(v) for v in text.split(","))
    if not a < b:
        raise argparse.ArgumentTypeError(f"'{text}': need MIN,MAX with MIN < MAX")
    return [a, b]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)

    def shape_flags(p):
        p.add_argument("--width", type=int)
        p.add_argument("--stem-stride", type=int)
        p.add_argument("--stem-kernel", type=int)
        p.add_argument("--stem-pool", choices=["true", "false"])
        p.add_argument("--hidden", type=int)
        p.add_argument("--paper", action="store_true", help="ResNet18: width 64, 7x7/2 stem + pool")
        p.add_argument("--seed", type=int, default=0)

    e = sub.add_parser("export", help="a PyTorch-initialised network as a model folder")
    shape_flags(e)
    e.add_argument("--out", required=True)
    e.add_argument("--x-range", type=pair, default=[-5.0, 5.0], help="label range of x, mm")
    e.add_argument("--yaw-range", type=pair, default=[-45.0, 45.0], help="label range of yaw, deg")
    e.add_argument("--bn-stats", choices=["default", "random"], default="default",
                   help="random: non-trivial BN parameters and running statistics (for checks)")
    e.set_defaults(run=cmd_export)

    p = sub.add_parser("predict", help="deterministic predictions as JSON")
    p.add_argument("--model", required=True)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("images", nargs="+")
    p.set_defaults(run=cmd_predict)

    t = sub.add_parser("train", help="train on a dataset folder, write a model folder")
    shape_flags(t)
    t.add_argument("--data", required=True)
    t.add_argument("--out", required=True)
    t.add_argument("--epochs", type=int, default=20)
    t.add_argument("--batch-size", type=int, default=32)
    t.add_argument("--lr", type=float, default=1e-3)
    t.add_argument("--val-fraction", type=float, default=0.1)
    t.add_argument("--test-fraction", type=float, default=0.1)
    t.add_argument("--columns", help="x=COL,yaw=COL,image=COL of targets.csv (x in mm, yaw in degrees)")
    t.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    t.set_defaults(run=cmd_train)

    args = ap.parse_args(argv)
    try:
        args.run(args)
    except (ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
