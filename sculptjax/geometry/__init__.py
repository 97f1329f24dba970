"""sculptjax.geometry"""
