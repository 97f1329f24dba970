"""sculptjax: precise, 3D-aware image editing in JAX (Image Sculpting, CVPR 2024)."""

from sculptjax._xla_flags import apply_cpu_flags

__version__ = "0.1.0"

apply_cpu_flags()  # before any computation starts XLA's CPU backend (see _xla_flags.py)

from sculptjax import errors  # noqa: E402,F401

__all__ = ["__version__", "errors"]
