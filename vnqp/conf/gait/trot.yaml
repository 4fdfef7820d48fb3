# Trot: diagonal pairs FL+HR, then FR+HL (cycle 0.4 s, stance fraction 0.5: the defaults of
# vnqp.gait.GaitConfig).
name: trot
