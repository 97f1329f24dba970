# Lattice free-form deformation: a 2x2x2 Bernstein lattice around the object; lifting the two
# top-front control points stretches the upper body forward and up.
edits:
  - op: lattice
    resolution: [2, 2, 2]
    move: [{index: [2, 0, 2], by: [0.1, 0, 0.1]}, {index: [2, 2, 2], by: [0.1, 0, 0.1]}]
