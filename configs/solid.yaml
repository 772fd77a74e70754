# Solid 3D texture only: a tileable marble volume.
output: ../build/solid
assets:
  marble: {type: noise3d, material: marble, size: 64, period: 4, fractal: turbulence}
effects:
  - {type: solid, volume: marble, scale: 1.5}
