"""Hardware layers: the loop talks to axes only through :class:`server.hal.base.Hal`."""
