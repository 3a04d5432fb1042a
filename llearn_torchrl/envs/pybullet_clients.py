"""One PyBullet DIRECT client per system of a batched environment: the part the PyBullet envs share."""
from __future__ import annotations

from collections.abc import Callable

import pybullet as p


class PyBulletClients:
    """Mixin for a batched :class:`~llearn_torchrl.envs.TrackingEnvBase` whose systems each live in a PyBullet client.

    :meth:`_connect` opens ``n`` DIRECT clients and loads a body into each (``load(client_id) -> body_id``); on any
    failure it closes what it opened and re-raises. ``close()`` disconnects them all (idempotent per client).
    """

    _clients: list[int]
    _bodies: list[int]

    def _connect(self, n: int, load: Callable[[int], int]) -> None:
        self._clients, self._bodies = [], []
        try:
            for _ in range(n):
                cid = p.connect(p.DIRECT)
                self._clients.append(cid)
                self._bodies.append(load(cid))
        except Exception:
            self._disconnect()
            raise

    def _disconnect(self) -> None:
        for cid in getattr(self, "_clients", []):
            try:
                p.disconnect(physicsClientId=cid)
            except p.error:  # already gone
                pass
        self._clients, self._bodies = [], []

    def close(self, *, raise_if_closed: bool = True):
        self._disconnect()
        super().close(raise_if_closed=raise_if_closed)
