# Figure 3 of the SPOT paper: the inference time of one full 1000-step HalfCheetah trajectory
# for each method, models of equal size. A measurement, not a grid of training runs: `spot
# reproduce figure3` times each method's deterministic action through `spot.bench` in the
# simulator and writes one file per method under runs/measurements/.
name: figure3
kind: inference
title: "Figure 3: inference time of a 1000-step HalfCheetah trajectory"
description: >
  Each method acts as its evaluation does: BCQ as the argmax of Q1 over N = 100 perturbed VAE
  samples, EMaQ over N = 100 VAE samples, BEAR over p = 10 policy samples, PLAS by decoding
  its latent action, TD3+BC and SPOT with their actor alone. Equal model size: every actor,
  critic and perturbation network is 256-256 (BCQ's, EMaQ's and PLAS's authors use 400-300)
  and every VAE 750-750, so the differences come from what each method computes per action.
  The paper measured on a TITAN V GPU; `--device cuda` measures the same on a GPU.
env: halfcheetah
methods:
  - {key: bcq, algo: bcq, label: "BCQ (N = 100)", config: {hidden: [256, 256], eval_samples: 100}}
  - {key: plas, algo: plas, label: PLAS, config: {hidden: [256, 256]}}
  - {key: emaq, algo: emaq, label: "EMaQ (N = 100)", config: {hidden: [256, 256], eval_samples: 100}}
  - {key: bear, algo: bear, label: "BEAR (p = 10)", config: {eval_samples: 10}}
  - {key: td3_bc, algo: td3_bc, label: TD3+BC}
  - {key: spot, algo: spot, label: SPOT}
profiles:
  smoke:
    description: 1 trajectory per method; checks the pipeline, not the times
    trajectories: 1
    warmup: 5
  quick:
    description: the paper's 100 trajectories per method, every core's threads
    trajectories: 100
    warmup: 100
  paper:
    description: the paper's 100 trajectories per method; meant for --device cuda, as the paper's TITAN V
    trajectories: 100
    warmup: 100
