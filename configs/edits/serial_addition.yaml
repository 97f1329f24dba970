# Serial addition: add several objects one after another (a stack of boxes beside the creature),
# each later one placed relative to the world.
edits:
  - {op: add, mesh: box, size: 0.07, color: [0.2, 0.5, 0.9], transform: {translate: [0.1, -0.35, -0.5]}}
  - {op: add, mesh: box, size: 0.06, color: [0.2, 0.8, 0.4], transform: {translate: [0.1, -0.35, -0.37], rotate_deg: [0, 0, 20]}}
  - {op: add, mesh: box, size: 0.05, color: [0.9, 0.8, 0.2], transform: {translate: [0.1, -0.35, -0.26], rotate_deg: [0, 0, 40]}}
