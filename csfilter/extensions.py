"""Plug points that other installed packages fill: extra ``csfilter`` subcommands, a cluster to run on.

The engine never imports the web app; the app adds to the command line from its own side, by
entry points declared in ``pyproject.toml`` that the CLI reads with :mod:`importlib.metadata`::

    [project.entry-points."csfilter.commands"]
    serve = "app.main:add_parser"      # add_parser(subparsers) -> None registers the subcommand

    [project.entry-points."csfilter.cluster"]
    dask = "app.jobs.remote:CLUSTER"      # an object with the methods of :class:`Cluster`

Where the module an entry point names is not installed (the engine without the app), it adds
nothing and the engine's own commands still work; an import error inside that module is raised.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager
from importlib.metadata import EntryPoint, entry_points
from typing import TYPE_CHECKING, Any, Protocol, cast

if TYPE_CHECKING:
    from .params import RunConfig
    from .scenario import Trajectory
    from .sweep import Executor

__all__ = ["CLUSTER_GROUP", "COMMANDS_GROUP", "Cluster", "ClusterUnavailable", "cluster", "command_adders"]

COMMANDS_GROUP = "csfilter.commands"
CLUSTER_GROUP = "csfilter.cluster"


class ClusterUnavailable(RuntimeError):
    """No cluster can be used: none is installed, or it could not be started or reached."""


class Cluster(Protocol):
    """Runs csfilter's work as tasks on a cluster at ``address`` (e.g. ``tcp://HOST:8786``)."""

    def run(
        self,
        address: str,
        config: RunConfig,
        trajectory: Trajectory | None,
        progress: Callable[[float], None] | None = None,
    ) -> tuple[bytes, bytes | None]:
        """One run as a task: (the result's JSON bytes, its CSV bytes or None)."""
        ...

    def executor(self, address: str) -> AbstractContextManager[tuple[Executor, str]]:
        """While open: an executor for :func:`csfilter.sweep.run_cells` whose cells are tasks on the
        cluster, and the scheduler's address to show."""
        ...


def _loaded(group: str) -> Iterator[tuple[EntryPoint, Any]]:
    for ep in sorted(entry_points(group=group), key=lambda e: e.name):
        try:
            obj = ep.load()
        except ModuleNotFoundError as e:
            if e.name is None or not (ep.module == e.name or ep.module.startswith(e.name + ".")):
                raise  # a real import error inside the module must not hide what it provides
            continue
        yield ep, obj


def command_adders() -> list[Callable[[Any], None]]:
    """Every installed ``add_parser(subparsers)`` of the ``csfilter.commands`` group, by name."""
    return [cast(Callable[[Any], None], obj) for _, obj in _loaded(COMMANDS_GROUP)]


def cluster() -> Cluster:
    """The installed cluster (the first of the ``csfilter.cluster`` group by name)."""
    for _, obj in _loaded(CLUSTER_GROUP):
        return cast(Cluster, obj)
    raise ClusterUnavailable("no cluster support is installed (it comes with csfilter's web app package, 'app')")
