# The built-in robots: what the scenario key `robot: NAME` stands for
# (rcm_drake/plant/robots.py reads this table with Drake's yaml_load_typed).
# A row is the same data a scenario gives for its own arm,
# `robot: {file, base_link, flange_link, flange_offset_m, q_nominal}`
# (`file` relative to this folder), plus the robot's default port: the trocar
# centre at t = 0 and the insertion direction (ee -> ins), world frame, used
# when the scenario's `port:` leaves them empty. Joint limits are not here:
# the station reads them from the model file (Drake's parser).
#
# Adding a robot: its model file under models/ and one row here; nothing else.
robots:
  iiwa14:
    model:
      file: iiwa14/iiwa14.sdf
      base_link: iiwa_link_0
      flange_link: iiwa_link_7
      flange_offset_m: 0.045
      q_nominal: [0.0, 0.6, 0.0, -1.4, 0.0, 1.1, 0.0]
    trocar_position_W: [0.55, 0.0, 0.30]
    insertion_direction_W: [0.15, 0.0, -1.0]
    # robot_source: drake_models loads this instead (Drake downloads it).
    drake_models_url: package://drake_models/iiwa_description/sdf/iiwa14_no_collision.sdf
  xarm7:
    model:
      file: xarm7/xarm7.sdf
      base_link: xarm_link_base
      flange_link: xarm_link_7
      flange_offset_m: 0.0
      q_nominal: [0.0, 0.3, 0.0, 1.2, 0.0, 0.9, 0.0]
    trocar_position_W: [0.42, 0.0, 0.08]
    insertion_direction_W: [0.15, 0.0, -1.0]
  virtual_arm:
    model:
      file: virtual_arm/virtual_arm.sdf
      base_link: va_link_0
      flange_link: va_link_7
      flange_offset_m: 0.126
      q_nominal: [0.0, 0.6, 0.0, 1.4, 0.0, 1.1, 0.0]
    trocar_position_W: [0.55, 0.0, 0.30]
    insertion_direction_W: [0.15, 0.0, -1.0]
  fr3:
    model:
      file: fr3/fr3.sdf
      base_link: fr3_link0
      flange_link: fr3_link7
      flange_offset_m: 0.107
      # Near Franka's "ready" pose (0, -pi/4, 0, -3 pi/4, 0, pi/2, pi/4).
      q_nominal: [0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785]
    trocar_position_W: [0.55, 0.0, 0.30]
    insertion_direction_W: [0.15, 0.0, -1.0]
