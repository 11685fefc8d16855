"""The one version string of the distribution (pyproject reads it: ``tool.setuptools.dynamic``)."""

__version__ = "0.2.0"
