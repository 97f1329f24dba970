"""Run functions for testing the sweep runner without the pipeline (importable by Ray workers)."""

import hashlib
import os
import time

from sculptjax.errors import InputError


def metric_run(case, overrides, base, run_dir):
    """Deterministic pseudo-metrics from (case, overrides); cases named *fail* raise."""
    if os.environ.get("SCULPTJAX_TEST_SLOW"):
        time.sleep(float(os.environ["SCULPTJAX_TEST_SLOW"]))
    if "fail" in case["name"]:
        raise InputError(f"case {case['name']} fails on purpose")
    h = int(hashlib.sha256((case["name"] + "|".join(overrides)).encode()).hexdigest()[:8], 16)
    (run_dir / "artifact.txt").write_text("done")
    return {"dino": (h % 1000) / 1000, "clip_i": ((h // 1000) % 1000) / 1000, "d_rmse": (h % 97) / 10}
