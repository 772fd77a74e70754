# Image-based lighting only: the cube gets its GGX chain and SH9 (the planner adds
# them for the ibl effect), the BRDF table is baked once, and a second effect reads
# the irradiance cube instead of the SH9.
output: ../build/ibl
assets:
  sky: {type: cube, input: ../data/demo_sky.exr, size: 128}
  lut: {type: brdf_lut, size: 128}
effects:
  - {type: ibl, cube: sky, lut: lut, diffuse: sh}
  - {type: ibl, cube: sky, lut: lut, diffuse: cube}
