"""sculptjax.extract"""
