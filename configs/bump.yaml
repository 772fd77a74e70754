# Bump mapping only: the normal map, no displacement map.
output: ../build/bump
assets:
  rock: {type: normalmap, input: ../data/rock_height.png, strength: 6.0, displacement: true}
effects:
  - {type: bump, normal: rock}
