# Gate c's discount lever on one seed (issue 31), session 18. The machine was replaced before this session and
# every earlier run folder with it (the lever specs' seed-0 shared stages among them), so this spec makes its own
# seed-0 shared stages with the lever-conv spec's settings (5000-step D_init, 2000 oracle pairs, 10 epochs); random
# acting is scored on its R_psi with benchmarks/random_reach.py --motif.
# Why: far from the key the critic's value was flat (value_ladder.py --by oracle/dist_to_key) and the failed
# episodes settled (reach_stats.py). With DreamerV3's discount 0.997 the key held is worth ~R/(1-0.997) ~ 4500 and
# sets the return normaliser's range, so a step nearer to a thing in view (a few units of R_psi) moves the
# normalised advantage by ~1e-3, the size of the entropy bonus's pull. A shorter horizon (0.97: ~33 steps, 0.99:
# ~100) shrinks that range ~10x / ~3x and makes seeing the key or the chest soon worth more than later; the entropy
# bonus is raised by the same factor (3e-3 at 0.997 held the policy at 1.2 nats) so that only the horizon changes.
#   sensei experiment reports/cpu-reproduction/keychest-evidence-lever-discount.yaml     # resumes; skips finished trials
envs: [minihack:KeyChest]
methods: [motif]
seeds: [0]
steps: 64500
presets: [keychest, cpu-evidence]
overrides: [agent.model_lr=0.0001]   # as the lever-conv spec's shared stages; every variant sets 1e-3
variants:
  conv-lr1e-3-ev25last4-ent3e-2-disc0.97: [agent.cell_net=conv, agent.model_lr=0.001, replay.event_frac=0.25, replay.event_last=4, behavior.entropy=0.03, agent.discount=0.97]
  conv-lr1e-3-ev25last4-ent1e-2-disc0.99: [agent.cell_net=conv, agent.model_lr=0.001, replay.event_frac=0.25, replay.event_last=4, behavior.entropy=0.01, agent.discount=0.99]
collect_steps: 5000
annotator: oracle
pairs: 2000
distill_epochs: 10
finetune_steps: 0
task: reward
cpus_per_trial: 1
retries: 1
out: ~/sensei-runs/evidence/lever-discount   # outside the checkout
