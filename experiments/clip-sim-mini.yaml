# CLIP-16 and CLIP-512 (a head on the frozen image features of CLIP's ViT-B/32, as the paper) at CPU scale on
# sim-mini, beside DUMMY and UB. No weights are downloaded at run time: fetch the encoder first where the
# internet is reachable (pip install 'cfkit[clip]'; then
#   huggingface-cli download openai/clip-vit-base-patch32 --local-dir weights/clip-vit-b32
# from the repository root), then
#   cfkit sweep experiments/clip-sim-mini.yaml --out sweeps/clip && cfkit report sweeps/clip
recipe: ../datasets/sim-mini.yaml
seeds: 5
train: {epochs: 40, subset_seed: 0, encoder_weights: ../weights/clip-vit-b32, precision: fp32}
rows:
  - {name: DUMMY, strategy: dummy, epochs: 1, encoder_weights: null}
  - {name: CLIP-16, strategy: clip, head_width: 16}
  - {name: CLIP-512, strategy: clip, head_width: 512}
  - {name: UB, strategy: ub, encoder_weights: null}
