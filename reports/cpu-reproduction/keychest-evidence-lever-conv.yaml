# Gate c's world-model lever on one seed (issue 31), session 15: the conv cell net and the world model's learning
# rate at 1e-3 together, the best pair of the offline screens (benchmarks/README.md "Does the world model see the
# key at all?": held-out key recall 0.32 at 3000 updates against 0 at the preset). Only the exploration trial
# takes the lever (a variant): the shared stages are the preset's, as in keychest-evidence-gate.yaml, so seed 0's
# R_psi follows the oracle's order as it did there. `random` acting reads no agent setting, so its numbers come
# from `benchmarks/random_reach.py --motif` on this seed's R_psi (no world model to train), not from a trial.
# A lever screen, not the gate: the gate needs 3 seeds.
# Variants added in session 15 after the first one finished (run from a worktree at the commit that adds these lines, whose only difference under
# the first variant is the new key, off there): a quarter of each batch's sequences around a change of the
# vector observation (`replay.event_frac`: the key pickup, ~0.1% of the steps; offline, with the conv net at lr
# 1e-3, it let the prior predict held-out pickups), alone and with the exploration policy's entropy bonus x10.
# Variants added in session 16 (the same way): the entropy bonus on conv + lr 1e-3 without event_frac (the next lever
# in session 15's order), and event_frac with its events in each sequence's last 4 steps (`replay.event_last: 4`, the
# preset's imag_last: imagination starts only there, so a quarter of the batch's starts sit 0-3 steps before or
# after a pickup, where before they were almost never before one).
# Then (session 16, after value_ladder.py --by oracle/dist_to_key on event_last's run: its critic's value rose over
# the last ~3 steps to the key only, flat beyond): events also up to 8 steps past a sequence's end
# (`replay.event_ahead: 8`), so imagination starts sit up to 11 steps before a pickup.
#   sensei experiment reports/cpu-reproduction/keychest-evidence-lever-conv.yaml     # resumes; skips finished trials
envs: [minihack:KeyChest]
methods: [motif]
seeds: [0]
steps: 64500
presets: [keychest, cpu-evidence]
overrides: [agent.model_lr=0.0001]   # the preset's model lr until session 15 (now 1e-3), pinned
variants:
  conv-lr1e-3: [agent.cell_net=conv, agent.model_lr=0.001]
  conv-lr1e-3-ev25: [agent.cell_net=conv, agent.model_lr=0.001, replay.event_frac=0.25]
  conv-lr1e-3-ev25-ent3e-3: [agent.cell_net=conv, agent.model_lr=0.001, replay.event_frac=0.25, behavior.entropy=0.003]
  conv-lr1e-3-ent3e-3: [agent.cell_net=conv, agent.model_lr=0.001, behavior.entropy=0.003]
  conv-lr1e-3-ev25last4-ent3e-3: [agent.cell_net=conv, agent.model_lr=0.001, replay.event_frac=0.25, replay.event_last=4, behavior.entropy=0.003]
  conv-lr1e-3-ev25last4ahead8-ent3e-3: [agent.cell_net=conv, agent.model_lr=0.001, replay.event_frac=0.25, replay.event_last=4, replay.event_ahead=8, behavior.entropy=0.003]
collect_steps: 5000
annotator: oracle
pairs: 2000
distill_epochs: 10
finetune_steps: 0
task: reward
cpus_per_trial: 1            # one core each: the first variant beside the suite, the other two side by side
retries: 1
out: ~/sensei-runs/evidence/lever-conv   # outside the checkout
