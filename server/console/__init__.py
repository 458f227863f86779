"""The operator console: a viser scene of the three axes with live tracking and synchronisation plots and the
operator's controls, served behind the API's own ``/viser`` relay (the door, the token cookie).

May import the service and everything below it; the API mounts it.
"""
