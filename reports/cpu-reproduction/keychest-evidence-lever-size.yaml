# Gate c's size levers on one seed (issue 31), session 19: the two the issue names that no gate-c run had tried,
# the latent size and the width, each on the best variant so far (keychest-evidence-lever-unimix.yaml's
# conv-lr1e-3-ev25last4-ent3e-2-unimix0.5: 0.729 key episodes / 1000 steps against random acting's 0.775 on the
# same R_psi, R_psi per frame +1.690 std against +1.154).
# - latent32: the RSSM's stochastic state back at tiny's / the paper's 32 x 32 categoricals (the preset's 16 x 16
#   was a cut for speed, measured 2.4x cheaper at B16 in the p2e + task-policy update; never checked for learning).
# - units512: every MLP (heads, prior / posterior, actor, critic) 512 wide instead of tiny's 256.
# Seed 0's shared stages of keychest-evidence-lever-discount.yaml, read in place (`shared_from`).
#   sensei experiment reports/cpu-reproduction/keychest-evidence-lever-size.yaml     # resumes; skips finished trials
envs: [minihack:KeyChest]
methods: [motif]
seeds: [0]
steps: 64500
presets: [keychest, cpu-evidence]
overrides: [agent.model_lr=0.0001]   # as the shared stages were made; every variant sets 1e-3
variants:
  conv-lr1e-3-ev25last4-ent3e-2-unimix0.5-latent32: [agent.cell_net=conv, agent.model_lr=0.001, replay.event_frac=0.25, replay.event_last=4, behavior.entropy=0.03, behavior.unimix=0.5, agent.stoch=32, agent.classes=32]
  conv-lr1e-3-ev25last4-ent3e-2-unimix0.5-units512: [agent.cell_net=conv, agent.model_lr=0.001, replay.event_frac=0.25, replay.event_last=4, behavior.entropy=0.03, behavior.unimix=0.5, agent.units=512]
collect_steps: 5000
annotator: oracle
pairs: 2000
distill_epochs: 10
finetune_steps: 0
task: reward
cpus_per_trial: 1
retries: 1
shared_from: ~/sensei-runs/evidence/lever-discount
out: ~/sensei-runs/evidence/lever-size   # outside the checkout
