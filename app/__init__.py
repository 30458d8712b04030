"""The csfilter web app: the live dashboard (viser scene + Plotly charts) and the REST API.

A thin face on :mod:`csfilter`: no science is computed here.

Installed (``pip install .``), this package is ``csfilter_app`` (pyproject's package mapping puts
the repository's ``app/`` folder there, and ``static/`` in it as package data): no generic
top-level name lands in site-packages, and the entry points name ``csfilter_app``. In a source
checkout the same folder is imported as ``app``; then ``csfilter_app`` and its submodules are the
very modules of ``app`` (the finder below), so an entry point loaded in a process that imported
``app`` finds the same job system, not a second copy. Inside the package every import is relative.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
import types

INSTALLED_NAME = "csfilter_app"


class _SameModules(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Imports ``csfilter_app[.x]`` as the module ``app[.x]`` already is (or becomes)."""

    def find_spec(
        self, fullname: str, path: object = None, target: object = None
    ) -> importlib.machinery.ModuleSpec | None:
        if fullname != INSTALLED_NAME and not fullname.startswith(INSTALLED_NAME + "."):
            return None
        real = __name__ + fullname[len(INSTALLED_NAME) :]
        if importlib.util.find_spec(real) is None:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType:
        return importlib.import_module(__name__ + spec.name[len(INSTALLED_NAME) :])

    def exec_module(self, module: types.ModuleType) -> None:
        """The module ran as ``app[.x]`` already."""


if __name__ != INSTALLED_NAME and not any(isinstance(f, _SameModules) for f in sys.meta_path):
    sys.meta_path.insert(0, _SameModules())
