# Gate c's actor-critic levers on one seed (issue 31), session 17, on the best world-model variant of the lever-conv
# spec (conv cell net, model lr 1e-3, event_frac 0.25 in the last imagination steps, exploration entropy 3e-3).
# Why: its critic's value of nearing the key climbed over the last ~3 steps only (value_ladder.py --by
# oracle/dist_to_key; flat beyond), and far from the key its failed episodes settled in 4-10 cells (reach_stats.py),
# so the question is whether value spreads further within 4000 updates when
#   * the critic learns 3x faster (1e-4 -> 3e-4; DreamerV3's 2023 default is 3e-5, the preset's 1e-4), or
#   * imagination runs twice as long from half as many starts (horizon 15 -> 30, imag_last 4 -> 2, events in the last
#     2 steps): the same imagined states per update, lambda-returns over twice the steps.
# (A first variant with the actor at 3e-4 too collapsed at once: policy entropy 1.11 -> 0.09 nats by 218 updates, no key
# in 6 episodes; stopped at 281 updates, its folder kept, and replaced by the critic alone.)
# Seed 0's shared stages of keychest-evidence-lever-conv.yaml (5000-step D_init), read in place (`shared_from`), so
# the variants compare with that spec's. Random acting on the same R_psi: 0.775 key episodes / 1000 steps, +0.253 std
# (benchmarks/random_reach.py --motif).
#   sensei experiment reports/cpu-reproduction/keychest-evidence-lever-ac.yaml     # resumes; skips finished trials
envs: [minihack:KeyChest]
methods: [motif]
seeds: [0]
steps: 64500
presets: [keychest, cpu-evidence]
overrides: [agent.model_lr=0.0001]   # the lever-conv spec's shared stages were made so; every variant sets 1e-3
variants:
  conv-lr1e-3-ev25last4-ent3e-3-critic3e-4: [agent.cell_net=conv, agent.model_lr=0.001, replay.event_frac=0.25, replay.event_last=4, behavior.entropy=0.003, agent.critic_lr=0.0003]
  conv-lr1e-3-ev25last2-ent3e-3-h30last2: [agent.cell_net=conv, agent.model_lr=0.001, replay.event_frac=0.25, replay.event_last=2, behavior.entropy=0.003, agent.horizon=30, agent.imag_last=2]
collect_steps: 5000
annotator: oracle
pairs: 2000
distill_epochs: 10
finetune_steps: 0
task: reward
cpus_per_trial: 1
retries: 1
shared_from: ~/sensei-runs/evidence/lever-conv
out: ~/sensei-runs/evidence/lever-ac   # outside the checkout
