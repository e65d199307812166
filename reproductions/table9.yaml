# Table 9 of the SPOT paper: the training time of 1M gradient steps per method. A measurement,
# not a grid of training runs: `spot reproduce table9` times each method's training step (the
# trainer's own step function, `spot.bench.make_step`) and its behaviour-model pre-training,
# and writes one file per method and precision under runs/measurements/.
name: table9
kind: train_time
title: "Table 9: training time of 1M gradient steps"
description: >
  Each method with its authors' settings (as in the baselines spec): BCQ and BEAR train their
  VAEs inside each step, SPOT and PLAS fit theirs first (1e5 steps at batch 256 for SPOT, 5e5
  at batch 100 for PLAS: timed apart), CQL(H) draws 10 actions a set. One learner, evaluation
  not counted, on synthetic data of HalfCheetah's shapes and a D4RL file's size; the minutes
  of 1M steps are extrapolated from the measured rate. The paper's minutes are on a TITAN V
  GPU; on another machine compare the ratios to SPOT, not the minutes. What bf16 does to a
  score: `spot reproduce precision` (reports/precision/).
env: halfcheetah
methods:
  - {key: bcq, algo: bcq, label: BCQ, paper: BCQ}
  - {key: bear, algo: bear, label: BEAR, paper: BEAR}
  - {key: plas, algo: plas, label: PLAS, paper: PLAS}
  - {key: cql, algo: cql, label: CQL, paper: CQL}
  - {key: td3_bc, algo: td3_bc, label: TD3+BC, paper: TD3+BC}
  - {key: spot, algo: spot, label: SPOT, paper: SPOT}
paper:
  file: paper/table9_train_time.csv
profiles:
  smoke:
    description: 5 steps per method, fp32 only; checks the pipeline, not the times
    steps: 5
    warmup: 1
    behavior_steps: 5
    precisions: [fp32]
  quick:
    description: >
      2,000 gradient steps per method and 1,000 steps of each behaviour-model fit, every
      core's threads; bf16 beside fp32 where the hardware has bfloat16 units
    steps: 2000
    warmup: 50
    behavior_steps: 1000
  paper:
    description: 10,000 gradient steps per method; meant for --device cuda, as the paper's TITAN V
    steps: 10000
    warmup: 100
    behavior_steps: 5000
