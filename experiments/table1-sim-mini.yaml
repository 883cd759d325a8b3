# Table I at CPU scale on the sim-mini profile (datasets/sim-mini.yaml), as benchmarks/paper_table.py trains it:
# every row 40 epochs (DUMMY 1), 10 seeds, one labelled subset (subset_seed 0) for every seed, so BAS-30 and
# LED-P-30 of one seed see the same labelled frames, initialisation and batches and differ only in the pretext.
# LED-P-30's lambda (0.001) is the paper's best for 30 %, fixed before looking at Q.
#   cfkit sweep experiments/table1-sim-mini.yaml --out sweeps/table1-sim-mini && cfkit report sweeps/table1-sim-mini
recipe: ../datasets/sim-mini.yaml
seeds: 10
train: {epochs: 40, subset_seed: 0}
rows:
  - {name: DUMMY, strategy: dummy, labeled_fraction: 0.3, epochs: 1}
  - {name: BAS-TL-30, strategy: bas-tl, labeled_fraction: 0.3}
  - {name: BAS-30, strategy: bas, labeled_fraction: 0.3}
  - {name: LED-P-30, strategy: ledp, labeled_fraction: 0.3, lambda: 0.001, base: BAS-30}
  - {name: UB, strategy: ub}
