# Named presets: dotted keys (as `--set` takes them) applied on top of the defaults, in the order
# written. `include: [a, b]` applies presets a then b first (as `--preset a --preset b`), so the
# keys written after it win. `sensei config --preset NAME` prints what a preset resolves to.
#
# Paper values from the hyperparameter table (KeyRoom / KeyChest); CPU presets shrink the model
# and the run. Numbers with an exponent need a dot (1.0e-4): YAML 1.1 reads 1e-4 as text.

default: {}

debug:
  agent.size: debug
  agent.batch_size: 4
  agent.batch_length: 16
  agent.train_ratio: 32
  agent.ensemble_size: 4
  agent.horizon: 8
  run.prefill: 64
  run.checkpoint_every: 200
  run.log_every: 100

tiny:
  agent.size: tiny
  agent.batch_size: 16
  agent.batch_length: 64
  agent.train_ratio: 64

# The paper's runs. Weights as source / go-explore pairs; "paper" is its hyperparameter table,
# "authors" their public configs (as read in the review of issue 10). Where they disagree the
# preset follows the authors (the published numbers came from their code) and says so.
keyroom:  # paper table and authors agree on every value set here
  env.id: minihack:KeyRoom-S15
  env.max_steps: 600
  agent.size: S
  agent.train_ratio: 512
  behavior.name: sensei
  behavior.quantile: 0.90
  behavior.chi: 0.0
  behavior.alpha_explore: 0.3
  behavior.beta_explore: 1.0
  behavior.alpha_go: 1.0
  behavior.beta_go: 0.1
  motif.clip: 100.0  # authors' MiniHack wrapper (a standardised r_sem, variant=paper, never reaches it)
  run.steps: 500000

keychest:  # paper table and authors agree on every value set here
  env.id: minihack:KeyChest
  env.max_steps: 800
  agent.size: S
  agent.train_ratio: 512
  behavior.name: sensei
  behavior.quantile: 0.90
  behavior.chi: 0.0
  behavior.alpha_explore: 0.25
  behavior.beta_explore: 1.0
  behavior.alpha_go: 1.0
  behavior.beta_go: 0.05
  motif.clip: 100.0  # authors' MiniHack wrapper
  run.steps: 500000

# CPU-sized versions of the MiniHack presets and a MiniGrid one with the same SENSEI weights.
keyroom-tiny:
  include: [keyroom, tiny]
  run.steps: 50000

keychest-tiny:
  include: [keychest, tiny]
  run.steps: 50000

minigrid-tiny:
  include: [keychest, tiny]
  env.id: minigrid:DoorKey-5x5
  env.max_steps: 100
  run.steps: 20000

# Experiment-sized (issue 11, measured on the 2-core CPU; benchmarks/README.md "Experiment presets"):
# the `tiny` model with a B8 x T32 batch at train ratio 12, bf16 where the CPU multiplies it natively (AMX;
# `auto` measures, else fp32), sized so that a 20K-step
# exploration run on minigrid:DoorKey-8x8 fits in 15 minutes on 2 cores (measured: 11.6). An exploration
# preset: DreamerV3 does NOT learn the learning check (minigrid:Empty-5x5) in 16K steps at this config;
# downstream tasks on a CPU need the learning check's batch and ratio. Combine with an env preset or --env.
cpu:
  include: [tiny]
  agent.batch_size: 8
  agent.batch_length: 32
  agent.train_ratio: 12
  agent.precision: auto
  run.prefill: 1000
  run.log_every: 1000
  run.checkpoint_every: 2000

# Its counterpart for learning a task on a CPU: the benchmarks' learning-check config (tiny, B16 x T32,
# train ratio 128, bf16 where the CPU has it), measured to solve minigrid:Empty-5x5 from scratch by 6.3K
# steps (~35 min, 2 cores).
cpu-task:
  include: [tiny]
  agent.batch_length: 32
  agent.train_ratio: 128
  agent.precision: auto
  run.prefill: 500

