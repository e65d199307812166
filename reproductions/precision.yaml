# bf16 beside fp32: what training the updates under bfloat16 autocast does to a score, on one
# dataset. Table 9 measures what it does to the speed (reports/table9/).
name: precision
title: "bf16 against fp32: SPOT's score"
description: >
  SPOT with its released settings, its updates in float32 and under bfloat16 autocast
  (`--precision bf16`: the networks' matrix products in bf16; evaluation, the behaviour
  model's fit and the density penalty stay float32). On a CPU with AVX512-BF16 or AMX, or a
  GPU with bf16 units, bf16 trains faster (Table 9); this spec measures whether the score
  pays for it. The fp32 runs are Table 7's SPOT runs (the same run directories).
methods:
  - {key: spot, algo: spot, label: "SPOT fp32"}
  - {key: spot_bf16, algo: spot, label: "SPOT bf16", train: {precision: bf16}}
datasets:
  - hopper-medium
figure: bars
profiles:
  smoke:
    description: both precisions on tiny random-policy zoo data; checks the pipeline, not scores
    data: "zoo/{env}-random"
    size: 2000
    steps: 200
    seeds: [0]
    eval_every: 100
    eval_episodes: 2
    agent: {behavior_steps: 100, behavior_hidden: [64, 64]}
  quick:
    description: the zoo's hopper-medium at full size, 2 seeds, 50k steps, the behaviour VAE fitted 20k steps (Table 7's quick settings)
    data: "zoo/{env}-{level}"
    steps: 50000
    seeds: [0, 1]
    eval_every: 5000
    eval_episodes: 10
    agent: {behavior_steps: 20000}
  paper:
    description: D4RL's hopper-medium-v2, 1M gradient steps, 5 seeds
    data: "{env}-{level}-v2"
    steps: 1000000
    seeds: [0, 1, 2, 3, 4]
    eval_every: 5000
    eval_episodes: 10
