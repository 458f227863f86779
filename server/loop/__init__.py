"""The control loop in its own process (SCHED_FIFO when granted), and the API process's handle on it.

Here: the process that runs the machine every period (``process``), the API process's handle on
it (``client``: typed commands in, results or refusals out), and the shared memory between the two
processes (``shared``: the telemetry ring, the status block's named fields, the status snapshot).
May import the layers below: machine, hal, config, estop's channel.
"""
