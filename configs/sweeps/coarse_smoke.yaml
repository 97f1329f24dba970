# Runs anywhere without weights: the coarse-rendering row over the built-in cases, no metrics.
name: coarse_smoke
base: ../pipeline/default.yaml
cases: builtin
overrides: [evaluate.enabled=false]
runs:
  - {method: coarse, overrides: [enhance.method=coarse]}
  - {method: coarse_albedo_shading, overrides: [enhance.method=coarse, render.shading=albedo]}
executor: local
run_root: runs/coarse_smoke
