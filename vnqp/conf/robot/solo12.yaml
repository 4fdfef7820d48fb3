# @package _global_
# Solo12 (vnqp/robot/assets/solo12.xml, 2.5 kg): the default robot; OCPConfig's defaults
# (force bounds 30 N / 18 N, CoM height 0.21 m) and the controller's gains are its own.
ocp:
  robot: solo12
