# paper: the paper's scale exactly (SPEC sections 4, 5, 7). 150 episodes x 30 s at 10 Hz
# (120/15/15), 96x128 images, 18 AdamW epochs at batch 64 (lr 3e-4, wd 1e-4), the nine
# methods, four ablations and the two zero-dropout seed-wise controls for seeds 11, 22, 33;
# ensemble study 6 controllers x 120 = 720 runs, seed-wise study 6 x 3 x 120 = 2,160 runs.
# GPU requests are granted where GPUs exist (a CPU-only machine runs everything on CPU).
# On a Ray cluster add --set closed_loop.scenario_shards=4 for more, smaller closed-loop tasks.
name: paper
description: the paper's full scale (GPU machine or Ray cluster)
data:
  episodes: 150
  duration: 30.0
  image_size: [96, 128]
  seed: 0
  resources: {cpus: 4, gpus: 0}
train:
  methods: [aquajepa_base, aquajepa_c, aquajepa_s, aquajepa_robust, state_only, supervised, recurrent,
            wo_ema, wo_margin, wo_masks, wo_modality_dropout, supervised_nodrop, recurrent_nodrop]
  seeds: [11, 22, 33]
  epochs: 18
  batch_size: 64
  learning_rate: 3.0e-4
  weight_decay: 1.0e-4
  horizon: 5
  resources: {cpus: 2, gpus: 0.5}
prediction:
  resources: {cpus: 2, gpus: 0.25}
closed_loop:
  ensemble:
    controllers: [reactive, state_only, aquajepa_base, supervised, recurrent, aquajepa_robust]
    seeds: [11, 22, 33]
  seedwise:
    controllers: [aquajepa_base, aquajepa_c, aquajepa_s, state_only, supervised_nodrop, recurrent_nodrop]
    seeds: [11, 22, 33]
  # The benchmark's calibration study (docs/benchmark-calibration.md): the diagnostic controllers
  # blind, reactive and oracle on the same scenarios, no checkpoints, no seeds; its own report
  # section ("Benchmark calibration", with the pre-registered criteria), never the paper's tables.
  # Cost: 360 episodes, about 12 CPU-min, most of it the oracle (5.4 CPU-s per 55 s episode).
  calibration:
    enabled: true
    controllers: [blind, reactive, oracle]
  replicates: 5
  duration: 55.0
  layouts: [open_arc, east_corridor, north_slalom]
  jerlov: [0.10, 0.15, 0.20, 0.25]
  regimes: [nominal, shifted]
  scenario_shards: 1
  resources: {cpus: 2, gpus: 0}
