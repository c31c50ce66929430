# study: the paper's full closed-loop design on this 2-core CPU machine, in <= 90 minutes.
# The paper's corpus (150 episodes x 30 s, 120/15/15) at 48x64 images; every method a claim of
# the report needs (C1 base vs state-only, C2 robust vs w/o modality dropout, C3 w/o margin,
# C4 supervised, C5 base vs AquaJEPA-S seed-wise) for seeds 11, 22, 33, trained for 4
# epochs (chosen from the measured learning curve in docs/results.md "Learning curve": the
# validation score of base and robust at 48x64; 96x128 trains 2.4x slower per sample);
# both closed-loop studies on all 120 factorial scenarios (5 replicates x 24 cells, 55 s, the
# paper's DVL-loss schedule) with the controllers whose models are trained here.
name: study
description: the paper's closed-loop design and claims at a training budget this 2-core machine runs in 90 min
data:
  episodes: 150
  duration: 30.0
  image_size: [48, 64]
  seed: 0
  resources: {cpus: 2}
train:
  methods: [aquajepa_base, aquajepa_s, aquajepa_robust, state_only, supervised, wo_margin, wo_modality_dropout]
  seeds: [11, 22, 33]
  epochs: 4
  batch_size: 64
closed_loop:
  ensemble:
    controllers: [reactive, state_only, aquajepa_base, supervised, aquajepa_robust]
    seeds: [11, 22, 33]
  seedwise:
    controllers: [aquajepa_base, aquajepa_s, state_only]
    seeds: [11, 22, 33]
  # The diagnostic controllers (floor, reactive law, perfect-model ceiling) on the same 120
  # scenarios: the report's "Benchmark calibration" section, never the paper's tables.
  calibration:
    enabled: true
    controllers: [blind, reactive, oracle]
  replicates: 5
  duration: 55.0
  layouts: [open_arc, east_corridor, north_slalom]
  jerlov: [0.10, 0.15, 0.20, 0.25]
  regimes: [nominal, shifted]
