"""sculptjax.deform"""
