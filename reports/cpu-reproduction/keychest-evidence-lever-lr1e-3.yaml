# Gate c's world-model lever on one seed (issue 31): the world model's learning rate at 1e-3 (DreamerV3 and the
# preset: 1e-4). At the preset the world model decodes neither the key nor the chest after 1500 updates on
# random KeyChest data; at 1e-3 the crop's loss falls 6.6x faster and the chest shows (benchmarks/README.md
# "Does the world model see the key at all?"). This asks whether that carries into a run: pure Motif and random
# on seed 0, the same sizes as keychest-evidence-gate.yaml (whose seed 0 had motif 0.155 key episodes per 1000
# steps against random's 0.853), the learning rate everywhere (D_init's Plan2Explore too, so seed 0's R_psi is
# a new one and random runs again beside motif). A lever screen, not the gate: the gate needs 3 seeds.
#   sensei experiment reports/cpu-reproduction/keychest-evidence-lever-lr1e-3.yaml     # resumes; skips finished trials
envs: [minihack:KeyChest]
methods: [motif, random]
seeds: [0]
steps: 64500
presets: [keychest, cpu-evidence]
overrides: [agent.model_lr=0.001]
collect_steps: 5000
annotator: oracle
pairs: 2000
distill_epochs: 10
finetune_steps: 0
task: reward
cpus_per_trial: 1            # motif and random side by side on the 2 cores
retries: 1
out: ~/sensei-runs/evidence/lever-lr1e-3   # outside the checkout
