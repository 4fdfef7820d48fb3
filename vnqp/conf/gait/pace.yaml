# Pace: lateral pairs FL+HL, then FR+HR (cycle and stance fraction: GaitConfig's defaults).
name: pace
