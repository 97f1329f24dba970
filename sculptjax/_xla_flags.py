"""XLA:CPU compiler flags sculptjax sets for the process before the CPU backend starts.

XLA reads ``XLA_FLAGS`` once, when the first computation creates its backend, so these take
effect when ``sculptjax`` is imported before anything runs on the CPU (``import jax`` alone is
fine). A flag the user already set in ``XLA_FLAGS`` is left as they set it;
``SCULPTJAX_XLA_FLAGS=0`` disables all of this. They only choose which kernel library runs an
operation, so results agree with the defaults to float rounding (the parity tests run with them).
Why each (`docs/architecture.md`, departures from the card, has the measurements):

* convolutions off YNNPACK (and offered to XNNPACK): the XNNPACK/Eigen path runs SDXL's 3x3
  convolutions faster than YNNPACK on XLA:CPU, close to torch's oneDNN.
* the memory-optimised instruction scheduler instead of the concurrency-optimised default: it
  keeps far fewer temporary buffers alive for the SDXL UNet forward at the same speed; the
  default schedules independent work side by side so that both cores can take it, and keeps more
  buffers alive for it.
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
