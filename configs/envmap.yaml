# Environment mapping only: bakes the cube map (with its GGX chain, since roughness > 0).
output: ../build/envmap
assets:
  sky: {type: cube, input: ../data/demo_sky.exr, size: 128}
effects:
  - {type: envmap, cube: sky, roughness: 0.4}
