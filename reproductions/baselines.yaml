# The baselines that share SPOT's behaviour VAE (BCQ, EMaQ, PLAS; issue 27), BEAR, CQL and BC
# (issue 28) beside TD3+BC and SPOT, on one harness: the same data views, trainer, evaluation
# and seeds. None of BCQ, EMaQ, PLAS or BEAR has author-published D4RL v2 numbers
# (specs/baselines.md section 9.3), so there is no paper column; each dataset's behaviour level
# stands beside the methods instead.
name: baselines
title: "BCQ, EMaQ, PLAS, BEAR, CQL and BC beside TD3+BC and SPOT"
description: >
  Each method with its authors' settings: BCQ with Phi 0.05 (its VAE trained jointly, 100
  candidates when acting), EMaQ with N = 10 on a frozen VAE (the suite's VAE behaviour model,
  not the paper's autoregressive one), PLAS with its latent bound 2.0, BEAR with eps 0.05 and
  the D4RL runs' kernel per environment (its VAE trained jointly, the argmax of Q1 over 100
  policy samples when acting), CQL(H) with the min-Q weight 5 of the authors' locomotion runs,
  TD3+BC with alpha 2.5, SPOT with the released per-dataset lambda, and behaviour cloning
  (TD3+BC's actor, the floor). BCQ, EMaQ, PLAS, BEAR and CQL see raw states, as their authors'
  code does; TD3+BC, SPOT and BC normalise them.
methods:
  - {key: td3_bc, algo: td3_bc, label: TD3+BC}
  - {key: spot, algo: spot, label: SPOT}
  - {key: bcq, algo: bcq, label: BCQ}
  - {key: emaq, algo: emaq, label: "EMaQ (VAE, N = 10)"}
  - {key: plas, algo: plas, label: PLAS}
  - {key: bear, algo: bear, label: BEAR}
  - {key: cql, algo: cql, label: CQL}
  - {key: bc, algo: bc, label: BC}
# The measured constraint strength of every run (spot.support), with Table 8's settings: the
# runs at each method's default knob are the same run directories in both specs, and a run's
# checkpoint (which the measurement reads) stays on the machine that trained it.
support: {states: 10000, samples: 100}
datasets:
  - hopper-medium
  - halfcheetah-medium-replay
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
    # BEAR's MMD-only and CQL's behaviour-cloning warm-ups end inside the 200 steps; CQL
    # draws 2 actions a set instead of 10, the behaviour VAEs are 64-64 and the minibatches
    # 64, so that every branch runs in seconds
    agent: {behavior_steps: 100, behavior_hidden: [64, 64], batch_size: 64, warmup_steps: 100,
            bc_steps: 100, num_random: 2}
  quick:
    description: >
      the zoo at full size, 2 seeds, 50k gradient steps; every behaviour model fitted 20k steps
      (SPOT's and EMaQ's 1e5 and PLAS's 5e5 in the paper profile), BEAR's MMD-only and CQL's
      behaviour-cloning warm-ups 10k steps (the authors' 40k in the paper profile; CQL's
      script notes 10k works as well) to fit a CPU
    data: "zoo/{env}-{level}"
    steps: 50000
    seeds: [0, 1]
    eval_every: 5000
    eval_episodes: 10
    agent: {behavior_steps: 20000, warmup_steps: 10000, bc_steps: 10000}
  paper:
    description: >
      D4RL v2 files, 1M gradient steps (BCQ's code default), 5 seeds; each method's own
      behaviour-model schedule (SPOT and EMaQ 1e5 steps, PLAS 5e5 at its rate 1e-4)
    data: "{env}-{level}-v2"
    steps: 1000000
    seeds: [0, 1, 2, 3, 4]
    eval_every: 5000
    eval_episodes: 10
# What was checked about the quick profile's runs that land far from the data's level or from
# the methods' published levels on D4RL's files, and what was found (the report's section).
findings:
  quick:
    - >
      50k gradient steps are 5% of the published protocol (1M), so no score here is a
      published level; on hopper-medium (data 46.1) BC, TD3+BC, SPOT and EMaQ end within 5 of
      the data, below D4RL's hopper-medium-v2 levels (BC 52.9, TD3+BC 59.3, SPOT 86.0, BCQ
      59.5, PLAS 55.0). For SPOT the released lambda (0.1, tuned on D4RL's file) is also too
      weak on the zoo's file: `reports/spot_lambda/quick/` has lambda 1.0 at 55.2 ± 7.2
      against the released 39.9 ± 13.4 (100k steps).
    - >
      PLAS and BEAR on hopper-medium end far above the data (46.1) and above the paper's
      numbers for them on D4RL's file after 1M steps (Table 8 at the same knobs: PLAS 55.0 ±
      3.2, BEAR 51.9 ± 2.8): PLAS 96.5 and 68.1, BEAR 82.4 and 75.4 at 50k steps. Checked in
      their metrics: no single lucky evaluation (BEAR's seeds scored 71 to 82 at each of the
      last three, PLAS's seed 0 76 to 96), but all four rose through the run, from 18 to 47 at
      10k to 30k steps, with their mean Q still rising at the end (266 to 284 at 50k, up 3 to
      4 over the last 5k steps), so the whole-run means (BEAR 48.0, PLAS 43.0) are near the
      data. BEAR's dual sits at its clamp from 10k steps on (alpha = e^10) with the MMD at 0.13
      to 0.16 against its eps of 0.05: the constraint is as tight as the clamp lets it be and
      never met. Not checked: whether the scores hold to 1M steps, where the paper's are taken.
    - >
      BC on halfcheetah-medium-replay (2.3 against the data's 17.5; D4RL's BC 36.6): the
      cheetah stands still at every evaluation while the loss has settled. The zoo's file is
      80k rows (D4RL's 202k) whose first quarter is the SAC run's random start (reward per row
      by quarter -0.24, 1.10, 2.66, 4.06); BC on the file's last 40k rows scored 38.3, on the
      whole file 2.2 (20k steps, one seed, a script outside the suite): the regression to the
      mean action over that mixture, not the method (docs/results.md).
    - >
      EMaQ on halfcheetah-medium-replay stands still the same way (2.1 at every evaluation, both
      seeds). Checked on seed 0's checkpoint at 30k steps, 1,000 dataset states from each end
      of the file: its VAE's 10 samples per state spread by 0.07 (first quarter) and 0.014
      (last quarter) in action units, against the data's spread of 0.61 and 0.74 across
      states: the max over 10 near-identical samples is about the VAE's mode, so EMaQ acts
      much as a cloner of that mode would, and BC fails on this mixture (above). On the
      random start's states its actions are small (mean |a| 0.21 against the data's 0.53).
      Not checked yet: whether the prior unclipped (BCQ's clip to [-0.5, 0.5] is kept
      here), more samples, or the paper profile's 1e5 behaviour steps (20k here) widen it.
    - >
      BEAR on halfcheetah-medium-replay stands still the same way on both seeds (2.2 ± 0.0):
      seed 0 scored 12.8 at 5k steps, inside its MMD-only warm-up, seed 1 6.8, then both 2.2 at
      every evaluation from 10k to 50k. From 10k on their duals sit at the clamp (alpha =
      e^10), the MMD rises from 0.13 to 0.18 against eps 0.05, and the actor's loss at 50k
      (2,735 and 2,674) is nearly all alpha x (MMD - eps) against a mean Q of 184 and 190: the
      policy is held to its VAE's samples as a cloner is to the data, and BC fails on this
      file's mixture (above).
    - >
      BCQ on halfcheetah-medium-replay ends at 38.0 and 40.9 (39.4 ± 1.5), beside the paper's
      40.0 ± 1.6 for BCQ at the same Phi (0.05) on D4RL's file after 1M steps (Table 8). Both
      seeds stood still (about 2.2) until 25k and 10k steps, then climbed within 10k steps, so
      their last-10 means (21.5 ± 6.4) carry that start. Each trained in three sittings, killed
      and resumed from its checkpoints (`segments.json` in each run).
    - >
      CQL on hopper-medium ends at 50.4 and 49.8 (50.1 ± 0.3), near the data's 46.1 and below
      D4RL's CQL level on hopper-medium-v2 (58.5, the IQL paper's Table 1, after 1M steps).
      Its scores swing between evaluations: seed 1 scored 89.1 at 15k steps and 73.3 at
      45k, and its whole-run mean (57.8) is above its last evaluation; seed 0's is 46.5.
      Checked in their metrics: no divergence; the mean Q climbs smoothly to 249 and 250 at
      50k steps (still rising, up 7 over the last 5k), the CQL penalty falls from 14.3
      to 8.1 and 8.2, and the entropy sits at its target (-3.0, minus the action dimension)
      from 25k steps on, with alpha at 0.21 to 0.25. Its actions score 0.00 and 0.05 nats
      on the support measure (data -0.07), as close to the data as TD3+BC's and BCQ's. Not
      checked: whether the score reaches 58.5 by 1M steps. Seed 1 trained in three sittings
      (killed and resumed from its checkpoint twice, on two threads and then one;
      `segments.json`).
    - >
      TD3+BC on halfcheetah-medium-replay ends at 45.9 and 14.9: the evaluations of seed 1
      spread by 19.4 over their 10 episodes (some episodes go nowhere), and
      `reports/spot_td3bc/quick/` has it at 34.6 ± 10.4 after 100k steps (D4RL's 44.6):
      unstable on this file at this length, not a divergence (its Q estimate climbs
      smoothly to 146).
