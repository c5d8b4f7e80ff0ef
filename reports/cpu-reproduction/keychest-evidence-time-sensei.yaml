# Gate a's whole-run clock for SENSEI itself (issue 31), session 19: one 4000-update KeyChest exploration run at the
# preset (the ensemble, R_psi scoring and acting included) alone on the 2 cores, nothing else running. Until now only
# motif (no ensemble, 37.7 min alone) and random runs had been timed whole.
# Seed 0's shared stages of keychest-evidence-lever-discount.yaml, read in place (`shared_from`); the variant puts
# the world model's learning rate back to the preset's 1e-3 (the shared stages were made at 1e-4).
#   sensei experiment reports/cpu-reproduction/keychest-evidence-time-sensei.yaml     # resumes; skips finished trials
envs: [minihack:KeyChest]
methods: [sensei]
seeds: [0]
steps: 64500
presets: [keychest, cpu-evidence]
overrides: [agent.model_lr=0.0001]   # as the shared stages were made
variants:
  preset: [agent.model_lr=0.001]
collect_steps: 5000
annotator: oracle
pairs: 2000
distill_epochs: 10
finetune_steps: 0
task: reward
cpus_per_trial: 2            # alone: the clock is gate a's "on 2 cores"
retries: 1
shared_from: ~/sensei-runs/evidence/lever-discount
out: ~/sensei-runs/evidence/time-sensei   # outside the checkout