# The evidence preset (issue 31): MiniHack / MiniGrid exploration and finetuning on a CPU. What it changes from
# the paper, each measured (benchmarks/README.md "Evidence preset", AMD EPYC with avx512_bf16, 2 threads, the
# p2e + task-policy update of update_speed.py on KeyChest's spaces at B16 x T32):
# - env.obs symbolic: the world model reads the 5x5 (MiniHack) / 7x7 (MiniGrid) crop as cell ids (one-hot in,
#   a categorical per cell out) instead of the 64x64 image; frames are still rendered for the VLM, R_psi, the
#   oracle and every picture. Symbolic alone: 7.2 -> 5.3 s per update (fp32).
# - agent.imag_last 4: imagination starts from the last 4 states of each sequence, 64 starts instead of 512
#   (DreamerV3's imag_last): 5.3 -> 1.1 s. 8 starts per sequence cost 0.44 s (bf16), 2 bought nothing more.
# - agent.stoch / classes 16 x 16 latents instead of 32 x 32 (a 25-cell crop of ~30 kinds): 1.1 -> 0.47 s fp32.
# - learning in a few thousand updates (gate b, DreamerV3 from scratch on minigrid:DoorKey-5x5): at B16 x T32,
#   ratio 128 or 32, DoorKey was not solved in 3000 updates (the actor stayed uniform); batch 32 x 32 (at ratio
#   64: the same 16 env steps per update as ratio 32 at B16) started it (55% of the sampled episodes at the goal
#   by 3000 updates, eval 0), and actor / critic lr 1e-4 instead of DreamerV3's 3e-5 on top solved seed 0 (eval
#   0.94 of an optimum of 0.96 at 2843 updates) but not seed 1 (eval 0; lr 3e-4 did not either: 15% sampled
#   success); batch 64 x 32 at ratio 128 (still 16 env steps per update) with lr 1e-4 solved both seeds, at 2343
#   / 2468 updates, and Empty-5x5 at 1343 / 1468 (B64 at lr 3e-5 had not left the uniform policy by 2093). The
#   batch costs: 0.95 s per update (bf16) against 0.48 at B32 and 0.36 at B16; still 8x faster than cpu-task's.
# - agent.model_lr 1e-3 instead of DreamerV3's 1e-4 (sessions 14-15): on 128K steps of random KeyChest data the
#   crop's loss falls 6.6x faster (0.88 against 5.85 nats at 1500 updates), and the chest (51% of its cells against
#   0) and the doors are decoded where at 1e-4 they are read as floor and wall; DreamerV3 from scratch then solves
#   DoorKey-5x5 at 718 / 718 updates (seeds 0 / 1; at 1e-4: 2343 / 2468) and Empty-5x5 at 468 / 343 (1343 / 1468).
#   Its cost per update is the same. The loss fell monotonically in every check; DreamerV3's 1e-4 is for ~30x
#   this budget.
# - the rest as cpu-task (tiny sizes, T32, 8 ensemble members, horizon 15).
# precision auto: bf16 where the CPU multiplies it natively, else fp32.
# run.eval_actions sample: evaluations sample the task policy, as DreamerV3's eval does (the mode of a policy
# still close to uniform walks in circles: DoorKey's eval was 0 while 55% of its sampled episodes succeeded).
# Gate c (pure Motif above random acting on KeyChest, 4000 updates) does not hold here: Motif settles by the
# chest without the key (seed 0: 0.155 key episodes per 1000 steps, random 0.85). behavior.entropy 3e-3 raised
# it to 0.57 (seed 1: 0.39), still below random; not part of the preset until a lever passes the gate.
# Why (session 12): after 4000 updates the world model's prior, given the move onto an adjacent key, predicts
# the pickup in ~10% of samples (the rule held 37 of 37 times in the replay), so imagination never fetches
# it; free nats 0.1, 32x32 latents and model lr 3e-4 did not change that (benchmarks/wm_key_check.py).
# Sessions 13-15: at model lr 1e-4 the posterior does not decode the key at all; a conv cell net at lr 1e-3 reads
# it on the run's replay, but in a run (seed 0) Motif's policy still collapsed onto the chest first (0.093 key
# episodes per 1000 steps; random acting on that R_psi 0.775). Session 16: with the entropy bonus 3e-3 it fetched
# the key 0.450 per 1000 steps, and 0.527 with replay.event_frac 0.25 placed where imagination starts
# (replay.event_last 4; R_psi +0.33 std against random's +0.25): still below random on keys. agent.cell_net conv
# and replay.event_frac / event_last are levers under test, not part of the preset.
cpu-evidence:
  include: [tiny]
  env.obs: symbolic
  agent.batch_size: 64
  agent.batch_length: 32
  agent.train_ratio: 128
  agent.imag_last: 4
  agent.stoch: 16
  agent.classes: 16
  agent.actor_lr: 1.0e-4
  agent.critic_lr: 1.0e-4
  agent.model_lr: 1.0e-3
  agent.precision: auto
  run.prefill: 500
  run.eval_actions: sample
  run.log_every: 1000
  run.checkpoint_every: 2000

