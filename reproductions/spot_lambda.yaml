# SPOT's constraint strength on the zoo's medium datasets: the released lambda (tuned on the
# D4RL v2 files: 0.2 for walker2d-medium, 0.1 for hopper-medium) against stronger constraints.
# On the zoo's walker2d-medium the released 0.2 lets the critic overestimate and the policy
# leave the data's support (issue: SPOT, complete), and on hopper-medium the released 0.1
# ends below the behaviour level; this grid measures how strong the constraint has to be. The released-lambda cells are the
# same runs as spot_td3bc's SPOT cells (same config, same run directory). No paper values:
# the paper's lambda sweep (its Figure 4) is on D4RL files.
name: spot_lambda
title: "SPOT's lambda on the zoo's medium datasets"
description: >
  SPOT with the released lambda (walker2d-medium 0.2, hopper-medium 0.1) and with 0.5 and
  1.0, everything else as in spot_td3bc. The data's behaviour level is shown beside them.
methods:
  - {key: released, algo: spot, label: "released lambda", config: {}}
  - {key: lam_0_5, algo: spot, label: "lambda 0.5", config: {lam: 0.5}}
  - {key: lam_1, algo: spot, label: "lambda 1.0", config: {lam: 1.0}}
datasets:
  - walker2d-medium
  - hopper-medium
figure: bars
profiles:
  smoke:
    description: every cell on tiny random-policy zoo data; checks the pipeline, not scores
    data: "zoo/{env}-random"
    size: 2000
    steps: 200
    seeds: [0]
    eval_every: 100
    eval_episodes: 2
    agent: {behavior_steps: 100}
  quick:
    description: >
      the zoo at full size, 2 seeds, 100k gradient steps; behaviour models 20k steps (the
      paper trains them 1e5) to fit a CPU
    data: "zoo/{env}-{level}"
    steps: 100000
    seeds: [0, 1]
    eval_every: 5000
    eval_episodes: 10
    agent: {behavior_steps: 20000}
  paper:
    description: the paper's protocol on the D4RL v2 file (1M steps, 1e5 behaviour steps, 5 seeds)
    data: "{env}-{level}-v2"
    steps: 1000000
    seeds: [0, 1, 2, 3, 4]
    eval_every: 5000
    eval_episodes: 10
