"""sculptjax.io"""
