# smoke: the whole pipeline in about a minute on 2 CPU cores (tests and CI).
# Tiny images, six 6-s episodes (4/1/1 split), one epoch, three methods x one seed,
# two-controller seed-wise and three-controller ensemble studies and the blind and oracle
# diagnostic controllers on four 8-s scenarios (one layout, two visibilities, both dynamics regimes).
name: smoke
description: whole pipeline in about a minute, for tests and CI
data:
  episodes: 6
  duration: 6.0
  image_size: [32, 40]
  seed: 0
train:
  methods: [aquajepa_base, supervised, supervised_nodrop]
  seeds: [11]
  epochs: 1
  batch_size: 16
prediction:
  enabled: true
closed_loop:
  ensemble:
    controllers: [reactive, aquajepa_base, supervised]
    seeds: [11]
  seedwise:
    controllers: [aquajepa_base, supervised_nodrop]
    seeds: [11]
  # The benchmark's calibration study (diagnostic controllers, no training; report section
  # "Benchmark calibration"): the two diagnostic controllers only, the reactive law already runs
  # in the ensemble study; the oracle on these four 8-s scenarios costs a few CPU seconds.
  calibration:
    enabled: true
    controllers: [blind, oracle]
  replicates: 1
  duration: 8.0
  layouts: [open_arc]
  jerlov: [0.10, 0.25]
  regimes: [nominal, shifted]
report:
  enabled: true
  bootstrap_draws: 2000
