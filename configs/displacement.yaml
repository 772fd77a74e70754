# Displacement only: the displacement map (and the normal map that shades it).
output: ../build/displacement
assets:
  rock: {type: normalmap, input: ../data/rock_height.png, strength: 6.0, scale: 0.15}
effects:
  - {type: displacement, map: rock}
