"""robotapp: the guide robot's decisions. Touches hardware only through hal.interfaces."""
__version__ = "0.1.0"
