# A CPU profile of the paper's comparison on simulated data: built by `cfkit sim generate` + `cfkit split` in
# under a minute of 2-core CPU time, each 40-epoch model trained in 3-5 min (LED-P-30 3.5 min on 2 idle cores;
# an AMD EPYC, Zen 3). Measured times: sim-mini.md, "Time".
name: sim-mini
description: "Simulated CPU profile: 24 sequences of 20 s at 8 fps over three rooms, 96x96, 1000 labelled frames"
test_fraction: 0.25
labeled: 1000
size: 96
seed: 0
max_mocap_gap_s: 0.05
led_guard_s: 0.15
visible_range_m: [0.1, 3.0]
generate:
  sequences: 24
  duration_s: 20.0
  fps: 8.0
  seed: 0
  led_mode: toggle
  led_interval_s: [0.5, 2.0]
  distance_range_m: [0.15, 0.6]
