"""Benchmarks (``arcsync bench core|service|canopen|identify|browser``) and what they share with the tests.

They measure speed side by side in one run and print ratios; tests check behaviour.  May import
anything in the server; nothing in the service imports them.
"""
