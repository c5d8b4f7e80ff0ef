# Gate c's mixing lever on one seed (issue 31), session 18: the exploration policy's own uniform share
# (`behavior.unimix`, new; DreamerV3 mixes 1%). Why (benchmarks/README.md "What a perfect R_psi follower without a
# map would reach"): a reference policy that walks onto the key whenever it is in view, and acts uniformly elsewhere,
# beats random acting on every seed (1.15-1.29 key episodes / 1000 steps against 0.78-0.87); given per-state noisy
# preferences beyond the view (`random_reach.py --field 0.6`: 1.48 nats per state, about the entropy the lever runs
# held) it only ties random acting (0.71-0.88), and mixed half with uniform acting (`--mix 0.5`) it beats it again
# (1.05-1.15). The lever runs' failed episodes drift by per-state loops, not by a global bias (reach_stats.py: their
# second halves' action frequencies are within 0.013-0.025 nats of uniform while they keep to 9-14 cells).
# Seed 0's shared stages of keychest-evidence-lever-discount.yaml, read in place (`shared_from`); random acting on
# that R_psi: 0.775 key episodes / 1000 steps, R_psi +1.154 std (benchmarks/random_reach.py --motif).
#   sensei experiment reports/cpu-reproduction/keychest-evidence-lever-unimix.yaml     # resumes; skips finished trials
envs: [minihack:KeyChest]
methods: [motif]
seeds: [0]
steps: 64500
presets: [keychest, cpu-evidence]
overrides: [agent.model_lr=0.0001]   # as the shared stages were made; every variant sets 1e-3
variants:
  conv-lr1e-3-ev25last4-ent3e-2-unimix0.5: [agent.cell_net=conv, agent.model_lr=0.001, replay.event_frac=0.25, replay.event_last=4, behavior.entropy=0.03, behavior.unimix=0.5]
  conv-lr1e-3-ev25last4-ent1e-2-unimix0.5: [agent.cell_net=conv, agent.model_lr=0.001, replay.event_frac=0.25, replay.event_last=4, behavior.entropy=0.01, behavior.unimix=0.5]
  # Added after the two above (session 18): their mixture was barely decisive near the key (1.46-1.47 nats at 1-2
  # steps from it, value_ladder.py), so the bonus that kept the unmixed policy decisive there (3e-3), mixed 0.5 and 0.7.
  conv-lr1e-3-ev25last4-ent3e-3-unimix0.5: [agent.cell_net=conv, agent.model_lr=0.001, replay.event_frac=0.25, replay.event_last=4, behavior.entropy=0.003, behavior.unimix=0.5]
  conv-lr1e-3-ev25last4-ent3e-3-unimix0.7: [agent.cell_net=conv, agent.model_lr=0.001, replay.event_frac=0.25, replay.event_last=4, behavior.entropy=0.003, behavior.unimix=0.7]
collect_steps: 5000
annotator: oracle
pairs: 2000
distill_epochs: 10
finetune_steps: 0
task: reward
cpus_per_trial: 1
retries: 1
shared_from: ~/sensei-runs/evidence/lever-discount
out: ~/sensei-runs/evidence/lever-unimix   # outside the checkout
