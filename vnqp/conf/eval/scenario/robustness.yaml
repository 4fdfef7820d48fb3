# @package eval.scenario
# The robustness distribution (issue 34; vnqp.sim.scenario.ScenarioConfig): every robot of
# the batch draws its own plant, latency, push and command, uniformly from these ranges.
# Copy this file to vnqp/conf/eval/scenario/<name>.yaml (or override eval.scenario.<field>)
# for another distribution; [] leaves a quantity as the plant's model has it.
robots: 16                      # CPU size; a GPU run: eval.scenario.robots=4096
# seed: the schema's 0 (eval.scenario.seed=1 draws another batch)
friction: [0.3, 1.2]            # ground/foot sliding friction (the QP assumes eval.controller.mu)
payload: [-0.1, 0.4]            # mass added on the base, fraction of the robot's mass
payload_offset: 0.02            # its horizontal offset from the base's CoM, U(-a, a) in x, y [m]
strength: [0.7, 1.1]            # factor on every actuator's torque (and its limit)
contact_softness: [0.0, 1.0]    # 0: the model's solimp, 1: soft (solimp 0.015 1 0.022)
contact_timeconst: [0.02, 0.05] # solref time constant [s] (the model's: 0.02)
damping: [0.0, 0.2]             # leg-joint damping [N m s/rad], sized for Solo12 (2.7 N m
                                #   motors); Go2 (23.7-45 N m): eval.scenario.damping=[0,2]
                                #   (docs/robustness.md: explicit damping is unstable on
                                #   Solo12's light joints above ~0.5 at 1 ms)
armature: [0.5, 2.0]            # factor on the leg joints' armature
latency: [0.0, 0.01]            # state-estimate latency [s]
push_impulse: [0.0, 3.0]        # one push per robot [N s], random horizontal direction,
push_time: [1.5, 8.0]           #   starting in this window [s],
#                                 lasting eval.scenario.push_duration (0.1 s)
command_speed: [0.0, 1.0]       # |v_cmd| as a fraction of the gait's largest, random direction
