# Pronk: all four legs together (cycle and stance fraction: GaitConfig's defaults).
name: pronk