# The paper's heavy envs (hyperparameter table). Robodesk's four variants, left to right: GPT-4
# annotations of Plan2Explore data with two cameras, GPT-4 with the right camera only, the oracle
# on Plan2Explore data, the oracle on CEE-US data; size M, 1M steps, 250 agent steps at action
# repeat 2 (the env's defaults). Only the two-camera variant renders the left camera.
# The authors' config for the two-camera run agrees with the table (M, explore r_dis 1.0 / r_sem 0.1,
# go 0 / 1.0, k 0.75, action repeat 2) and adds R_psi clipped to +-200.
robodesk-gpt4-2cam:
  env.id: robodesk:desk
  env.max_steps: 250
  env.kwargs.action_repeat: 2
  agent.size: M
  agent.train_ratio: 512
  behavior.name: sensei
  behavior.quantile: 0.75
  behavior.chi: 0.0
  behavior.alpha_explore: 0.1
  behavior.beta_explore: 1.0
  behavior.alpha_go: 1.0
  behavior.beta_go: 0.0
  motif.clip: 200.0
  run.steps: 1000000

robodesk-gpt4-right:
  include: [robodesk-gpt4-2cam]
  behavior.quantile: 0.85
  env.kwargs.views: [right]

robodesk-oracle-p2x:
  include: [robodesk-gpt4-2cam]
  behavior.alpha_explore: 0.05
  env.kwargs.views: [right]

robodesk-oracle-ceeus:
  include: [robodesk-gpt4-2cam]
  behavior.quantile: 0.80
  behavior.alpha_explore: 0.01
  env.kwargs.views: [right]

# Pokemon Red: task-based exploration (chi = 1), size L, 750K steps; episode lengths follow the
# env's 1k/2k/4k/8k schedule, so no env.max_steps. The ROM comes from SENSEI_POKEMON_ROM or
# env.kwargs.rom. Paper and authors disagree: the paper's table gives
# k 0.6, explore r_dis 0.5 / r_sem 0.025, go r_dis 0.1 / r_sem 0.5; the authors' config has k 0.75,
# explore r_dis 0.5 / r_sem 1.0 / task 1.0 and go 0.5 / 1.0 / 1.0 (the same weights in both states,
# so the switch changes nothing there). The preset follows the authors.
pokemon:
  env.id: pokemon:red
  agent.size: L
  agent.train_ratio: 512
  behavior.name: sensei
  behavior.quantile: 0.75
  behavior.chi: 1.0
  behavior.alpha_explore: 1.0
  behavior.beta_explore: 0.5
  behavior.alpha_go: 1.0
  behavior.beta_go: 0.5
  behavior.beta: 0.5  # the Plan2Explore baseline there: r + 0.5 r_dis (paper and authors)
  run.steps: 750000

# `sensei demo`: SENSEI vs Plan2Explore on a small MiniGrid task with the oracle annotator, sized
# for a 2-core CPU (about 12 minutes; see README). `sensei demo` = `sensei pipeline --preset demo`.
demo:
  include: [tiny]
  env.id: minigrid:DoorKey-5x5
  env.max_steps: 100
  agent.batch_size: 8
  agent.batch_length: 32
  agent.train_ratio: 16
  agent.threads: 2
  run.prefill: 500
  run.log_every: 500
  run.checkpoint_every: 1000
  replay.frame_every: 1
  annotate.annotator: oracle
  annotate.pairs: 1500
  distill.epochs: 8
  pipeline.collect_steps: 3000
  pipeline.explore_steps: 4000
  pipeline.finetune_steps: 1500
  pipeline.baselines: [p2e]
  pipeline.seeds: [0]
