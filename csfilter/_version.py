"""csfilter's version, in a module of its own so that any module may import it (the package's
``__init__`` imports every module, so importing the version from it would tie them in a loop)."""

__version__ = "0.1.0"
