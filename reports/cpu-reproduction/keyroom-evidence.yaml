# The CPU reproduction at the evidence preset (issue 32), MiniHack KeyRoom-S15: 5 methods x 3 seeds, 4000 updates
# per exploration run (64.5K steps: a 500-step prefill, then train ratio 128 at B64 x T32, 16 env steps per
# update), each seed with its own D_init (Plan2Explore), oracle labels and R_psi. The same model, batch, ratio and steps for every method.
# The second env (after KeyChest). KeyRoom-S15's episodes are 600 steps (107 per run); if no random or p2e run
# opens its door in 3 seeds, a smaller MiniHack key room is added beside it (issue 32) and this row says why.
# Run from a frozen copy of the commit named in reports/cpu-reproduction.md, with its own venv:
#   sensei experiment reports/cpu-reproduction/keyroom-evidence.yaml            # resumes; skips finished trials
#   sensei experiment reports/cpu-reproduction/keyroom-evidence.yaml --report   # the tables and plots only
envs: [minihack:KeyRoom-S15]
methods: [sensei, sensei@authors, p2e, motif, random]
method_overrides: {sensei@authors: [behavior.variant=authors]}
seeds: [0, 1, 2]
steps: 64500
presets: [keyroom, cpu-evidence]    # the paper's KeyRoom weights, then the evidence preset's model and batch
overrides: []
collect_steps: 5000
annotator: oracle
pairs: 2000
distill_epochs: 10
finetune_steps: 0            # set once scratch DreamerV3's onset of success on KeyRoom is measured
task: reward
cpus_per_trial: 2            # one trial at a time on the 2 cores: each run is timed alone
retries: 1
out: ~/sensei-runs/evidence/keyroom   # outside the checkout: it outlives a session
