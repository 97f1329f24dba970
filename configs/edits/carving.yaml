# Carving: cut a star-shaped hole into the creature's chest (boolean difference with a mold
# facing the camera); kept faces keep their texture, the walls take the nearest surface's.
edits:
  - {op: carve, mold: star, at: [0.15, 0.0, 0.05], size: 0.08, depth: 0.14, axis: camera}
