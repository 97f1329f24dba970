# Pose edit (paper Fig. 1/5, "pose"): raise the left arm and bend the elbow of the demo creature.
# Joint rotations are Euler XYZ degrees in the joint's rest frame; weights come from bone heat.
edits:
  - {op: pose, joint: left_shoulder, rotate_deg: [70, 0, 0]}
  - {op: pose, joint: left_elbow, rotate_deg: [45, 0, 0]}
  - {op: pose, joint: right_knee, rotate_deg: [0, -30, 0]}
