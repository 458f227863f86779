"""The control loop in its own process (SCHED_FIFO when granted), and the API process's handle on it.

Here: the process that runs the machine every period, the pipes and shared memory between the
two processes.  May import the layers below: machine, hal, config, estop's channel.
"""
