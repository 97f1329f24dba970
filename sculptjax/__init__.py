"""sculptjax: precise, 3D-aware image editing in JAX (Image Sculpting, CVPR 2024)."""

__version__ = "0.1.0"

from sculptjax import errors  # noqa: E402,F401

__all__ = ["__version__", "errors"]
