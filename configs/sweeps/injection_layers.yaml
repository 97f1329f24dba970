# The paper's injection-layer study: which decoder layers receive the source stream's tensors.
name: injection_layers
base: ../pipeline/default.yaml
cases: builtin
runs:
  - {method: ours, overrides: [enhance.method=ours]}
  - {method: inject_up0_attention, overrides: [enhance.method=inject_up0_attention]}
  - {method: inject_up1_attention, overrides: [enhance.method=inject_up1_attention]}
  - {method: inject_up01_resnets, overrides: [enhance.method=inject_up01_resnets]}
  - {method: no_attention_injection, overrides: [enhance.method=no_attention_injection]}
  - {method: no_feature_injection, overrides: [enhance.method=no_feature_injection]}
executor: local
run_root: runs/injection_layers
