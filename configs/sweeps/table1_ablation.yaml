# The rows of the paper's Table 1 over the case manifest (built-in demo cases by default).
name: table1_ablation
base: ../pipeline/default.yaml
cases: builtin
runs:
  - {method: coarse, overrides: [enhance.method=coarse]}
  - {method: sdedit_0.4, overrides: [enhance.method=sdedit_0.4]}
  - {method: sdedit_0.6, overrides: [enhance.method=sdedit_0.6]}
  - {method: no_feature_injection, overrides: [enhance.method=no_feature_injection]}
  - {method: no_depth_control, overrides: [enhance.method=no_depth_control]}
  - {method: ours, overrides: [enhance.method=ours]}
executor: local
run_root: runs/table1_ablation
resources: {num_cpus: 1, num_gpus: 0}
