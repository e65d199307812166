# CI regression check on scores: SPOT and TD3+BC on small zoo data with fixed seeds. The
# expected scores are committed in regression_expected.json and the band (normalised points,
# either side) below; `spot check-regression` reruns the grid in a fresh directory, on one
# thread, and fails when a score leaves its band. On one machine the runs are bit-for-bit
# repeatable. Another CPU's floating-point kernels (or another thread count) change a
# 2000-step run's 5-episode score: measured here, 2 threads against 1 moved TD3+BC by 0.8 and
# 5.1 points. The band of 12 absorbs that and still fails a TD3+BC that stops learning (it
# scores 64-71; a policy that falls at once scores about 3, like SPOT's cells). SPOT after 2000 steps with a 500-step VAE still falls
# (about 3), so its cells only catch crashes and divergence; a stronger SPOT cell costs more
# CI time than this check has.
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
  tolerance: 12.0
  expected_file: regression_expected.json
