# CPU-scale reproduction, MiniGrid DoorKey-8x8 (issue 14). Run from the repository root:
#   sensei experiment reports/cpu-reproduction/doorkey8.yaml            # resumes; skips finished trials
#   sensei experiment reports/cpu-reproduction/doorkey8.yaml --report   # the table and plots only
# The `cpu` preset: tiny model, B8 x T32, bf16, train ratio 12 (benchmarks/README.md, "Experiment presets").
envs: [minigrid:DoorKey-8x8]
methods: [sensei, p2e, motif, random]
seeds: [0, 1, 2]
steps: 10000                 # exploration env steps per trial
presets: [cpu]
overrides: []                # MiniGrid's own episode limit (640 steps)
collect_steps: 5000          # D_init by Plan2Explore, per seed, shared by sensei and motif
annotator: oracle
pairs: 2000
distill_epochs: 10
finetune_steps: 5000         # DreamerV3 on the env's reward from each explored world model, and from scratch
task: reward
cpus_per_trial: 1            # 2 trials at a time on the 2 cores
retries: 1
out: ../../runs/cpu-reproduction/doorkey8
