"""Cross-stage facts: the numbers and layouts that several stages must agree on, each written once.

This is the bottom layer of the package: it imports nothing of ``aquajepa`` (and nothing heavy),
so every stage can import it. A value that only one stage uses belongs in that stage.
Units: SI; frames as in docs/interfaces.md (world ENU, body FLU).
"""

from __future__ import annotations

# ---------------------------------------------------------------------------- timing
CONTROL_DT = 0.1  # s: one simulator step, one command, one 10 Hz sample of an episode
HORIZON = 5  # K: commands per planned sequence / training window (0.5 s)
REPLAN_EVERY = 5  # simulator steps between replans of the closed loop: 2 Hz

# ---------------------------------------------------------------------------- actuation
ACTION_DIM = 8  # thruster commands in [-1, 1]: H-FR, H-FL, H-RR, H-RL, V-FR, V-FL, V-RR, V-RL

# ---------------------------------------------------------------------------- observation layout
PROPRIO_FIELDS: tuple[str, ...] = (
    "dvl_vx", "dvl_vy", "dvl_vz",          # DVL velocity, body frame, m/s (0 while the DVL is invalid)
    "gyro_x", "gyro_y", "gyro_z",          # body frame, rad/s
    "accel_x", "accel_y", "accel_z",       # specific force, body frame, m/s^2 (+9.81 on z at rest)
    "quat_w", "quat_x", "quat_y", "quat_z",  # orientation body -> world
    "pressure",                            # gauge pressure, Pa
    "altitude",                            # DVL altitude, m (0 while the DVL is invalid)
)
PROPRIO_DIM = len(PROPRIO_FIELDS)  # 15
DVL_VELOCITY = slice(0, 3)  # proprio[..., DVL_VELOCITY]: DVL body velocity (m/s)
DVL_ALTITUDE = PROPRIO_FIELDS.index("altitude")  # 14
# The proprio entries the DVL delivers: zeroed during lost lock, DVL dropout and the DVL-absent
# intervention.
DVL_PROPRIO_INDICES: tuple[int, ...] = (*range(DVL_VELOCITY.start, DVL_VELOCITY.stop), DVL_ALTITUDE)
MASK_FIELDS = ("camera", "sonar", "proprio")  # the validity mask's entries, in order
SONAR_PROFILE_BINS = 32  # range bins of the sonar profile the models predict and the planner scores
# The sensor interventions of the prediction evaluation (training's validation metrics and the
# report's Table III): which streams of the current observation are withheld.
SENSOR_CONDITIONS: tuple[str, ...] = ("nominal", "camera_absent", "sonar_absent", "dvl_absent", "camera_dvl_absent")

# ---------------------------------------------------------------------------- the benchmark
# The factorial design of the closed-loop studies: layouts x water types x dynamics regimes (cells).
EVALUATION_LAYOUTS: tuple[str, ...] = ("open_arc", "east_corridor", "north_slalom")
JERLOV_LEVELS: tuple[float, ...] = (0.10, 0.15, 0.20, 0.25)  # Jerlov coefficient in [0, 1]
REGIMES: tuple[str, ...] = ("nominal", "shifted")
FACTORIAL_CELLS = len(EVALUATION_LAYOUTS) * len(JERLOV_LEVELS) * len(REGIMES)  # 24
SUCCESS_RADIUS = 1.0  # m: an episode succeeds when its final 3-D goal error is within this
TRAINING_SEEDS: tuple[int, ...] = (11, 22, 33)  # the paper's three training seeds
