name: pronk
cycle: 0.4
stance_fraction: 0.5
