"""Benchmarks (``arcsync bench core|service|canopen|identify|browser``) and what they share with the tests.

They measure speed side by side in one run and print ratios; tests check behaviour.  ``launcher``
is the one way a real ``arcsync serve`` is started and stopped, by every bench that needs a server
and by ``tests/service_harness.py``; the service bench is ``service`` (the run and its phases),
``service_load`` (the clients), ``service_figures`` (figures and verdicts) and ``service_table``
(the printed table).  May import anything in the server; nothing in the service imports them.
"""
