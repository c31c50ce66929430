# quick: the README's main job. Every table and figure of the report in miniature, sized for
# about 15 minutes on 2 CPU cores: 48x64 images, 24 episodes of 30 s (18/3/3), every method
# and control for two seeds, 2 epochs, every closed-loop controller on one replicate of the
# 24 factorial cells (55-s episodes with the paper's DVL-loss schedule).
name: quick
description: every table and figure in miniature, about 15 minutes on 2 CPU cores
data:
  episodes: 24
  duration: 30.0
  image_size: [48, 64]
  seed: 0
  resources: {cpus: 2}
train:
  methods: [aquajepa_base, aquajepa_c, aquajepa_s, aquajepa_robust, state_only, supervised, recurrent,
            wo_ema, wo_margin, wo_masks, wo_modality_dropout, supervised_nodrop, recurrent_nodrop]
  seeds: [11, 22]
  epochs: 2
  batch_size: 64
closed_loop:
  ensemble:
    controllers: [reactive, state_only, aquajepa_base, supervised, recurrent, aquajepa_robust]
    seeds: [11, 22]
  seedwise:
    controllers: [aquajepa_base, aquajepa_c, aquajepa_s, state_only, supervised_nodrop, recurrent_nodrop]
    seeds: [11, 22]
  # The benchmark's calibration study (docs/benchmark-calibration.md): the diagnostic controllers
  # blind, reactive and oracle on the same scenarios, no checkpoints, no seeds; its own report
  # section ("Benchmark calibration", with the pre-registered criteria), never the paper's tables.
  # Cost: 24 scenarios x 55 s, about 2.5 CPU-min, most of it the oracle (5.4 CPU-s per episode).
  calibration:
    enabled: true
    controllers: [blind, reactive, oracle]
  replicates: 1
  duration: 55.0
  layouts: [open_arc, east_corridor, north_slalom]
  jerlov: [0.10, 0.15, 0.20, 0.25]
  regimes: [nominal, shifted]
