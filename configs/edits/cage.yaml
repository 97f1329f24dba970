# Cage deformation with mean value coordinates: the cage is the object's convex hull inflated by
# `offset`; moving cage vertex 0 drags the surface near it smoothly.
edits:
  - {op: cage, offset: 0.05, move: [{vertex: 0, by: [0.0, 0.0, 0.15]}]}
