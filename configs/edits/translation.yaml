# Translation edit (paper's dog and truck): move the object toward the camera and to the side;
# the re-render shows the perspective change (it grows and shifts).
edits:
  - {op: translate, by: [0.4, 0.15, 0.0], frame: world}
