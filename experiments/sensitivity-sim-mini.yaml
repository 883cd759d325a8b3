# The sensitivity study (the paper's Fig. 5) at CPU scale: LED-P at the paper's four pretext weights and three
# labelled shares, each LED-P row paired with the BAS row of its share (LED-P's batches with lambda 0), plus UB
# for P+30. 3 x 5 + 1 rows x 5 seeds = 80 runs of 3-5 min each on 2 cores: a night, or a cluster (--backend ray).
#   cfkit sweep experiments/sensitivity-sim-mini.yaml --out sweeps/sensitivity && cfkit report sweeps/sensitivity
recipe: ../datasets/sim-mini.yaml
seeds: 5
train: {epochs: 40, subset_seed: 0, precision: fp32}
rows:
  - {name: UB, strategy: ub}
grid:
  strategy: [bas, ledp]
  lambda: [0.01, 0.005, 0.001, 0.0005]
  labeled_fraction: [0.1, 0.3, 1.0]
