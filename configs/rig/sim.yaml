# The digital twin of the rig: the embedded default. Twin-only parameters go under `sim:`.
defaults:
  - common
  - _self_

name: twin
kind: sim
seed: 0
sim: {}
