# The bundled demo: every effect, on inputs texbake generated itself (data/make_demo_data.py).
#   texbake bake configs/demo.yaml && texbake preview configs/demo.yaml
output: ../build/demo
assets:
  sky:    {type: cube, input: ../data/demo_sky.exr, size: 128, filter: area, mips: true}
  marble: {type: noise3d, noise: perlin, material: marble, size: 64, period: 4, fractal: turbulence}
  wood:   {type: noise3d, material: wood, size: 64}
  rock:   {type: normalmap, input: ../data/rock_height.png, strength: 6.0, displacement: true,
           format: rgba8, midlevel: 0.5, scale: 0.15}
  lut:    {type: brdf_lut}
  unused: {type: noise3d, material: wood, size: 32}
effects:
  - {type: envmap, cube: sky, roughness: 0.3}
  - {type: ibl, cube: sky, lut: lut, diffuse: sh}
  - {type: solid, volume: marble, scale: 1.0}
  - {type: bump, normal: rock}
  - {type: displacement, map: rock}
  - {type: lattice, repeat: [8, 8], bar: [0.5, 0.5]}
preview: {size: [256, 256]}
