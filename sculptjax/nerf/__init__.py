"""sculptjax.nerf"""
