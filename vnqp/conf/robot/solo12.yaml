# @package _global_
# Solo12 (vnqp/robot/assets/solo12.xml, 2.5 kg): the default robot. Its OCP numbers (force
# bounds 30 N / 18 N, force weight 1e-3, CoM height 0.21 m) derive from its model
# (vnqp.ocp.config.robot_problem) and the controller's gains are its own.
ocp:
  robot: solo12
