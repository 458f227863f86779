"""The machine: three axes under closed-loop control, advanced one period at a time, with no clock and no process.

Here: the machine's state and period (``core``) and the commands it takes (``machine``: ``handle``
matches the classes of ``commands``, which also holds the pipe's envelopes); what needs none of
its state: moves and their plans (``moves``), jogging (``jog``), the per-period interlocks
(``interlocks``), controlled stops (``stops``), the command-lag predictor (``lag``); the safety
limits checked every period and every move (``safety``), the trace row format every reader names
columns by (``trace``) and the machine's refusal (``refusal``).  May import ``arcsync_core``,
``server.config`` and ``server.hal``.
"""
