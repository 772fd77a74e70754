# Lattice only: a procedural discard pattern needs no baked asset at all.
output: ../build/lattice
assets: {}
effects:
  - {type: lattice, repeat: [10, 6], bar: [0.35, 0.5]}
