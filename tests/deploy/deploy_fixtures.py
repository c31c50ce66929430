"""Constants of the deploy tests' tiny ensemble (imported by conftest.py and the tests)."""

METHOD = "aquajepa_base"
SEEDS = (11, 22)
IMAGE = (32, 40)  # the smoke preset's size: the simulator renders the camera at it
SONAR = (96, 128)  # the simulator's sonar fan (beams x bins), resized inside the encoder graph
