"""sculptjax.commands"""
