# behavior.variant=offset_free: behavior.r_dis=std, behavior.switch_on=reward, behavior.threshold=standardized, behavior.continuation=mode, motif.normalize=False, motif.center=True; set explicitly: motif.clip=100.0
# this start: agent.precision=auto: bf16 (AMD EPYC, avx512_bf16: bf16 matmul 3.6x fp32); agent.compile=false
env:
  id: minihack:KeyChest
  num_envs: 1
  parallel: false
  seed: 0
  max_steps: 800
  obs: symbolic
  kwargs: {}
agent:
  size: tiny
  deter: 256
  units: 256
  layers: 2
  cnn_depth: 16
  stoch: 16
  classes: 16
  cell_net: mlp
  unimix: 0.01
  bins: 255
  free_nats: 1.0
  dyn_scale: 0.5
  rep_scale: 0.1
  model_lr: 0.001
  model_eps: 1.0e-08
  model_grad_clip: 1000.0
  actor_lr: 0.0001
  critic_lr: 0.0001
  ac_eps: 1.0e-05
  ac_grad_clip: 100.0
  horizon: 15
  imag_last: 4
  discount: 0.997
  lambda_: 0.95
  entropy: 0.0003
  slow_critic_fraction: 0.02
  slow_critic_every: 1
  retnorm_low: 5.0
  retnorm_high: 95.0
  retnorm_decay: 0.99
  ensemble_size: 8
  ensemble_units: 256
  ensemble_layers: 2
  ensemble_lr: 0.0001
  ensemble_eps: 1.0e-05
  ensemble_grad_clip: 100.0
  batch_size: 64
  batch_length: 32
  train_ratio: 128.0
  device: auto
  threads: 2
  precision: auto
  compile: false
  compile_min_updates: 1000
  compile_pieces:
  - world_model
  - ensemble
  - imagine
  compile_cache: null
  channels_last: true
  actor_grad_cont: backprop
  task_heads: []
behavior:
  name: sensei
  chi: 0.0
  beta: 1.0
  alpha_explore: 0.25
  beta_explore: 1.0
  alpha_go: 1.0
  beta_go: 0.05
  quantile: 0.9
  quantile_ema: 0.99
  task_policy: false
  variant: offset_free
  r_dis: null
  switch_on: null
  threshold: null
  continuation: null
  min_spread: 0.0
  normalize_weights: true
  entropy: null
  unimix: null
replay:
  capacity: null
  chunk: 256
  frame_every: 1
  event_frac: 0.0
  event_last: 0
  event_ahead: 0
motif:
  checkpoint: /root/sensei-runs/evidence/lever-discount/minihack_KeyChest/shared-s0/motif
  normalize: null
  clip: 100.0
  center: null
  allow_env_mismatch: false
run:
  steps: 64500
  prefill: 500
  log_every: 1000
  eval_every: 0
  eval_episodes: 1
  eval_seed: 10000
  eval_actions: sample
  checkpoint_every: 2000
  seed: 0
  progress: false
  initial_dataset: false
  task: reward
  report_every: 0
  logger: tensorboard
  wandb_project: sensei
annotate:
  annotator: openai
  job: null
  pairs: 1000
  seed: 0
  views:
  - main
  train_view: null
  contrastive: 0.0
  contrastive_threshold: 0.0
  same_episode: false
  prompt: null
  concurrency: 16
  limit: null
  model: gpt-4o
  base_url: null
  api_key_env: OPENAI_API_KEY
  temperature: 0.2
  detail: low
  image_format: png
  jpeg_quality: 90
  max_tokens: null
  timeout: 60.0
  retries: 6
  rate_limit: null
  prices: null
  model_path: null
  device: auto
  margin: 0.0
  progress: true
distill:
  epochs: 50
  batch_size: 32
  lr: 0.0001
  weight_decay: 1.0e-05
  channels_max: 64
  pool: 4
  use_vector: true
  val_fraction: 0.1
  seed: 0
  eval_batch_size: 256
  device: cpu
  grid_batch_size:
  - 32
  - 64
  grid_lr:
  - 0.0001
  - 3.0e-05
  - 1.0e-05
  grid_weight_decay:
  - 0.0
  - 1.0e-05
  - 0.0001
  grid_channels_max:
  - 64
pipeline:
  collect_steps: 5000
  explore_steps: 5000
  finetune_steps: 2000
  baselines:
  - p2e
  seeds:
  - 0
  task: reward
baseline:
  n_steps: 128
  batch_size: 256
  n_epochs: 4
  learning_rate: 0.00025
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.1
  ent_coef: 0.01
  vf_coef: 0.5
  max_grad_norm: 0.5
  cnn_features: 256
  use_vector: true
  rnd_ext_coef: 0.0
  rnd_int_coef: 1.0
  rnd_gamma: 0.99
  rnd_episodic: false
  rnd_lr: 0.0001
  rnd_features: 512
  rnd_update_proportion: 1.0
  rnd_obs_clip: 5.0
