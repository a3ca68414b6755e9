# Hand-eye transforms: the camera pose in the tool frame (OpenCV camera axes).
# `ngpmpc-robot calibrate-hand-eye --out` rewrites an entry with a calibrated one.
robot: panda
cameras:
  wrist:
    # Nominal mounting: 5 cm beside the flange axis, 5 cm behind the tool point, looking along
    # the tool's z axis.
    T_tcp_camera:
      translation_m: [0.05, 0.0, -0.05]
      quaternion_xyzw: [0.0, 0.0, 0.0, 1.0]
