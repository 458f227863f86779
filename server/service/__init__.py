"""The service layer: every action on the machine, shared by REST and the operator console.

Here: the service (validation, audit, the loop round trip: ``service``), the requests it acts on
(``requests``, pydantic only), the move book that owns every move's record (``move_book``),
recording of loop events and trace rows into SQLite (``recorder``, ``storage``), refusal audit,
retention, identification runs, batch experiments and their report figures, motion programs
(``programs``, checked whole by ``program_check``), the triggered scope (``scope``), and the
configuration in force saved to a file (``config_save``).  May import the
loop, machine, hal, config, auth and estop layers; never the API or the console.
"""
