# Rotation edit (paper: "rotate the object by N degrees"): 42 degrees about the world z axis
# (a turntable turn) through the object's surface centroid.
edits:
  - {op: rotate, axis: z, degrees: 42, frame: world}
