# Gate c of issue 31: does pure Motif follow an oracle-distilled R_psi at the evidence preset? motif vs random
# on MiniHack KeyChest, 4000 updates per run (64.5K steps), 3 seeds, each with its own D_init, labels and R_psi.
# The first part of keychest-evidence.yaml (issue 32): the same trials in the same folder, so they count there.
#   sensei experiment reports/cpu-reproduction/keychest-evidence-gate.yaml     # resumes; skips finished trials
envs: [minihack:KeyChest]
methods: [motif, random]
seeds: [0, 1, 2]
steps: 64500
presets: [keychest, cpu-evidence]  # the paper's KeyChest weights, then the evidence preset's model and batch
overrides: [agent.model_lr=0.0001]   # the preset's model lr until session 15 (now 1e-3), pinned
collect_steps: 5000
annotator: oracle
pairs: 2000
distill_epochs: 10
finetune_steps: 0            # set once scratch DreamerV3's onset of success on KeyChest is measured
task: reward
cpus_per_trial: 2            # one trial at a time on the 2 cores: each run is timed alone
retries: 1
out: ~/sensei-runs/evidence/keychest   # outside the checkout: it outlives a session
