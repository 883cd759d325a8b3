# Table I at the paper's scale: 320x320 frames, 200 epochs, 5 replicas; GPU or cluster work (--backend ray
# --address auto, each trial asking for one GPU with device: cuda). The dataset is a lab's own recordings split
# by the paper's proportions (cfkit split RECORDINGS --recipe datasets/nano2nano.yaml --out data/nano2nano), on a
# path every node sees (or give it with --dataset).
# The CLIP rows read the encoder from weights/clip-vit-b32 (see experiments/clip-sim-mini.yaml for the download);
# EDNN pre-trains on a T_s of 800 frames at 320x320 that the sweep renders.
#   cfkit sweep experiments/table1-full.yaml --out /shared/sweeps/table1-full --backend ray --address auto
dataset: ../data/nano2nano
seeds: 5
train: {epochs: 200, subset_seed: 0, device: cuda}
synthetic: {count: 800, seed: 0}
rows:
  - {name: DUMMY, strategy: dummy, labeled_fraction: 0.3, epochs: 1}
  - {name: BAS-30, strategy: bas, labeled_fraction: 0.3}
  - {name: LED-P-30, strategy: ledp, labeled_fraction: 0.3, lambda: 0.001, base: BAS-30}
  - {name: BAS-100, strategy: bas}
  - {name: LED-P-100, strategy: ledp, lambda: 0.0005, base: BAS-100}
  - {name: BAS-10, strategy: bas, labeled_fraction: 0.1}
  - {name: LED-P-10, strategy: ledp, labeled_fraction: 0.1, lambda: 0.001, base: BAS-10}
  - {name: AE-P-512, strategy: aep, bottleneck: 512}
  - {name: AE-P-1024, strategy: aep, bottleneck: 1024}
  - {name: CLIP-16, strategy: clip, head_width: 16, encoder_weights: ../weights/clip-vit-b32}
  - {name: CLIP-512, strategy: clip, head_width: 512, encoder_weights: ../weights/clip-vit-b32}
  - {name: Frontnet, strategy: frontnet}
  - {name: EDNN, strategy: ednn}
  - {name: UB, strategy: ub}
