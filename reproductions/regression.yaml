# CI regression check on scores: SPOT and TD3+BC on small zoo data with fixed seeds. The
# expected scores are committed in regression_expected.json and the band (normalised points,
# either side) below; `spot check-regression` reruns the grid in a fresh directory and fails
# when a score leaves its band. On one machine the runs are bit-for-bit repeatable; the band
# absorbs the drift that another CPU's floating-point kernels cause over 2000 steps.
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
  - {key: spot, algo: spot, label: SPOT}
datasets: [hopper-medium]
profiles:
  smoke:
    description: 2000 gradient steps on 10k rows, 5 evaluation episodes, behaviour model 500 steps
    data: "zoo/{env}-{level}"
    size: 10000
    steps: 2000
    seeds: [0, 1]
    eval_every: 1000
    eval_episodes: 5
    agent: {behavior_steps: 500}
regression:
  tolerance: 5.0
  expected_file: regression_expected.json
