# The CPU reproduction at the evidence preset (issue 32), MiniHack KeyChest: 5 methods x 3 seeds, 4000 updates
# per exploration run (64.5K steps: a 500-step prefill, then train ratio 128 at B64 x T32, 16 env steps per
# update), each seed with its own D_init (Plan2Explore), oracle labels and R_psi. The same model, batch, ratio and steps for every method.
# keychest-evidence-gate.yaml was its first part (motif and random, gate c of issue 31) while the preset's model
# lr was 1e-4; at the preset's 1e-3 (session 15) its trials are not this spec's, so the folder is a new one.
# Run from a frozen copy of the commit named in reports/cpu-reproduction.md, with its own venv:
#   sensei experiment reports/cpu-reproduction/keychest-evidence.yaml            # resumes; skips finished trials
#   sensei experiment reports/cpu-reproduction/keychest-evidence.yaml --report   # the tables and plots only
envs: [minihack:KeyChest]
methods: [sensei, sensei@authors, p2e, motif, random]
method_overrides: {sensei@authors: [behavior.variant=authors]}
seeds: [0, 1, 2]
steps: 64500
presets: [keychest, cpu-evidence]  # the paper's KeyChest weights, then the evidence preset's model and batch
overrides: []
collect_steps: 20000         # at 5000 two seeds' R_psi could not carry the gate; at 20000 seeds 0 and 1 follow the oracle (session 16)
annotator: oracle
pairs: 2000
distill_epochs: 10
finetune_steps: 0            # set once scratch DreamerV3's onset of success on KeyChest is measured
task: reward
cpus_per_trial: 2            # one trial at a time on the 2 cores: each run is timed alone
retries: 1
out: ~/sensei-runs/evidence/keychest-lr1e-3   # outside the checkout: it outlives a session
