"""Hardware layers: the loop talks to axes only through :class:`server.hal.base.Hal`; :mod:`server.hal.registry`
lists them (``sim``, ``canopen``), one module and one line each."""
