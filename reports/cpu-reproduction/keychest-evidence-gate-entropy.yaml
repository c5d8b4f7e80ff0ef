# Gate c of issue 31 with its first lever: the exploration policy's entropy bonus at 3e-3 (DreamerV3: 3e-4).
# At the preset itself (keychest-evidence-gate.yaml) pure Motif's policy fell from 1.5 to 0.4-0.6 nats within
# ~500 updates and hovered by the chest without the key: seed 0 below random on both of the gate's numbers.
# The same trials as keychest-evidence-gate.yaml but for the variant, in the same folder: the shared stages
# (D_init, oracle labels, R_psi per seed) are that spec's, reused (a variant's overrides reach the exploration
# trials only; the shared stages were finished by acaf2da, whose config lacks behavior.entropy: a finished step
# whose config differs only by keys added since, at their defaults, stays done). Run from a frozen copy of a
# commit that has behavior.entropy (reports/cpu-reproduction.md names it). Task policies keep agent.entropy.
#   sensei experiment reports/cpu-reproduction/keychest-evidence-gate-entropy.yaml     # resumes; skips finished trials
envs: [minihack:KeyChest]
methods: [motif, random]
seeds: [0, 1, 2]
steps: 64500
presets: [keychest, cpu-evidence]  # the paper's KeyChest weights, then the evidence preset's model and batch
overrides: [agent.model_lr=0.0001]   # the preset's model lr until session 15 (now 1e-3), pinned
variants: {ent3e-3: [behavior.entropy=0.003]}
collect_steps: 5000
annotator: oracle
pairs: 2000
distill_epochs: 10
finetune_steps: 0
task: reward
cpus_per_trial: 2            # one trial at a time on the 2 cores: each run is timed alone
retries: 1
out: ~/sensei-runs/evidence/keychest   # outside the checkout: it outlives a session
