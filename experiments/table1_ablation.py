"""Reproduce the rows of the paper's Table 1 (coarse rendering, SDEdit t0 = 0.4 / 0.6, without
feature injection, without depth control, full method) over a case manifest.

    python experiments/table1_ablation.py --weights DIR [--cases MANIFEST] [--executor ray] [--resume]

Without --cases the built-in demo cases are used; point --cases at a manifest over a local copy
of the official SculptingBench data to reproduce the paper's numbers.
"""

import sys

from sweep_experiment import main

if __name__ == "__main__":
    sys.exit(main("table1_ablation.yaml", __doc__))
