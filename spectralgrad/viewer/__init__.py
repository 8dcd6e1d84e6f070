"""The browser viewer: `spectralgrad view CONFIG` and `spectralgrad.view(scene)`.

- `camera`: viser's camera and the scene's (pure, no viser import);
- `panel`: the parameter panel built from the schema and the scene's params;
- `worker`: the latest-request slot and one render worker per browser tab;
- `server`: the viser server (`Viewer`, `view`).

viser is imported only when a viewer starts.
"""

from __future__ import annotations

__all__ = ["view"]


def view(scene, host: str = "127.0.0.1", port: int = 8080, **options):
    """Serve a scene to a browser; see `spectralgrad.viewer.server.view`."""
    from .server import view as _view

    return _view(scene, host, port, **options)
