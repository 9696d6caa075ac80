"""Moved to [`dipfit.parallel`][dipfit.parallel] (its figure workers); kept so that
``dipfit._drawing`` still imports. ``can_fork`` here is ``dipfit.parallel.can_fork_figures``
(forks are safe and pyplot is not imported)."""

from dipfit.parallel import Figures
from dipfit.parallel import can_fork_figures as can_fork

__all__ = ["Figures", "can_fork"]
