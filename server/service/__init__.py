"""The service layer: every action on the machine, shared by REST and the operator console.

Here: the service (validation, audit, the loop round trip: ``service``), the requests it acts on
(``requests``, pydantic only), the move book that owns every move's record (``move_book``),
recording of loop events and trace rows into SQLite (``recorder``, ``storage``), refusal audit,
retention, identification runs, batch experiments and their report figures.  May import the
loop, machine, hal, config, auth and estop layers; never the API or the console.
"""
