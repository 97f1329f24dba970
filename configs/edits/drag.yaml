# ARAP drag: pull the top of the head sideways while the feet stay put (as-rigid-as-possible,
# libigl's spokes-and-rims energy, 10 local/global iterations).
edits:
  - op: drag
    handles: {near: [0.0, 0.0, 0.586], radius: 0.06}
    by: [0.0, 0.18, -0.04]
    fixed: [{near: [0.05, 0.1, -0.57], radius: 0.08}, {near: [0.05, -0.1, -0.57], radius: 0.08}]
    max_iters: 10
