"""Which node serves each service a node depends on, and since when a service has had none.

A node killed with kill -9 never says goodbye: DDS drops its endpoints when its participant's
lease runs out (1.5 s with the cell's profile, config/fastdds.xml; 20 s with Fast DDS's
defaults). The executive polls the graph for the request readers of the services it calls
(one per server, with the server's node name) and feeds them to :class:`ServerWatch`, which
turns the polls into transitions: a service whose servers all left is *gone*, naming the node
that served it; one that has a server again is *back*. ROS-free: the caller polls.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping


@dataclass
class _Service:
    nodes: tuple[str, ...] = ()      # the nodes serving it at the last poll
    last_nodes: tuple[str, ...] = ()  # the nodes that served it last (empty: never served)
    gone_since: float | None = None


class ServerWatch:
    """Tracks the servers of ``services`` (names) over polls.

    A service counts as gone at the first poll without a server after one with a server
    (a service never served is *missing*, not gone: the node has not started yet).
    """

    def __init__(self, services) -> None:
        self._services = {name: _Service() for name in services}

    def update(self, now: float, servers: Mapping[str, tuple[str, ...]]) -> list[str]:
        """Feed one poll at ``now`` [s]: service -> the node names of its servers (empty: none).
        Returns the transitions as sentences, each naming the node.
        """
        notes = []
        for name, state in self._services.items():
            nodes = tuple(sorted(set(servers.get(name, ()))))
            if nodes:
                if state.gone_since is not None:
                    notes.append(f"{', '.join(nodes)} is back: {name} has a server again "
                                 f'after {now - state.gone_since:.1f} s')
                state.gone_since = None
                state.last_nodes = nodes
            elif state.last_nodes and state.gone_since is None:
                state.gone_since = now
                notes.append(f"{', '.join(state.last_nodes)} is gone: {name} has no server "
                             '(the node died or is cut off)')
            state.nodes = nodes
        return notes

    def gone(self, service: str, now: float) -> tuple[str, float] | None:
        """(the node that served ``service``, seconds since it left), or None while it is
        served or was never served.
        """
        state = self._services[service]
        if state.gone_since is None:
            return None
        return ', '.join(state.last_nodes), now - state.gone_since

    def status(self) -> dict[str, str]:
        """Each service's server nodes, 'gone (<node>)', or 'missing' (never served)."""
        out = {}
        for name, state in self._services.items():
            if state.nodes:
                out[name] = ', '.join(state.nodes)
            elif state.gone_since is not None:
                out[name] = f"gone ({', '.join(state.last_nodes)})"
            else:
                out[name] = 'missing'
        return out
