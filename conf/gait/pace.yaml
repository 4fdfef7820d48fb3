name: pace
cycle: 0.4
stance_fraction: 0.5
