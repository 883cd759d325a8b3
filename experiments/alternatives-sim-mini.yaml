# Table I's fourth panel at CPU scale on sim-mini: the alternatives against DUMMY, BAS-100 (the paper's BAS on all
# of T_l: LED-P's batches with lambda 0) and UB, the rows its orderings compare them with. The same settings as
# experiments/table1-sim-mini.yaml (40 epochs, 5 seeds, one labelled subset, fp32 on every machine), whose rows
# these are. AE-P's autoencoder trains 10 epochs (its own schedule over them) before the head's 40: a CPU budget
# (an epoch of the autoencoder costs about 9 of the head's), fixed before anything was measured.
#   cfkit sweep experiments/alternatives-sim-mini.yaml --out sweeps/alternatives && cfkit report sweeps/alternatives
recipe: ../datasets/sim-mini.yaml
seeds: 5
train: {epochs: 40, subset_seed: 0, precision: fp32}
synthetic: {count: 800, seed: 0, distance_range: [0.15, 0.6]}
rows:
  - {name: DUMMY, strategy: dummy, epochs: 1}
  - {name: BAS-100, strategy: bas}
  - {name: AE-P-512, strategy: aep, bottleneck: 512, pretext_epochs: 10}
  - {name: AE-P-1024, strategy: aep, bottleneck: 1024, pretext_epochs: 10}
  - {name: Frontnet, strategy: frontnet}
  - {name: EDNN, strategy: ednn}
  - {name: UB, strategy: ub}
