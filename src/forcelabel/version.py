"""The package's version, in a module of its own so that every phase can name it
(the package root also exposes the Python API, which imports the phases)."""

__version__ = "0.1.0"
