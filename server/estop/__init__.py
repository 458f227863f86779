"""The e-stop path that needs no API: a shared-memory request the loop checks every period
(``channel``), and a small listener process of its own that raises it (``port``).

May import ``server.auth`` and ``server.config`` only: it must keep working whatever the API does.
"""
