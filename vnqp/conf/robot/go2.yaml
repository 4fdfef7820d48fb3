# @package _global_
# Unitree Go2 (vnqp/robot/assets/go2.xml, built from example-robot-data's go2.urdf;
# 16.1 kg, standing CoM 0.27 m). Solo12's problem scaled by the mass ratio s = 6.43: force
# bounds s × (30 N, 18 N), force weight r / s² (the same cost balance for the same
# accelerations). The gait timing and the state weights stay Solo12's. The controller's
# gains are the robot's (vnqp/robot/constants.py, ROBOTS["go2"].gains). Commands: Solo12's
# 7 (up to 0.6 m/s). No committed Solo12 net is a reference for it.
ocp:
  robot: go2
  com_height: 0.27
  fz_max: 193.0
  f_xy_max: 116.0
  r: 2.4e-5
reference_gaits: []
