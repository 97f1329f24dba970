"""XLA:CPU compiler flags sculptjax sets for the process before the CPU backend starts.

XLA reads ``XLA_FLAGS`` once, when the first computation creates its backend, so these take
effect when ``sculptjax`` is imported before anything runs on the CPU (``import jax`` alone is
fine). A flag the user already set in ``XLA_FLAGS`` is left as they set it;
``SCULPTJAX_XLA_FLAGS=0`` disables all of this. They only choose which kernel library runs an
operation, so results agree with the defaults to float rounding (the parity tests run with them).
Measured on the 2-core development machine (`docs/architecture.md`, departures from the card):

* convolutions off YNNPACK (and offered to XNNPACK): 3x3 convolutions at SDXL's shapes (64² x 640,
  32² x 1280, 128² x 320 channels) ran at 0.62-0.77x torch's oneDNN speed with XLA's default
  and 0.93-1.02x with these flags (torch timed in the same process each time); the full SDXL
  UNet at 64² latents took 10.7 s instead of 12.3 s per forward.
* the memory-optimised instruction scheduler instead of the concurrency-optimised default: XLA's
  temporary buffer for the full SDXL UNet forward (batch 1, fp32) is 0.016 / 0.060 / 0.241 GiB at
  32² / 64² / 128² latents instead of 0.064 / 0.129 / 0.647 GiB (``compiled.memory_analysis()``),
  at the same speed within noise (tiny UNet at 32² and 128², ``render`` at 512² and 1024²,
  separate processes, alternated); the default schedules independent work side by side so that
  both cores can take it, and keeps more buffers alive for it.
"""

from __future__ import annotations

import os
from importlib import metadata

# the flags are experimental: XLA aborts at start-up on a flag it does not know, so they are
# set only for the jaxlib releases they were measured on
TESTED_JAXLIB = ("0.10.",)

CPU_FLAGS = {
    "--xla_cpu_experimental_ynn_fusion_type": "-individual_convolution",
    "--xla_cpu_experimental_xnn_fusion_type": "individual_convolution",
    "--xla_cpu_scheduler_type": "CPU_SCHEDULER_TYPE_MEMORY_OPTIMIZED",
}


def apply_cpu_flags(environ=os.environ) -> str:
    """Append CPU_FLAGS the user has not set to ``environ['XLA_FLAGS']``; returns the new value."""
    if environ.get("SCULPTJAX_XLA_FLAGS", "1") == "0" or not _jaxlib_version().startswith(TESTED_JAXLIB):
        return environ.get("XLA_FLAGS", "")
    current = environ.get("XLA_FLAGS", "")
    set_names = {tok.split("=", 1)[0] for tok in current.split()}
    extra = [f"{name}={value}" for name, value in CPU_FLAGS.items() if name not in set_names]
    if extra:
        environ["XLA_FLAGS"] = " ".join([current] + extra).strip()
    return environ.get("XLA_FLAGS", "")


def _jaxlib_version() -> str:
    try:
        return metadata.version("jaxlib")
    except metadata.PackageNotFoundError:
        return ""
