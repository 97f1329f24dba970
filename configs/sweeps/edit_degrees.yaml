# A grid over an edit's numbers (traced axes of the edit program): the rotation case's degrees and
# the coarse rendering, no weights needed. Runs differing only in edit numbers form one group: the
# stages before the edit run once and one vmapped call renders every value (pipeline/edit_axes.py).
# edit.ops[I].KEY[.KEY|[J]...] walks deform.edit_params(spec)[I] of each case's spec; a case whose
# spec has no such number fails with its name.
name: edit_degrees
base: ../pipeline/default.yaml
cases: builtin
overrides: [evaluate.enabled=false, enhance.method=coarse]
grid:
  edit.ops[0].degrees: [-60, -40, -20, 0, 20, 40, 60, 80]
group_size: 8
executor: local
run_root: runs/edit_degrees
