"""sculptjax.raster"""
