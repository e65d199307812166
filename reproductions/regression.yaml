# CI regression check on scores: SPOT and TD3+BC on small zoo data with fixed seeds. The
# expected scores are committed in regression_expected.json and the band (normalised points,
# either side) below; `spot check-regression` reruns the grid in a fresh directory, on one
# thread, and fails when a score leaves its band. On one machine the runs are bit-for-bit
# repeatable. Another CPU's floating-point kernels (or another thread count) change a
# 2000-step run's 5-episode score: measured here, 2 threads against 1 moved TD3+BC by 0.8 and
# 5.1 points. The band of 12 absorbs that and still fails a method that stops learning: a
# policy that falls at once scores about 1-3.
# SPOT's cells are set up to learn within the check's budget, not as the paper runs it: lambda
# 1.0 and a 64-64 behaviour VAE fitted for 1000 steps (the same code path as the paper's
# 750-750 one, at a fraction of the cost). Measured here: seeds 0 and 1 score 32 and 49 after
# 2000 steps (2 threads against 1 moved them by 0.1 and 2.3), lambda 0 (no density penalty) 0.5; with the released lambda 0.1 and a 750-750
# VAE fitted 500 steps SPOT fell (about 3) whatever the code did, so only a crash showed.
# Regenerate the scores with `spot check-regression --update` after a deliberate change, and
# say why in the commit.
name: regression
title: "Regression check: SPOT and TD3+BC on small zoo data"
description: >
  Fixed seeds, a few thousand gradient steps on 10k rows of the zoo's Hopper medium data
  (collected from the shipped medium snapshot), so that a change to the data path, the trainer
  or an algorithm's math shows up as a score change.
methods:
  - {key: td3_bc, algo: td3_bc, label: TD3+BC}
  - {key: spot, algo: spot, label: SPOT, config: {lam: 1.0, behavior_hidden: [64, 64]}}
datasets: [hopper-medium]
profiles:
  smoke:
    description: 2000 gradient steps on 10k rows, 5 evaluation episodes, behaviour model 1000 steps
    data: "zoo/{env}-{level}"
    size: 10000
    steps: 2000
    seeds: [0, 1]
    eval_every: 1000
    eval_episodes: 5
    agent: {behavior_steps: 1000}
regression:
  tolerance: 12.0
  expected_file: regression_expected.json
