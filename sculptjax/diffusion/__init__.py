"""sculptjax.diffusion"""
