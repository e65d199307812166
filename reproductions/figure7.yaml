# Figure 7 of the SPOT paper (supplementary material): SPOT with L in {1, 5, 10} samples of
# its density estimate on the locomotion datasets. The paper gives the figure without a table,
# so there is no paper column here.
name: figure7
title: "Figure 7: SPOT with L samples of the density estimate"
description: >
  SPOT with its penalty estimated from L = 1, 5 and 10 latent samples per state-action pair
  (the released code's --num_samples without --iwae: the reconstruction error averaged over
  the L decoded samples plus beta times the KL, on the scale the released per-dataset lambda
  was tuned for; L = 1 is SPOT as released). The importance-weighted estimator
  (--iwae) is in nats, about 4 x the action dimension times larger, and would need lambda
  tuned again, so it is not what this figure sweeps; `density: iwae` in a method's config
  runs it. Every other setting, lambda included, is the released one per dataset.
methods:
  - {key: spot_l1, algo: spot, label: "SPOT L = 1", config: {num_samples: 1}}
  - {key: spot_l5, algo: spot, label: "SPOT L = 5", config: {num_samples: 5}}
  - {key: spot_l10, algo: spot, label: "SPOT L = 10", config: {num_samples: 10}}
datasets:
  - halfcheetah-medium-expert
  - hopper-medium-expert
  - walker2d-medium-expert
  - halfcheetah-medium
  - hopper-medium
  - walker2d-medium
  - halfcheetah-medium-replay
  - hopper-medium-replay
  - walker2d-medium-replay
paper:
  seeds: 3
figure: bars
profiles:
  smoke:
    description: every L on one row's tiny random-policy zoo data; checks the pipeline, not scores
    datasets: [hopper-medium]
    data: "zoo/{env}-random"
    size: 2000
    steps: 200
    seeds: [0]
    eval_every: 100
    eval_episodes: 2
    agent: {behavior_steps: 100, behavior_hidden: [64, 64]}
  quick:
    description: >
      three rows where SPOT as released learns on the zoo (hopper-medium,
      walker2d-medium-replay, halfcheetah-medium-replay; on walker2d-medium its released
      lambda collapses, docs/results.md), 2 seeds, 50k steps, the behaviour VAE fitted 20k
      steps, as Table 7's quick profile, whose SPOT runs are this spec's L = 1 runs (the same
      run directories). L = 5 and 10 cost about 22 core-hours at one thread a run on the
      AMD EPYC that trained them (SPOT's step at L = 10 is about 8 times L = 1's), about
      11 hours on its 2 cores
    datasets: [hopper-medium, walker2d-medium-replay, halfcheetah-medium-replay]
    data: "zoo/{env}-{level}"
    steps: 50000
    seeds: [0, 1]
    eval_every: 5000
    eval_episodes: 10
    agent: {behavior_steps: 20000}
  paper:
    description: D4RL v2 files, 1M gradient steps, the paper's 3 seeds, the VAE fitted 1e5 steps
    data: "{env}-{level}-v2"
    steps: 1000000
    seeds: [0, 1, 2]
    eval_every: 5000
    eval_episodes: 10
