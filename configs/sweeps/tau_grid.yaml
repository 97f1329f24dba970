# A grid over the injection thresholds (traced knobs of the enhancement): per case, the 15 runs
# run in groups of at most group_size; a group computes the stages before the enhancement once
# and enhances all its runs in one vmapped call.
name: tau_grid
base: ../pipeline/default.yaml
cases: builtin
grid:
  enhance.params.tau_f: [0.0, 0.2, 0.4, 0.6, 0.8]
  enhance.params.tau_A: [0.3, 0.5, 0.7]
group_size: 8
executor: local
run_root: runs/tau_grid
