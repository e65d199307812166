# Table 7 of the SPOT paper (supplementary material): ablations of SPOT's components, each a
# variant of the same agent. Scores are D4RL-normalised, mean and std over seeds.
name: table7
title: "Table 7: ablation of SPOT's components"
description: >
  SPOT against four ablations: a tanh-Gaussian behaviour model instead of the VAE, the actor
  loss without Q normalisation, and SAC as the base learner without and with the entropy term.
  Each variant uses the released per-dataset lambda. Without Q normalisation that lambda
  weighs the density term against Q values in the hundreds on the locomotion datasets, so the
  variant is close to unconstrained TD3; the paper's column for it, near SPOT's, suggests a
  lambda retuned for the raw Q scale, which the released code does not give (nor do the
  paper's sections the suite draws on). The Gaussian and SAC-based variants are not in the
  released code: their definitions here are the suite's own (spot/agent.py).
methods:
  - {key: gaussian, algo: spot, label: Gaussian, config: {variant: gaussian}, paper: gaussian}
  - {key: no_qnorm, algo: spot, label: "w/o Q norm", config: {variant: no_qnorm}, paper: wo_qnorm}
  - {key: stochastic, algo: spot, label: "Stochastic w/o ent", config: {variant: stochastic}, paper: stoch_wo_ent}
  - {key: stochastic_entropy, algo: spot, label: "Stochastic w/ ent", config: {variant: stochastic_entropy}, paper: stoch_w_ent}
  - {key: spot, algo: spot, label: SPOT, config: {}, paper: spot}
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
  - antmaze-umaze
  - antmaze-umaze-diverse
  - antmaze-medium-play
  - antmaze-medium-diverse
  - antmaze-large-play
  - antmaze-large-diverse
paper:
  file: paper/table7_ablation.csv
  suffix: "-v2"
  seeds: 5
figure: bars
profiles:
  smoke:
    description: >
      every locomotion cell on tiny random-policy zoo data, every AntMaze cell on tiny zoo
      AntMaze data (2,000 rows of the recipe, once the zoo ships its AntMaze controller);
      checks the pipeline, not scores
    data: "zoo/{env}-random"
    size: 2000
    steps: 200
    seeds: [0]
    eval_every: 100
    eval_episodes: 2
    agent: {behavior_steps: 100}
    families:
      antmaze: {data: "zoo/{env}-{level}", eval_episodes: 1}
  quick:
    description: >
      the zoo at full size, 2 seeds, 50k steps, behaviour models 20k steps; on the AntMaze
      rows SPOT alone. The four variants there would add about 24 core-hours on this
      2-core CPU (twice the rest of the AntMaze rows), and at 50k steps, 5% of the paper's
      1M, SPOT itself and the authors' code on the same file score 0 on AntMaze (the
      findings), so the variants' cells could not tell the components apart; the paper
      profile runs them
    data: "zoo/{env}-{level}"
    steps: 50000
    seeds: [0, 1]
    eval_every: 5000
    eval_episodes: 10
    agent: {behavior_steps: 20000}
    families:
      antmaze: {methods: [spot]}
  paper:
    description: >
      the paper's protocol on D4RL v2 files (1M steps, 1e5 behaviour steps, 5 seeds; AntMaze
      evaluated over 100 episodes every 50k steps, as the authors' code does)
    data: "{env}-{level}-v2"
    steps: 1000000
    seeds: [0, 1, 2, 3, 4]
    eval_every: 5000
    eval_episodes: 10
    families:
      antmaze: {eval_every: 50000, eval_episodes: 100}
findings:
  quick:
    - >
      AntMaze, on the regenerated files (recipe 2: the version-4 controller, D4RL's goal noise):
      SPOT scores 0 at every evaluation from 5k to 50k steps on all six rows, in both seeds
      (their logged Q within 1 of each other at 50k on each row), rows whose files' episodes
      reach the evaluation goal in 94.6% (umaze), 23.6% (umaze-diverse), 19.8% (medium-play),
      6.8% (medium-diverse), 12.8% (large-play) and 4.9% (large-diverse). Its logged mean Q (at
      the data's actions) on umaze falls from -5.3 at 5k to -22.3 at 50k; on the other five,
      where far fewer rows lie near the goal, from -8.6 to -9.7 at 5k to between -64.5 and -68.6
      at 50k, still falling by 3.5 to 4 over the last 5k steps towards the -100 that a goal
      never reached is worth at discount 0.99 (SPOT's AntMaze reward is 0 at the goal and -1
      elsewhere). A yardstick run of the authors' code on the same file (thuml/SPOT at 4be91cc,
      its SPOT.py and vae.py unmodified, run outside the repository: its VAE by train_vae.py's
      loop without state normalisation for 20k steps, as this profile's; main.py's AntMaze
      settings from configs/offline/antmaze-umaze.yml and its reward where(r = 1, 0, -1);
      evaluated in the suite's env, 10 episodes every 5k steps) also scores 0 at every
      evaluation to 50k, with Q at its policy's actions on a batch of the data's states -5.7 at
      5k, -9.7 at 10k and -21.1 at 50k, beside the suite's -5.3, -9.7 and -22.3 (not the same
      measure, the same course). So at 50k steps the 0 is SPOT's own on this data, not the
      suite's; the paper's 93.5 is at 1M steps.
    - >
      AntMaze, on the first zoo/antmaze-umaze (recipe 1: the version-3 controller,
      gymnasium-robotics' goal noise, rewards at the goal cell's centre; its episodes reached
      the evaluation goal in 91%; regenerated since, so these runs are kept apart in
      runs/antmaze-recipe1/ and the table's AntMaze cells train again): SPOT scored 0 at every
      evaluation of both seeds over the profile's 50k steps, and 0 at every 25k steps up to
      150k in a longer run of seed 0 (runs/antmaze-recipe1/spot-antmaze-umaze-s0-11d10013, 10
      episodes each), while BC on the same file reached 60 at 50k steps and 20 to 80 from 75k
      to 150k (runs/antmaze-recipe1/bc-antmaze-umaze-s0-24936856). SPOT's mean Q was still falling (-33 at 50k steps, -40
      at 100k, -43 at 150k). At 150k its critic tells the goal's end from the start's (Q of
      the data's actions against their discounted Monte-Carlo return in the file, 4,096 rows:
      correlation 0.76 over all, 0.53 within 1 m of the goal and 0.55 on the start's arm),
      but the value of the goal has not reached the start: within 1 m of the goal (half the
      rows, as the ants stay there once they reach it) Q is -16 against a return of -24, on the
      start's arm 9 to 12 m from it -96 against -87, near the floor of -100 that a goal never
      reached is worth at discount 0.99. Q hardly varies with the action (on the same rows, the
      mean Q of the data's actions, the policy's and the zero action: -42.4, -41.9, -42.5); at
      the policy's actions the normalised Q term's action gradient and the density penalty's
      are the same size (0.035 and 0.037 a row), its actions sit nearer the VAE's mode than
      the data's own (negative ELBO 0.09 against 0.16), and the ant walks 2 to 6 m from the
      start and stops without falling. The file was the evaluation env's: set to its recorded states, the env
      reproduces its observations and next observations (a test checks it). 50k steps are 5% of
      the paper's 1M; on AntMaze the quick profile checks the pipeline, not SPOT's level.
