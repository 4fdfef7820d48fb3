"""vnqp: learned one-step optimal control (ValueNetQP) on JAX and MuJoCo MJX.

Stages, data flowing one way: robot -> dynamics -> gait -> ocp -> data -> valuenet -> qp -> sim.
"""

__version__ = "0.1.0"
