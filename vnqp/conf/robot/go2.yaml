# @package _global_
# Unitree Go2 (vnqp/robot/assets/go2.xml, built from example-robot-data's go2.urdf;
# 16.1 kg, standing CoM 0.27 m). The OCP's robot numbers derive from the model
# (vnqp.ocp.config.robot_problem: Solo12's problem scaled by the weight ratio s = 6.434,
# force bounds s × 30 N and μ s × 30 N, force weight 1e-3 / s², the model's CoM height);
# this preset keeps the rounded values its committed datasets and nets were made with
# (derived: 193.02 N, 115.81 N, 2.416e-5), so their problem records stay the same. The gait
# timing and the state weights stay Solo12's. The controller's gains are the robot's
# (vnqp/robot/constants.py, ROBOTS["go2"].gains). Commands: Solo12's 7 (up to 0.6 m/s).
# No committed Solo12 net is a reference for it.
ocp:
  robot: go2
  fz_max: 193.0
  f_xy_max: 116.0
  r: 2.4e-5
reference_gaits: []
