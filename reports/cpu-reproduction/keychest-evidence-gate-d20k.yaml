# Gate c of issue 31 with a D_init four times as large: 20000 Plan2Explore steps (25 KeyChest episodes) instead of
# 5000 (6 episodes). At 5000 steps one seed's D_init never held the key and its R_psi rates holding it below
# nothing; another saw the chest in 54 steps (benchmarks/README.md "Does R_psi rank states as the oracle did?").
# Check each seed's ladder once its shared stage is done, before reading the exploration trials:
#   python benchmarks/r_psi_ladder.py --motif OUT/minihack_KeyChest/shared-s{0,1,2}/motif \
#       --dinit OUT/minihack_KeyChest/shared-s{0,1,2}/collect --run OUT/minihack_KeyChest/base/explore/random-s{0,1,2}
# Two trials at a time at 1 thread each (2.5x the throughput of one at 2 threads at this size); run from a frozen
# copy (reports/cpu-reproduction.md names it):
#   sensei experiment reports/cpu-reproduction/keychest-evidence-gate-d20k.yaml --num-cpus 2   # resumes
envs: [minihack:KeyChest]
methods: [motif, random]
seeds: [0, 1, 2]
steps: 64500
presets: [keychest, cpu-evidence]  # the paper's KeyChest weights, then the evidence preset's model and batch
overrides: [agent.model_lr=0.0001]   # the preset's model lr until session 15 (now 1e-3), pinned
collect_steps: 20000
annotator: oracle
pairs: 2000
distill_epochs: 10
finetune_steps: 0
task: reward
cpus_per_trial: 1            # two trials at a time on the 2 cores; per-run clocks are "beside another run"
retries: 1
out: ~/sensei-runs/evidence/keychest-d20k   # outside the checkout: it outlives a session
