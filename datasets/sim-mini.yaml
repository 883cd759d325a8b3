# A CPU profile of the paper's comparison on simulated data: built by `cfkit sim generate` + `cfkit split` in
# a few minutes on a 2-core laptop, trained in minutes per model. See sim-mini.md.
name: sim-mini
description: "Simulated CPU profile: 24 sequences of 40 s at 10 fps over three rooms, 160x160, 1000 labelled frames"
test_fraction: 0.5
labeled: 1000
size: 160
seed: 0
max_mocap_gap_s: 0.05
led_guard_s: 0.15
visible_range_m: [0.1, 3.0]
generate:
  sequences: 24
  duration_s: 40.0
  fps: 10.0
  seed: 0
  led_mode: toggle
