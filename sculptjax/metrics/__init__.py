"""sculptjax.metrics"""
