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
