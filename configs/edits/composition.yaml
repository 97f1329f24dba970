# Composition: insert another object (a primitive here; any OBJ/GLB/GLTF path relative to this
# file works too) into the scene with its own transform.
edits:
  - {op: add, mesh: sphere, size: 0.12, color: [0.9, 0.5, 0.1],
     transform: {translate: [0.25, 0.32, -0.45], rotate_deg: [0, 0, 0], scale: 1.0}}
