#!/usr/bin/env python3
"""Check PyTorch <-> tactile-bench weights both ways against live PyTorch (not in CI).

    python3 -m venv /opt/venv-torch && /opt/venv-torch/bin/pip install torch safetensors
    cargo build --release
    /opt/venv-torch/bin/python python/check_interop.py [--bench target/release/tactile-bench]

1. PyTorch -> tactile-bench: networks initialised in PyTorch (`tactile_net.py export`, with
   non-trivial batch-norm statistics; the default shape, the paper's ResNet18 and a PyTorch
   training run of one epoch) predict the same in `tactile-bench predict --deterministic --json`.
2. tactile-bench -> PyTorch: the model trained here (default: results/model) predicts the same
   in PyTorch.
Images: a small dataset simulated with `tactile-bench generate`. Prints the largest
differences; exits 1 if one exceeds 1e-3 mm or 1e-2 degrees.

`--write-golden DIR` instead writes the small fixture of the Rust test
estimator/tests/torch_golden.rs (a tiny PyTorch model folder, an input image and the
outputs PyTorch gives for it).
"""
import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import tactile_net as tn  # noqa: E402
import torch  # noqa: E402

TOL_MM, TOL_DEG = 1e-3, 1e-2
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def bench_predict(bench, model, images):
    out = subprocess.run([bench, "predict", "--deterministic", "--json", "--model", model, *images],
                         check=True, capture_output=True, text=True)
    return json.loads(out.stdout)


def torch_predict(model, images):
    net, info = tn.load_model(model)
    return tn.predict(net, info, [tn.load_image_tensor(p) for p in images])


def compare(name, a, b):
    dx = max(abs(p["x_mm"] - q["x_mm"]) for p, q in zip(a, b))
    dy = max(abs(p["yaw_deg"] - q["yaw_deg"]) for p, q in zip(a, b))
    spread = max(p["x_mm"] for p in a) - min(p["x_mm"] for p in a)
    ok = len(a) == len(b) and dx <= TOL_MM and dy <= TOL_DEG
    print(f"{'ok  ' if ok else 'FAIL'} {name}: {len(a)} images, max |dx| = {dx:.2e} mm, "
          f"max |dyaw| = {dy:.2e} deg (x spread {spread:.3f} mm)")
    return ok


def write_golden(out, image):
    """A tiny network (width 2, 3x3/4 stem + pool, hidden 8, random BN) in PyTorch's names."""
    torch.manual_seed(7)
    cfg = dict(tn.DEFAULT_NET, width=2, stem_kernel=3, stem_stride=4, stem_pool=True, hidden=8)
    net = tn.TactileNet(cfg)
    tn.randomise_bn(net, torch.Generator().manual_seed(8))
    info = tn.model_info(cfg, [-5.0, 5.0], [-45.0, 45.0])
    tn.save_model(net, info, out)
    shutil.copy(image, os.path.join(out, "input.png"))
    net.eval()
    x = tn.load_image_tensor(image).unsqueeze(0)
    with torch.no_grad():
        y = net(x)[0].double()
    pred = tn.predict(net, info, [x[0]])[0]
    expected = {"normalised": [float(y[0]), float(y[1])], **pred,
                "made_with": f"torch {torch.__version__}, python/check_interop.py --write-golden"}
    with open(os.path.join(out, "expected.json"), "w") as f:
        json.dump(expected, f, indent=2)
    print(f"wrote {out}: {sorted(os.listdir(out))}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bench", default=os.path.join(ROOT, "target", "release", "tactile-bench"))
    ap.add_argument("--model", default=os.path.join(ROOT, "results", "model"),
                    help="a model folder trained by tactile-bench")
    ap.add_argument("--images", type=int, default=24)
    ap.add_argument("--write-golden", metavar="DIR")
    a = ap.parse_args()
    torch.set_num_threads(2)
    work = tempfile.mkdtemp(prefix="tactile-interop-")
    try:
        data = os.path.join(work, "data")
        subprocess.run([a.bench, "generate", "--samples", str(max(a.images, 200)), "--seed", "11",
                        "--out", data], check=True, capture_output=True)
        names = sorted(os.listdir(os.path.join(data, "images")))
        images = [os.path.join(data, "images", n) for n in names[:a.images]]
        if a.write_golden:
            os.makedirs(a.write_golden, exist_ok=True)
            write_golden(a.write_golden, images[0])
            return 0
        ok = True
        py = [sys.executable, os.path.join(ROOT, "python", "tactile_net.py")]
        for label, flags in [("PyTorch export (width 8, 7x7/4) -> tactile-bench", []),
                             ("PyTorch export (--paper ResNet18) -> tactile-bench", ["--paper"])]:
            m = os.path.join(work, "export" + "".join(flags))
            subprocess.run(py + ["export", *flags, "--seed", "5", "--bn-stats", "random", "--out", m],
                           check=True, capture_output=True)
            ok &= compare(label, torch_predict(m, images), bench_predict(a.bench, m, images))
        m = os.path.join(work, "torch-trained")
        subprocess.run(py + ["train", "--data", data, "--out", m, "--epochs", "3", "--hidden", "256",
                             "--device", "cpu", "--seed", "2"], check=True, capture_output=True)
        ok &= compare("PyTorch-trained (3 epochs, 160 images) -> tactile-bench",
                      torch_predict(m, images), bench_predict(a.bench, m, images))
        if os.path.exists(os.path.join(a.model, "model.json")):
            ok &= compare(f"tactile-bench-trained {os.path.relpath(a.model, ROOT)} -> PyTorch",
                          bench_predict(a.bench, a.model, images), torch_predict(a.model, images))
        else:
            print(f"FAIL no model folder at {a.model}")
            ok = False
        print("all within 1e-3 mm / 1e-2 deg" if ok else "some differences exceed the tolerance")
        return 0 if ok else 1
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
