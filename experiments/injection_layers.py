"""The paper's injection-layer study: the official layer sets (resnets of up_blocks.0, every
decoder attn1) against subsets, over a case manifest.

    python experiments/injection_layers.py --weights DIR [--cases MANIFEST] [--resume]
"""

import sys

from sweep_experiment import main

if __name__ == "__main__":
    sys.exit(main("injection_layers.yaml", __doc__))
