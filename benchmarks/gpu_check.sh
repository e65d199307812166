#!/usr/bin/env bash
# The speed issue's GPU measurements in one short run, for a session that has a GPU lent:
#   bash benchmarks/gpu_check.sh            (writes JSON lines to ${OUT:-.}/gpu_check.jsonl)
# 1. train-step rates on the GPU: SPOT at K = 1 and K = 10 (the goal: K = 10 in at most twice
#    the time of K = 1), TD3+BC and the VAE at K = 1, eager, torch.compile'd, with CUDA graphs
#    (compile mode reduce-overhead) and under bf16 autocast;
# 2. 1M SPOT steps in under 10 minutes means at least 1,667 it/s at K = 1: read it off (1);
# 3. the compiled-vs-eager (CUDA graphs included) and member-equivalence tests on the GPU.
# Each step is bounded by `timeout` so that one hang does not eat the device budget.
# DEVICE=cpu STEPS=20 checks the script itself on a machine without a GPU.
set -u
DEVICE=${DEVICE:-cuda}
STEPS=${STEPS:-2000}
OUT_FILE=${OUT:-.}/gpu_check.jsonl
: > "$OUT_FILE"
python -c "import torch; print('torch', torch.__version__, 'cuda', torch.cuda.is_available())"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader 2>/dev/null || true

bench() {  # bench ALGO MEMBERS [--compile]
  timeout 240 spot bench train-step --algo "$1" --env halfcheetah --members "$2" \
    --steps "$STEPS" --warmup 100 --device "$DEVICE" ${3:-} --json >> "$OUT_FILE" \
    || echo "{\"algo\": \"$1\", \"members\": $2, \"failed\": \"${3:-eager}\"}" >> "$OUT_FILE"
  tail -n 1 "$OUT_FILE"
}

for members in 1 10; do bench spot "$members"; done
for algo in td3_bc vae; do bench "$algo" 1; done
for members in 1 10; do bench spot "$members" --compile; done
bench spot 1 "--compile --compile-mode reduce-overhead"   # CUDA graphs
bench spot 1 "--precision bf16"
bench vae 1 "--precision bf16"
timeout 120 spot bench inference --algo spot --device "$DEVICE" --json >> "$OUT_FILE" || true
tail -n 1 "$OUT_FILE"
SPOT_TEST_DEVICE=$DEVICE timeout 300 python -m pytest tests/test_speed.py -q -x 2>&1 | tail -n 5
