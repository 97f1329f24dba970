# The paper's row in each precision: what bf16 and fp16 change in the scores (the metrics stay fp32).
name: precision
base: ../pipeline/default.yaml
cases: builtin
grid:
  precision: [fp32, bf16, fp16]
executor: local
run_root: runs/precision
