# Every row of Table I at CPU scale on the sim-mini profile (datasets/sim-mini.yaml): 40 epochs (DUMMY 1), one
# labelled subset (subset_seed 0) for every seed, so a BAS row and its LED-P row of one seed see the same
# labelled frames, initialisation and batches and differ only in the pretext. 5 seeds a row, 10 for the
# LED-P-30 / BAS-30 pair. Each LED-P row's lambda is the paper's best for its share (0.001 for 10 and 30 %,
# 0.0005 for 100 %), fixed before looking at Q. The alternatives: AE-P at both bottlenecks, Frontnet and EDNN
# (pre-trained on a T_s of 800 frames the sweep renders, at sim-mini's distances) on all of T_l, as the paper
# trains them, AE-P's autoencoder for 10 epochs before the head's 40 (a CPU budget: an autoencoder epoch costs
# about 9 of the head's). fp32 on every machine. CLIP needs a local CLIP folder: experiments/clip-sim-mini.yaml.
# About 4 h of one core (2 h on 2 cores); the fourth panel alone is experiments/alternatives-sim-mini.yaml.
#   cfkit sweep experiments/table1-sim-mini.yaml --out sweeps/table1-sim-mini && cfkit report sweeps/table1-sim-mini
recipe: ../datasets/sim-mini.yaml
seeds: 5
train: {epochs: 40, subset_seed: 0, precision: fp32}
synthetic: {count: 800, seed: 0, distance_range: [0.15, 0.6]}
rows:
  - {name: DUMMY, strategy: dummy, labeled_fraction: 0.3, epochs: 1}
  - {name: BAS-TL-30, strategy: bas-tl, labeled_fraction: 0.3}
  - {name: BAS-10, strategy: bas, labeled_fraction: 0.1}
  - {name: LED-P-10, strategy: ledp, labeled_fraction: 0.1, lambda: 0.001, base: BAS-10}
  - {name: BAS-30, strategy: bas, labeled_fraction: 0.3, seeds: 10}
  - {name: LED-P-30, strategy: ledp, labeled_fraction: 0.3, lambda: 0.001, base: BAS-30, seeds: 10}
  - {name: BAS-100, strategy: bas}
  - {name: LED-P-100, strategy: ledp, lambda: 0.0005, base: BAS-100}
  - {name: AE-P-512, strategy: aep, bottleneck: 512, pretext_epochs: 10}
  - {name: AE-P-1024, strategy: aep, bottleneck: 1024, pretext_epochs: 10}
  - {name: Frontnet, strategy: frontnet}
  - {name: EDNN, strategy: ednn}
  - {name: UB, strategy: ub}
