# Table 8 of the SPOT paper (supplementary material) with Figures 1b and 9: each method at three
# or four strengths of its own constraint on the medium and medium-replay locomotion datasets,
# and, what the paper lacks, every run on one axis: its measured constraint strength
# (spot/support.py).
name: table8
title: "Table 8 and Figure 9: constraint strength against optimality"
description: >
  BCQ at Phi 0.02, 0.05 and 0.1, BEAR at eps 0.02, 0.05 and 0.1, PLAS at latent bounds 1, 2
  and 3 (Table 8, beside the paper's values), and, for Figure 9, TD3+BC at alpha 1.0, 2.5 and
  4.0 (a larger alpha is a weaker constraint) and SPOT at lambda 0.05, 0.1, 0.2 and 0.5 (the
  same lambda on every row, not the released per-dataset one). Every other setting is the
  method's authors' (as in the baselines spec). Each run's policy is then scored on one
  common axis, the mean log-density of its actions on dataset states under one evaluation
  density model per dataset shared by every method, so that a reader sees which methods stay
  closest to the data for the score they get. The paper left BEAR's failed runs out of its
  figure; here a run that diverged or failed is shown as such.
methods:
  - {key: bcq_002, algo: bcq, label: "BCQ Phi 0.02", config: {phi: 0.02},
     paper: {method: BCQ, knob: phi, value: 0.02}}
  - {key: bcq_005, algo: bcq, label: "BCQ Phi 0.05", config: {phi: 0.05},
     paper: {method: BCQ, knob: phi, value: 0.05}}
  - {key: bcq_01, algo: bcq, label: "BCQ Phi 0.1", config: {phi: 0.1},
     paper: {method: BCQ, knob: phi, value: 0.1}}
  - {key: bear_002, algo: bear, label: "BEAR eps 0.02", config: {eps: 0.02},
     paper: {method: BEAR, knob: epsilon, value: 0.02}}
  - {key: bear_005, algo: bear, label: "BEAR eps 0.05", config: {eps: 0.05},
     paper: {method: BEAR, knob: epsilon, value: 0.05}}
  - {key: bear_01, algo: bear, label: "BEAR eps 0.1", config: {eps: 0.1},
     paper: {method: BEAR, knob: epsilon, value: 0.1}}
  - {key: plas_1, algo: plas, label: "PLAS latent 1.0", config: {max_latent_action: 1.0},
     paper: {method: PLAS, knob: sigma, value: 1.0}}
  - {key: plas_2, algo: plas, label: "PLAS latent 2.0", config: {max_latent_action: 2.0},
     paper: {method: PLAS, knob: sigma, value: 2.0}}
  - {key: plas_3, algo: plas, label: "PLAS latent 3.0", config: {max_latent_action: 3.0},
     paper: {method: PLAS, knob: sigma, value: 3.0}}
  - {key: td3_bc_10, algo: td3_bc, label: "TD3+BC alpha 1.0", config: {alpha: 1.0}}
  - {key: td3_bc_25, algo: td3_bc, label: "TD3+BC alpha 2.5", config: {alpha: 2.5}}
  - {key: td3_bc_40, algo: td3_bc, label: "TD3+BC alpha 4.0", config: {alpha: 4.0}}
  - {key: spot_005, algo: spot, label: "SPOT lambda 0.05", config: {lam: 0.05}}
  - {key: spot_01, algo: spot, label: "SPOT lambda 0.1", config: {lam: 0.1}}
  - {key: spot_02, algo: spot, label: "SPOT lambda 0.2", config: {lam: 0.2}}
  - {key: spot_05, algo: spot, label: "SPOT lambda 0.5", config: {lam: 0.5}}
datasets:
  - halfcheetah-medium
  - hopper-medium
  - walker2d-medium
  - halfcheetah-medium-replay
  - hopper-medium-replay
  - walker2d-medium-replay
paper:
  file: paper/table8_constraint_strength.csv
  suffix: "-v2"
  seeds: 3
figure: constraint
support: {states: 10000, samples: 100}
profiles:
  smoke:
    description: every method on one row's tiny random-policy zoo data; checks the pipeline, not scores
    datasets: [hopper-medium]
    data: "zoo/{env}-random"
    size: 2000
    steps: 200
    seeds: [0]
    eval_every: 100
    eval_episodes: 2
    agent: {behavior_steps: 100, behavior_hidden: [64, 64], batch_size: 64, warmup_steps: 100}
  quick:
    description: >
      two rows (hopper-medium and halfcheetah-medium-replay, the baselines spec's), one seed,
      50k gradient steps, every behaviour model and the evaluation density model fitted 20k
      steps, BEAR's MMD-only warm-up 10k steps: about 14 core-hours, 7 hours on this machine's two cores.
      The runs at each method's default knob are the baselines spec's quick runs (the same
      run directories)
    datasets: [hopper-medium, halfcheetah-medium-replay]
    data: "zoo/{env}-{level}"
    steps: 50000
    seeds: [0]
    eval_every: 5000
    eval_episodes: 10
    agent: {behavior_steps: 20000, warmup_steps: 10000, bc_steps: 10000}
  paper:
    description: D4RL v2 files, 1M gradient steps, the paper's 3 seeds, each method's own behaviour-model schedule
    data: "{env}-{level}-v2"
    steps: 1000000
    seeds: [0, 1, 2]
    eval_every: 5000
    eval_episodes: 10
# What was checked about the quick profile's runs so far, and what was found (the report's
# section); the profile is part-run, so these cover the finished cells only.
findings:
  quick:
    - >
      One seed a cell, 50k gradient steps on the zoo's files; the paper's values are 3 seeds
      after 1M steps on D4RL's files. On the zoo's hopper-medium the two seeds of the
      baselines' runs differ by 6 to 28 points at the last evaluation, so no gap here
      between two knob values of one method, nor to the paper (BCQ Phi 0.02 -12.3, 0.05
      -16.0, 0.1 +0.2), is beyond seed noise yet.
    - >
      Within BCQ and within TD3+BC the measured constraint strength on hopper-medium moves
      the way the knob says: BCQ Phi 0.02, 0.05, 0.1 at 0.26, 0.23, 0.14 nats and TD3+BC
      alpha 1.0, 2.5, 4.0 at 0.25, 0.24, 0.22, all above the data's own actions (-0.07;
      likely because each acts near the density's mode, not checked).
    - >
      BEAR eps 0.05 on hopper-medium scores 82.4 at 50k steps, 30.5 above the paper's 51.9,
      with its whole-run mean at 47.1: it rose through the run (the baselines report's
      findings). By the measure its actions are the loosest of the finished runs (-0.25
      nats, below the data), although its dual variable sits at its clamp from 10k steps on
      and the MMD stays above eps.
    - >
      BEAR eps 0.02 on hopper-medium scores 36.3 at 50k steps (whole run 40.0) against eps
      0.05's 82.4 (47.1), yet the two runs trained almost the same policy. Both duals reach
      the clamp (alpha = e^10) by 10k steps, and from there eps no longer enters the
      policy's gradient (the actor minimises alpha x (MMD - eps); only the dual's update
      sees eps, and it is clamped). Their logged MMD (0.152, 0.145, 0.141, 0.137, 0.134 at
      10k to 50k steps) and mean Q (128.0 and 128.0 at 10k, 284.4 and 283.7 at 50k) agree to
      the third digit, and so do their measured strengths (-0.24 and -0.25 nats). So at
      these knob values eps is inactive on this data, and the 46-point gap at the last
      evaluation is how far two near-identical BEAR policies' 10-episode scores can land
      apart. The paper's 51.0 and 51.9 at eps 0.02 and 0.05 are close too. Not run yet: eps
      0.1, where the paper's score falls to 1.9; the MMD here (0.13 at 50k) is still above
      0.1, so its dual would likely sit at the clamp as well.
    - >
      PLAS on hopper-medium: latent bounds 1.0, 2.0, 3.0 score 78.5, 96.5, 73.9 at 50k
      steps (whole runs 59.7, 52.3, 36.7); the paper has 56.9, 55.0, 52.9. The measured
      strength moves the way the knob says: 0.14, 0.04, -0.15 nats (data -0.07), the
      loosest bound below the data. The tightest bound learned earliest (43 to 59 over the
      first 20k steps, against 13 to 20 for bound 3.0 until 25k), so the whole-run means
      fall as the bound loosens. All three end far above the data's 46.1 with their mean Q
      still rising (bounds 1.0 and 3.0: up 4.7 and 4.9 over the last 5k steps).
    - >
      TD3+BC alpha 1.0 (its strongest constraint) on halfcheetah-medium-replay stands still
      (2.2 at every evaluation to 30k steps, 8.7 at 50k; whole run 3.7) where alpha 2.5
      reaches 45.9, as BC does on this file (2.3, the baselines report). Likely, not
      checked: the stronger behaviour-cloning term pulls it toward the mean action over the
      file's mixture, as it does BC. Its actions sit at -0.94 nats against the data's -2.10.
    - >
      On halfcheetah-medium-replay too, the measured strength moves the way each knob says
      (data -2.10 nats): TD3+BC alpha 1.0 and 4.0 at -0.94 and -1.36, SPOT lambda 0.1, 0.2
      and 0.5 at -2.84, -1.94 and -1.44, PLAS latent bounds 1.0 and 3.0 at -3.80 and -9.15.
      The scores barely move with it: SPOT 48.4, 48.9, 45.4 and TD3+BC alpha 4.0 45.9 at 50k
      steps; PLAS 36.4, 37.4, 38.0 at bounds 1.0, 2.0, 3.0, against the paper's 40.7, 43.5,
      44.3.
    - >
      On this file the data's level is the mean over a mixture, and the gaps between methods
      come from its first half. Split by quarter of the file (a script outside the suite,
      with the same evaluation model, states and importance samples, which reproduces each
      run's `support.json`), the data's own actions score -5.55, -1.40, -1.02, -0.38 nats;
      the first quarter is the SAC run's random start. On the last quarter, where the data is
      the best policy's, every policy split this way is within 0.4 nats of the data but PLAS
      at bound 3.0 (-2.25): TD3+BC alpha 1.0 and 4.0 at 0.02 and -0.18, SPOT lambda 0.1, 0.2
      and 0.5 at -0.51, -0.19 and 0.01, PLAS bound 1.0 at -0.34. On the second quarter they
      spread: TD3+BC -1.57 and -2.28, SPOT -4.15, -2.85 and -2.13, PLAS -5.65 and -12.88.
      Likely, not checked: a policy that acts as the file's later, better policy does is off
      the data's density on the states where the data's policy was still poor, so on replay
      files this measure mostly says how a policy acts on the early states.
    - >
      SPOT on hopper-medium: lambda 0.05 (its weakest constraint here) falls over. It scored
      1.1 to 2.9 at five of its ten evaluations (25k to 40k steps and at 50k; 44.2 at 45k),
      whole run 15.8, where lambda 0.1, 0.2 and 0.5 end at 52.4, 47.4 and 41.1. Its mean Q
      reached 216 by 10k steps, against 68 for lambda 0.2, then levelled at about 313; its
      actions sit below the data (-0.36 nats against -0.07), where lambda 0.2 and 0.5 are
      at 0.20 and 0.23. Likely, not checked: the weak penalty lets the actor follow an
      overestimated Q off the data.
