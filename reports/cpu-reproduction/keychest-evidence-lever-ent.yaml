# Gate c's exploration-entropy lever on one seed (issue 31), session 17. Why: in the event_last screen's failed
# episodes (keychest-evidence-lever-conv.yaml, variant conv-lr1e-3-ev25last4-ent3e-3, 47 of 80 episodes without the
# key) the policy spent its last 400 steps in 4-10 distinct cells (median 6; random acting: 16-32), in view of the
# chest in only 7 of them: far from the key the critic's value is flat, so the policy drifts into a corner and stays,
# where uniform acting would keep searching. A larger entropy bonus pulls the policy toward uniform where the
# advantages are small (far from the key) and leaves it decisive where they are large (the last steps to the key).
# The shared stages of keychest-evidence-lever-conv.yaml (seed 0, its 5000-step D_init), so the variants compare with
# that spec's directly: its folder is locked while it runs, so its finished shared-s0 was copied into this spec's out
# (`cp -a`, then the old out path replaced by the new one in the copied markers; the runner then counts it finished). Random acting on the same R_psi: benchmarks/random_reach.py --motif (0.775 key episodes / 1000 steps).
#   sensei experiment reports/cpu-reproduction/keychest-evidence-lever-ent.yaml     # resumes; skips finished trials
envs: [minihack:KeyChest]
methods: [motif]
seeds: [0]
steps: 64500
presets: [keychest, cpu-evidence]
overrides: [agent.model_lr=0.0001]   # as keychest-evidence-lever-conv.yaml: its shared stages were made so
variants:
  conv-lr1e-3-ev25last4-ent1e-2: [agent.cell_net=conv, agent.model_lr=0.001, replay.event_frac=0.25, replay.event_last=4, behavior.entropy=0.01]
  conv-lr1e-3-ev25last4-ent3e-2: [agent.cell_net=conv, agent.model_lr=0.001, replay.event_frac=0.25, replay.event_last=4, behavior.entropy=0.03]
collect_steps: 5000
annotator: oracle
pairs: 2000
distill_epochs: 10
finetune_steps: 0
task: reward
cpus_per_trial: 1
retries: 1
out: ~/sensei-runs/evidence/lever-ent   # outside the checkout; shared-s0 copied from the lever-conv spec's out
