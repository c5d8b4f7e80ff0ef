# Gate c of issue 31 (pure Motif above random acting on KeyChest, 3 seeds) at the preset's world-model lr 1e-3,
# with a D_init of 20000 Plan2Explore steps per seed (25 KeyChest episodes; at 5000 steps seed 1's D_init never held
# the key and its R_psi rated holding it below nothing, seed 2's barely told the chest from nothing: session 11,
# benchmarks/README.md "Does R_psi rank states as the oracle did?"). Check each seed's ladder once its random trial
# is done, before reading the motif trials:
#   python benchmarks/r_psi_ladder.py --motif OUT/minihack_KeyChest/shared-s{0,1,2}/motif \
#       --dinit OUT/minihack_KeyChest/shared-s{0,1,2}/collect --run OUT/minihack_KeyChest/base/explore/random-s{0,1,2}
# Motif takes the best lever of the seed-0 screens (keychest-evidence-lever-conv.yaml, session 16): the conv cell
# net, a quarter of each batch's sequences with a key event in their last 4 steps (where imagination starts), and
# the exploration entropy bonus 3e-3. Random acting reads no agent setting. Two trials at a time at 1 thread each;
# run from a frozen copy (reports/cpu-reproduction.md names it):
#   sensei experiment reports/cpu-reproduction/keychest-evidence-gate-d20k-lr1e-3.yaml     # resumes
#   python benchmarks/motif_gate.py SUMMARIES                                              # the gate
envs: [minihack:KeyChest]
methods: [motif, random]
method_overrides:
  motif: [agent.cell_net=conv, replay.event_frac=0.25, replay.event_last=4, behavior.entropy=0.003]
seeds: [0, 1, 2]
steps: 64500
presets: [keychest, cpu-evidence]  # the paper's KeyChest weights, then the evidence preset's model and batch
overrides: []
collect_steps: 20000
annotator: oracle
pairs: 2000
distill_epochs: 10
finetune_steps: 0
task: reward
cpus_per_trial: 1            # two trials at a time on the 2 cores; per-run clocks are "beside another run"
retries: 1
out: ~/sensei-runs/evidence/keychest-d20k-lr1e-3   # outside the checkout: it outlives a session
