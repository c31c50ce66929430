# Default topic map: Stonefish BlueROV2 topics (u0env family, ../shared/REFERENCE.md).
# Streams map onto the episode schema (docs/data.md). `required: false` streams may be absent.
format: aquajepa-topic-map/1
rate_hz: 10.0          # resampling rate; the schema's control period is 1 / rate_hz
tolerance_s: 0.15      # max sample age at a tick and max gap between messages of a topic
# Stonefish publishes NED world / FRD body vectors; `ned_frd` converts them to the project's
# ENU world / FLU body frames. Use `enu_flu` for bags that already follow REP-103.
frames: ned_frd
streams:
  camera:
    topic: /bluerov2/left/image_color
    type: sensor_msgs/msg/Image
  sonar:
    topic: /bluerov2/fls/image
    type: sensor_msgs/msg/Image
    layout: bins_by_beams    # image rows = range bins, columns = beams (transposed on import)
    near_range: first_row    # first_row | last_row: which image row holds the nearest range bin
  imu:
    topic: /bluerov2/imu
    type: sensor_msgs/msg/Imu
  dvl:
    topic: /bluerov2/dvl_sim
    type: stonefish_ros/msg/DVL
  altitude:
    topic: /bluerov2/altitude
    type: sensor_msgs/msg/Range
  pressure:
    topic: /bluerov2/pressure
    type: sensor_msgs/msg/FluidPressure
    offset_pa: 0.0           # subtracted; set 101325.0 when the sensor reports absolute pressure
  command:
    topic: /bluerov2/setpoint/pwm
    type: std_msgs/msg/Float64MultiArray
    offset: 0.0              # normalized = (value - offset) / scale; PWM in us: offset 1500, scale 400
    scale: 1.0
    order: [0, 1, 2, 3, 4, 5, 6, 7]   # schema thruster i <- message element order[i]
  odometry:
    topic: /bluerov2/odometry
    type: nav_msgs/msg/Odometry
    required: false          # privileged; stored apart, never a model input
