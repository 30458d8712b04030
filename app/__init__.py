"""The csfilter web app: the live dashboard (viser scene + Plotly charts) and the REST API.

A thin face on :mod:`csfilter`: no science is computed here.

Installed (``pip install .``), this package is ``csfilter_app`` (pyproject's package mapping puts
the repository's ``app/`` folder there, and ``static/`` in it as package data): no generic
top-level name lands in site-packages, and the entry points name ``csfilter_app``. In a source
checkout the same folder is imported as ``app`` (tests, ``PYTHONPATH``) and, by an editable
install's entry points, as ``csfilter_app``; whichever comes first, the other name gives the very
same modules (the finder below), so a process that imports both finds one job system, not two. Inside the package every import is relative.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import os
import sys
import types

INSTALLED_NAME = "csfilter_app"


class _SameModules(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Imports ``alias[.x]`` as the module ``real[.x]`` already is (or becomes)."""

    def __init__(self, alias: str, real: str):
        self.alias, self.real = alias, real
        self._specs: dict[str, importlib.machinery.ModuleSpec | None] = {}

    def _target(self, fullname: str) -> str | None:
        if fullname == self.alias or fullname.startswith(self.alias + "."):
            return self.real + fullname[len(self.alias) :]
        return None

    def find_spec(
        self, fullname: str, path: object = None, target: object = None
    ) -> importlib.machinery.ModuleSpec | None:
        real = self._target(fullname)
        if real is None or importlib.util.find_spec(real) is None:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType:
        real = self._target(spec.name)
        assert real is not None
        module = importlib.import_module(real)
        self._specs[spec.name] = module.__spec__  # the import system sets __spec__ to the alias's next
        return module

    def exec_module(self, module: types.ModuleType) -> None:
        """The module ran under its own name already: it keeps its own spec."""
        name = getattr(module.__spec__, "name", None)
        if name in self._specs:
            module.__spec__ = self._specs.pop(name)


def _alias() -> str | None:
    """The other name of this package where it has two: ``csfilter_app`` for the checkout's ``app``,
    ``app`` for the checkout's folder imported as ``csfilter_app`` (an editable install); none for
    the installed wheel, whose folder is ``csfilter_app``."""
    if __name__ == "app":
        return INSTALLED_NAME
    if __name__ == INSTALLED_NAME and os.path.basename(os.path.dirname(__file__)) == "app":
        return "app"
    return None


_OTHER = _alias()
if _OTHER is not None and not any(isinstance(f, _SameModules) and f.alias == _OTHER for f in sys.meta_path):
    sys.meta_path.insert(0, _SameModules(_OTHER, __name__))
