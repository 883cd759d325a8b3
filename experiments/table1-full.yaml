# Table I at the paper's scale: 320x320 frames, 200 epochs, 5 replicas; GPU or cluster work (--backend ray
# --address auto, each trial asking for one GPU with device: cuda). The dataset is a lab's own recordings split
# by the paper's proportions (cfkit split RECORDINGS --recipe datasets/nano2nano.yaml --out data/nano2nano), on a
# path every node sees (or give it with --dataset).
#   cfkit sweep experiments/table1-full.yaml --out /shared/sweeps/table1-full --backend ray --address auto
dataset: ../data/nano2nano
seeds: 5
train: {epochs: 200, subset_seed: 0, device: cuda}
rows:
  - {name: DUMMY, strategy: dummy, labeled_fraction: 0.3, epochs: 1}
  - {name: BAS-30, strategy: bas, labeled_fraction: 0.3}
  - {name: LED-P-30, strategy: ledp, labeled_fraction: 0.3, lambda: 0.001, base: BAS-30}
  - {name: BAS-100, strategy: bas}
  - {name: LED-P-100, strategy: ledp, lambda: 0.0005, base: BAS-100}
  - {name: UB, strategy: ub}
