# A grid over the injection thresholds (traced knobs of the enhancement).
name: tau_grid
base: ../pipeline/default.yaml
cases: builtin
grid:
  enhance.params.tau_f: [0.0, 0.2, 0.4, 0.6, 0.8]
  enhance.params.tau_A: [0.3, 0.5, 0.7]
executor: local
run_root: runs/tau_grid
