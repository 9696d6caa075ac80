"""Moved to [`dipfit.parallel`][dipfit.parallel] (its forks); kept so that ``dipfit._forking``
still imports. The names are the same objects, so a share of the cores set through either is one
share (``in_share_of``)."""

from dipfit.parallel import Background, background, can_fork, fork, fork_map, in_share_of, processes, read_to_end

__all__ = ["Background", "background", "can_fork", "fork", "fork_map", "in_share_of", "processes", "read_to_end"]
