"""sculptjax.models"""
