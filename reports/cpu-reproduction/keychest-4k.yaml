# CPU-scale reproduction at ten times the updates (issue 22), MiniHack KeyChest. NOT RUN YET: the
# gate (issue 22, item 1) and the compiled step come first; see reports/cpu-reproduction.md.
# Run from a frozen worktree of the commit named in the report:
#   sensei experiment reports/cpu-reproduction/keychest-4k.yaml            # resumes; skips finished trials
#   sensei experiment reports/cpu-reproduction/keychest-4k.yaml --report   # the tables and plots only
# `cpu-task`: tiny model, B16 x T32, train ratio 128, precision auto; 16.5K steps with a 500-step
# prefill = 4000 updates per exploration run. The same model, batch, ratio and steps for every method.
envs: [minihack:KeyChest]
methods: [sensei, sensei@authors, p2e, motif, random]
method_overrides: {sensei@authors: [behavior.variant=authors]}
seeds: [0, 1, 2]
steps: 16500
presets: [keychest, cpu-task]  # the paper's KeyChest weights, then the CPU sizes
overrides: []
collect_steps: 5000
annotator: oracle
pairs: 2000
distill_epochs: 10
finetune_steps: 0            # decided after measuring when scratch DreamerV3 learns KeyChest here
task: reward
cpus_per_trial: 1
retries: 1
out: ../../runs/cpu-reproduction-4k/keychest
