#!/usr/bin/env bash
# Ours against PyTorch on this CPU, alternated: for each round, `tactile-bench bench estimator`
# then `benches/torch_resnet.py` with the same network, at the default width and at the
# paper's (`--paper`). Writes one JSON per run into OUT and prints a table of medians, ranges
# and ratios (ours / PyTorch) over the rounds. Optional, not in CI.
#
#   python3 -m venv VENV && VENV/bin/pip install torch        # outside the repository
#   cargo build --release
#   benches/side_by_side.sh VENV/bin/python OUT [ROUNDS=3] [THREADS=2]
#
# Run it on a quiet machine: the two sides share the cores with whatever else runs.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ $# -lt 2 ]; then
  echo "usage: $0 PYTHON OUT [ROUNDS] [THREADS]" >&2
  exit 2
fi
py=$1
out=$2
rounds=${3:-3}
threads=${4:-2}
bin=target/release/tactile-bench
[ -x "$bin" ] || { echo "$bin not found: run cargo build --release first" >&2; exit 2; }
"$py" -c "import torch" 2>/dev/null || { echo "$py cannot import torch" >&2; exit 2; }
mkdir -p "$out"
{
  lscpu | sed -n 's/^Model name: *//p' | tr -d '\n'
  echo -n ", $(nproc) CPUs visible; "
  # `|| true`: a CPU with none of these (AVX2 only) must not end the script under pipefail.
  { grep -m1 -w '^flags' /proc/cpuinfo | grep -o -w -E 'avx2|fma|avx512f|avx512_bf16|avx512_fp16|amx_bf16|amx_int8' || true; } | sort -u | tr '\n' ' '
} > "$out/cpu.txt"
# SUMMARY_ONLY=1: only print the table of the JSONs already in OUT.
for r in $(seq 1 "$rounds"); do
  [ "${SUMMARY_ONLY:-0}" = 1 ] && break
  for net in default paper; do
    flags=(); [ "$net" = paper ] && flags=(--paper)
    iters=30; [ "$net" = paper ] && iters=10
    echo "== round $r, $net: ours" >&2
    "$bin" bench estimator --untrained "${flags[@]}" --threads "$threads" --iters "$iters" \
      --json "$out/ours-$net-$r.json" >/dev/null
    echo "== round $r, $net: PyTorch" >&2
    "$py" benches/torch_resnet.py "${flags[@]}" --threads "$threads" --iters "$iters" \
      --json "$out/torch-$net-$r.json" >/dev/null
  done
done
python3 - "$out" "$rounds" <<'EOF'
import json, statistics, sys
out, rounds = sys.argv[1], int(sys.argv[2])
def load(side, net, key):
    return [json.load(open(f"{out}/{side}-{net}-{r}.json"))[key] for r in range(1, rounds + 1)]
def rng(v, f):
    return f"{f.format(statistics.median(v))} ({f.format(min(v))}–{f.format(max(v))})"
print(f"CPU: {open(out + '/cpu.txt').read().strip()}; {rounds} alternated rounds; median (min–max)\n")
print("| net | what | ours | PyTorch | ours / PyTorch per round (images/s: > 1 ours faster; ms: < 1 ours faster) |")
print("|---|---|---|---|---|")
for net in ["default", "paper"]:
    ot, tt = load("ours", net, "train_images_per_s"), load("torch", net, "train_images_per_s")
    of, tf = load("ours", net, "deterministic_ms"), load("torch", net, "forward_ms")
    rt = [a / b for a, b in zip(ot, tt)]
    rf = [a / b for a, b in zip(of, tf)]
    print(f"| {net} | training, batch 32 (images/s) | {rng(ot, '{:.0f}')} | {rng(tt, '{:.0f}')} | {min(rt):.2f}–{max(rt):.2f} |")
    print(f"| {net} | deterministic forward, batch 1 (ms) | {rng(of, '{:.2f}')} | {rng(tf, '{:.2f}')} | {min(rf):.2f}–{max(rf):.2f} |")
    op, oe = load("ours", net, "probabilistic_ms"), load("ours", net, "every_block_ms")
    print(f"| {net} | ADF + 13 MC head-only / every-block (ms, ours) | {rng(op, '{:.2f}')} / {rng(oe, '{:.1f}')} | — | — |")
EOF
