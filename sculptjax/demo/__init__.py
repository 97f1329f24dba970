"""sculptjax.demo"""
