"""The machine: three axes under closed-loop control, advanced one period at a time, with no clock and no process.

Here: the state machine and move queue (``machine``), the safety limits checked every period and
every move (``safety``), the trace row format every reader names columns by (``trace``) and the
machine's refusal (``refusal``).  May import ``arcsync_core``, ``server.config`` and ``server.hal``.
"""
