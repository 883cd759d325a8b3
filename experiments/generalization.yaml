# Section V-D of the paper (generalization to an unseen room) at CPU scale on the sim-mini profile
# (datasets/sim-mini.yaml, three simulated rooms): every row trained on two rooms and tested on the third, for each
# of the three rooms (OUT/dataset-<room>: the same recordings, labelled count, seed and settings, with that room's
# sequences as Q), and on the ordinary split (null: OUT/dataset, the in-room reference, as Table I's). BAS-30 and
# LED-P-30 (lambda 0.001, the paper's best for 30 %, fixed before looking at Q) as table1-sim-mini.yaml trains
# them: 40 epochs, 10 seeds, one labelled subset seed, each LED-P row paired with its BAS. 80 runs.
#   cfkit sweep experiments/generalization.yaml --out sweeps/generalization && cfkit report sweeps/generalization
recipe: ../datasets/sim-mini.yaml
seeds: 10
held_out: [null, mocap-lab, office, warehouse]
train: {epochs: 40, subset_seed: 0, precision: fp32}
rows:
  - {name: BAS-30, strategy: bas, labeled_fraction: 0.3}
  - {name: LED-P-30, strategy: ledp, labeled_fraction: 0.3, lambda: 0.001, base: BAS-30}
