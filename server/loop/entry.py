"""The loop process's entry point as the API process names it to ``multiprocessing``.

A spawn pickles its target by module and name, so the API process imports the target's module
before it can start the loop: :func:`run_loop` lives here, apart from :mod:`server.loop.process`
(the machine, numpy, the compiled kernel: ~1 s of imports at ``serve``'s start), which only the
loop process imports, as its first work.
"""

from __future__ import annotations

from multiprocessing.connection import Connection


def run_loop(commands: Connection, events: Connection) -> None:
    """The loop process: :func:`server.loop.process.loop_main` (its spec comes on ``commands``)."""
    from server.loop.process import loop_main

    loop_main(commands, events)
