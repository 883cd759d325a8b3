# The paper's proportions (Nava et al., RA-L 2024, section IV-B): recordings of two Crazyflies in a lab with
# motion capture; half of the sequences are the test set Q, 1000 training frames carry position labels (T_l),
# all other training frames only their LED state (T_u). Full resolution. See nano2nano.md.
name: nano2nano
description: "The paper's split: half the sequences for Q, 1000 labelled frames in T_l, 320x320"
test_fraction: 0.5
labeled: 1000
size: null
seed: 0
max_mocap_gap_s: 0.05
led_guard_s: 0.15
visible_range_m: [0.1, 3.0]
