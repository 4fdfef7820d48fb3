# @package _global_
# The committed bound net's sampling (experiment=paper picks paper_<gait>): every knot, off
# the optimum (on it alone the net falls on 2/7 commands in MJX); its seed is the bound
# preset's.
defaults:
  - off_optimum
